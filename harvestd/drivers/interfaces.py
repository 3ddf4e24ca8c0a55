"""One async interface per device kind. Backends (simulated, serial, RealSense) implement these;
nothing outside ``drivers/`` knows which backend it is talking to.

Every device is an async context manager: ``open()`` on enter, ``close()`` on exit. ``close()``
is idempotent and must leave the device in its safe state (no pulses, carriage holding, vacuum
in its configured safe state).

The interfaces are template methods (python-can's ``BusABC.recv`` -> ``_recv_internal``): the
public methods the rest of the program calls are concrete and do, once for every backend, what
the safety invariants ask of a command before it leaves the host:

- a device used before ``open()`` or after ``close()`` refuses (``DriverError``);
- a number that is not finite (NaN, inf) or not a number is refused with ``InvalidCommand``
  naming the argument, and nothing is sent;
- every command is clamped to the arm's limits (``harvestd.drivers.limits``) and converted to
  the units the boards take (steps/s, step counts), so a backend receives only what it may send;
- a sensor that is not fitted raises ``NotFitted`` before the backend is asked, and a carriage
  position off the stroke is a ``SensorFault``.

Backends implement the protected hooks (``_open``, ``_close``, ``_set_velocity``, ...), which
receive arguments already checked, clamped and converted.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from numbers import Real
from types import TracebackType
from typing import Self

import numpy as np
import numpy.typing as npt

from harvestd.config.arm import ArmConfig, PrismaticConfig
from harvestd.config.pick import VacuumConfig
from harvestd.drivers import limits
from harvestd.errors import DriverError, InvalidCommand, NotFitted, SensorFault

# A transducer reading this far outside the stroke is a sensor fault, not a position.
TRANSDUCER_MARGIN_M = 0.01


def _finite(device: str, argument: str, value: float) -> float:
    if isinstance(value, Real) and not isinstance(value, bool):
        number = float(value)
        if math.isfinite(number):
            return number
    raise InvalidCommand(f"{device}: {argument} is {value!r}, not a finite number: nothing sent")


class Device(ABC):
    """The ``async with`` lifecycle shared by every device: ``open()`` runs ``_open()`` once,
    ``close()`` runs ``_close()`` once if the device was opened."""

    name: str = "device"
    _opened: bool = False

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

    @property
    def is_open(self) -> bool:
        return self._opened

    async def open(self) -> None:
        """Connect and verify the device; ``DriverError`` if it is not the right one. Opening
        an open device does nothing."""
        if self._opened:
            return
        await self._open()
        self._opened = True

    async def close(self) -> None:
        """Put the device in its safe state and release it. Safe to call twice."""
        if not self._opened:
            return
        self._opened = False
        await self._close()

    def _require_open(self) -> None:
        if not self._opened:
            raise DriverError(f"{self.name}: used before open() or after close()")

    @abstractmethod
    async def _open(self) -> None:
        """Connect and verify; raise if the device is not usable (it is then not open)."""

    @abstractmethod
    async def _close(self) -> None:
        """Send the safe state (best effort: never raise) and release the device."""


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
    """The pan and tilt ClearPath servos, driven by step pulses.

    Velocities are clamped to each joint's ``max_velocity`` and to the pulse board's
    ``max_step_rate_hz``, positions to the joint limits (``arm``)."""

    name = "servos"

    def __init__(self, arm: ArmConfig) -> None:
        self._arm = arm

    async def set_velocity(self, pan_rad_s: float, tilt_rad_s: float) -> None:
        """Joint (gearbox output) velocities, rad/s. Replaces the previous command."""
        pan = _finite(self.name, "pan_rad_s", pan_rad_s)
        tilt = _finite(self.name, "tilt_rad_s", tilt_rad_s)
        self._require_open()
        arm = self._arm
        await self._set_velocity(
            limits.steps_per_s(pan, arm.pan, arm.max_step_rate_hz),
            limits.steps_per_s(tilt, arm.tilt, arm.max_step_rate_hz),
        )

    async def stop(self) -> None:
        """Zero both velocities now (no pulses)."""
        self._require_open()
        await self._stop()

    async def move_to(self, pan_rad: float, tilt_rad: float) -> None:
        """Position mode (the paper's baseline): the servos' own move to these joint angles,
        measured from the counter's zero. Returns once the move is commanded."""
        pan = _finite(self.name, "pan_rad", pan_rad)
        tilt = _finite(self.name, "tilt_rad", tilt_rad)
        self._require_open()
        arm = self._arm
        await self._move_to(limits.joint_counts(pan, arm.pan), limits.joint_counts(tilt, arm.tilt))

    @abstractmethod
    async def _set_velocity(self, pan_steps_s: int, tilt_steps_s: int) -> None:
        """Signed step rates, within the limits."""

    @abstractmethod
    async def _stop(self) -> None:
        """No pulses on either axis."""

    @abstractmethod
    async def _move_to(self, pan_counts: int, tilt_counts: int) -> None:
        """Move to these counts from the counter's zero, within the joint limits."""


class PulseCounter(Device):
    """The board that counts the step pulses sent to the servos (the only joint feedback)."""

    name = "counter"

    async def read(self) -> CounterReading:
        """Counts now."""
        self._require_open()
        return await self._read()

    async def zero(self) -> None:
        """Make the present position count zero (done at home); the counts read zero once this
        returns."""
        self._require_open()
        await self._zero()

    @abstractmethod
    async def _read(self) -> CounterReading: ...

    @abstractmethod
    async def _zero(self) -> None: ...


class PrismaticAxis(Device):
    """The pneumatic carriage on the S2 valve, with an optional BTL6 transducer.

    Set-points are clamped to the stroke, valve commands to the PI's output range
    (``arm.prismatic``)."""

    name = "prismatic"

    def __init__(self, axis: PrismaticConfig) -> None:
        self._axis = axis

    @property
    def has_transducer(self) -> bool:
        """Whether ``read_position`` works on this robot (``arm.prismatic.transducer_fitted``)."""
        return self._axis.transducer_fitted

    async def set_target(self, position_m: float) -> None:
        """S2 set-point mode: the valve's own loop drives the carriage to ``position_m``."""
        target = _finite(self.name, "position_m", position_m)
        self._require_open()
        await self._set_target(limits.carriage_target_m(target, self._axis))

    async def set_valve(self, volts: float) -> None:
        """Host-PI mode: the raw valve command, volts (the null voltage holds)."""
        command = _finite(self.name, "volts", volts)
        self._require_open()
        await self._set_valve(limits.valve_volts(command, self._axis.pi))

    async def hold(self) -> None:
        """Stop the carriage where it is (the valve's hold command)."""
        self._require_open()
        await self._hold()

    async def read_position(self) -> PositionReading:
        """The transducer; ``NotFitted`` without one, ``SensorFault`` when out of range (the
        backend's electrical range, and more than ``TRANSDUCER_MARGIN_M`` off the stroke)."""
        self._require_open()
        if not self.has_transducer:
            raise NotFitted(
                f"{self.name}: no transducer fitted (arm.prismatic.transducer_fitted is false)"
            )
        reading = await self._read_position()
        axis = self._axis
        low, high = axis.min_m - TRANSDUCER_MARGIN_M, axis.max_m + TRANSDUCER_MARGIN_M
        if not low <= reading.position_m <= high:
            raise SensorFault(
                f"{self.name}: BTL6 reads {reading.position_m:.4f} m, outside the stroke "
                f"[{axis.min_m}, {axis.max_m}] m"
            )
        return reading

    @abstractmethod
    async def _set_target(self, position_m: float) -> None:
        """A set-point within the stroke."""

    @abstractmethod
    async def _set_valve(self, volts: float) -> None:
        """A valve command within the PI's output range."""

    @abstractmethod
    async def _hold(self) -> None: ...

    @abstractmethod
    async def _read_position(self) -> PositionReading:
        """The transducer (fitted); ``SensorFault`` outside its electrical range."""


class Vacuum(Device):
    """The vacuum behind the tube, switched on and off, with an optional pressure sensor."""

    name = "vacuum"

    def __init__(self, vacuum: VacuumConfig) -> None:
        self._vacuum = vacuum

    @property
    def has_pressure_sensor(self) -> bool:
        """Whether ``read_pressure`` works (``pick.vacuum.pressure_sensor_fitted``)."""
        return self._vacuum.pressure_sensor_fitted

    @property
    def safe_on(self) -> bool:
        """The configured safe state (``pick.vacuum.safe_state``) is on."""
        return self._vacuum.safe_state == "on"

    async def set(self, on: bool) -> None:
        """Switch the vacuum."""
        if not isinstance(on, bool | np.bool_):
            raise InvalidCommand(f"{self.name}: on is {on!r}, not a bool: nothing sent")
        self._require_open()
        await self._set(bool(on))

    async def read_pressure(self) -> PressureReading:
        """Vacuum at the tube; ``NotFitted`` without a sensor."""
        self._require_open()
        if not self.has_pressure_sensor:
            raise NotFitted(
                f"{self.name}: no pressure sensor fitted (pick.vacuum.pressure_sensor_fitted "
                "is false)"
            )
        return await self._read_pressure()

    @abstractmethod
    async def _set(self, on: bool) -> None: ...

    @abstractmethod
    async def _read_pressure(self) -> PressureReading:
        """The sensor (fitted); ``SensorFault`` outside its range."""


class Camera(Device):
    """The RGB-D camera."""

    name = "camera"

    async def capture(self) -> Frame:
        """The newest frame; ``DeviceTimeout`` if none arrives within the configured time, and
        ``SensorFault`` for a frame whose arrays do not match each other or its intrinsics."""
        self._require_open()
        frame = await self._capture()
        check_frame(self.name, frame)
        return frame

    @abstractmethod
    async def _capture(self) -> Frame: ...


def check_frame(device: str, frame: Frame) -> None:
    """``SensorFault`` unless ``rgb`` is (H, W, 3) uint8 and ``depth_m`` (H, W) float32 with H, W
    the intrinsics' size."""
    size = (frame.intrinsics.height_px, frame.intrinsics.width_px)
    rgb, depth = frame.rgb, frame.depth_m
    problems = []
    if rgb.dtype != np.uint8 or rgb.shape != (*size, 3):
        problems.append(f"rgb is {rgb.dtype} {rgb.shape}, expected uint8 {(*size, 3)}")
    if depth.dtype != np.float32 or depth.shape != size:
        problems.append(f"depth_m is {depth.dtype} {depth.shape}, expected float32 {size}")
    if problems:
        raise SensorFault(f"{device}: malformed frame: " + "; ".join(problems))


class Platform(Device):
    """The vehicle the arm rides on, moved along the row between tree sections."""

    name = "platform"

    async def advance(self) -> None:
        """Move on to the next section of the row; returns once the platform stands still."""
        self._require_open()
        await self._advance()

    @abstractmethod
    async def _advance(self) -> None: ...
