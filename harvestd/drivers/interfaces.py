"""One async interface per device kind. Backends (simulated, serial, RealSense) implement these;
nothing outside ``drivers/`` knows which backend it is talking to.

Every device is an async context manager: ``open()`` on enter, ``close()`` on exit. ``close()``
is idempotent and must leave the device in its safe state (no pulses, carriage holding, vacuum
in its configured safe state).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from types import TracebackType
from typing import Self

import numpy as np
import numpy.typing as npt


class Device(ABC):
    """The ``async with`` lifecycle shared by every device."""

    name: str = "device"

    async def __aenter__(self) -> Self:
        await self.open()
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await self.close()

    @abstractmethod
    async def open(self) -> None:
        """Connect and verify the device; raise ``DriverError`` if it is not the right one."""

    @abstractmethod
    async def close(self) -> None:
        """Put the device in its safe state and release it. Safe to call twice."""


@dataclass(frozen=True, slots=True)
class CounterReading:
    """Step pulses counted per revolute axis since the last zero, and when (loop clock, s)."""

    pan_counts: int
    tilt_counts: int
    stamp_s: float


@dataclass(frozen=True, slots=True)
class PositionReading:
    """Carriage position from the transducer, metres along the stroke, and when (s)."""

    position_m: float
    stamp_s: float


@dataclass(frozen=True, slots=True)
class PressureReading:
    """Vacuum at the tube, kPa below ambient (0 = no vacuum), and when (s)."""

    vacuum_kpa: float
    stamp_s: float


@dataclass(frozen=True, slots=True)
class Intrinsics:
    """Pinhole model of the colour image, pixels."""

    width_px: int
    height_px: int
    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float


@dataclass(frozen=True, slots=True)
class Frame:
    """One RGB-D frame: ``rgb`` (H, W, 3) uint8, ``depth_m`` (H, W) float32 aligned to colour,
    0 where depth is missing; stamped on the loop clock (s)."""

    rgb: npt.NDArray[np.uint8]
    depth_m: npt.NDArray[np.float32]
    intrinsics: Intrinsics
    stamp_s: float


class RevoluteServos(Device):
    """The pan and tilt ClearPath servos, driven by step pulses."""

    name = "servos"

    @abstractmethod
    async def set_velocity(self, pan_rad_s: float, tilt_rad_s: float) -> None:
        """Joint (gearbox output) velocities, rad/s. Replaces the previous command."""

    @abstractmethod
    async def stop(self) -> None:
        """Zero both velocities now (no pulses)."""

    @abstractmethod
    async def move_to(self, pan_rad: float, tilt_rad: float) -> None:
        """Position mode (the paper's baseline): the servos' own move to these joint angles,
        measured from the counter's zero. Returns once the move is commanded."""


class PulseCounter(Device):
    """The board that counts the step pulses sent to the servos (the only joint feedback)."""

    name = "counter"

    @abstractmethod
    async def read(self) -> CounterReading:
        """Counts now."""

    @abstractmethod
    async def zero(self) -> None:
        """Make the present position count zero (done at home)."""


class PrismaticAxis(Device):
    """The pneumatic carriage on the S2 valve, with an optional BTL6 transducer."""

    name = "prismatic"

    @property
    @abstractmethod
    def has_transducer(self) -> bool:
        """Whether ``read_position`` works on this robot."""

    @abstractmethod
    async def set_target(self, position_m: float) -> None:
        """S2 set-point mode: the valve's own loop drives the carriage to ``position_m``."""

    @abstractmethod
    async def set_valve(self, volts: float) -> None:
        """Host-PI mode: the raw valve command, volts (the null voltage holds)."""

    @abstractmethod
    async def hold(self) -> None:
        """Stop the carriage where it is (the valve's hold command)."""

    @abstractmethod
    async def read_position(self) -> PositionReading:
        """The transducer; ``NotFitted`` without one, ``SensorFault`` when out of range."""


class Vacuum(Device):
    """The vacuum behind the tube, switched on and off, with an optional pressure sensor."""

    name = "vacuum"

    @property
    @abstractmethod
    def has_pressure_sensor(self) -> bool:
        """Whether ``read_pressure`` works on this robot."""

    @abstractmethod
    async def set(self, on: bool) -> None:
        """Switch the vacuum."""

    @abstractmethod
    async def read_pressure(self) -> PressureReading:
        """Vacuum at the tube; ``NotFitted`` without a sensor."""


class Camera(Device):
    """The RGB-D camera."""

    name = "camera"

    @abstractmethod
    async def capture(self) -> Frame:
        """The newest frame; ``DeviceTimeout`` if none arrives within the configured time."""


class Platform(Device):
    """The vehicle the arm rides on, moved along the row between tree sections."""

    name = "platform"

    @abstractmethod
    async def advance(self) -> None:
        """Move on to the next section of the row; returns once the platform stands still."""
