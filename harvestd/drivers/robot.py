"""The robot as a bundle of devices, opened as one transaction through a lazy backend registry.

``drivers.kind`` in the YAML names the backend. Backends are imported only when asked for, so
the simulator never imports pyserial or pyrealsense2.
"""

from __future__ import annotations

import asyncio
import importlib
from collections.abc import AsyncIterator, Callable, Mapping
from contextlib import AbstractAsyncContextManager, AsyncExitStack, asynccontextmanager
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from harvestd import clock
from harvestd.config import HarvestdConfig
from harvestd.drivers.interfaces import (
    Camera,
    Device,
    Platform,
    PrismaticAxis,
    PulseCounter,
    RevoluteServos,
    Vacuum,
)
from harvestd.errors import ConfigError

if TYPE_CHECKING:
    from harvestd.drivers.serial.diagnostics import LinkStats

Backend = Callable[[HarvestdConfig], AbstractAsyncContextManager["Robot"]]

# name -> "module:callable"; the callable takes the config and returns an async context manager
# that yields a Robot whose devices are open.
BACKENDS: dict[str, str] = {
    "sim": "harvestd.drivers.sim.backend:open_sim_robot",
    "serial": "harvestd.drivers.serial.backend:open_serial_robot",
    "emulated": "harvestd.drivers.sim.emulated:open_emulated_robot",
    "firmware": "harvestd.drivers.sim.avr:open_firmware_robot",
}


@dataclass(frozen=True, slots=True)
class Robot:
    """Every device the pick cycle drives."""

    servos: RevoluteServos
    counter: PulseCounter
    prismatic: PrismaticAxis
    vacuum: Vacuum
    camera: Camera
    platform: Platform | None = None  # None: the operator moves the robot along the row
    # The serial links' counters by link name, live (none on the simulated robot's devices).
    link_stats: Mapping[str, LinkStats] = field(default_factory=dict)

    def devices(self) -> tuple[Device, ...]:
        """In opening order; closing runs in reverse."""
        devices: tuple[Device, ...] = (
            self.counter,
            self.servos,
            self.prismatic,
            self.vacuum,
            self.camera,
        )
        return devices if self.platform is None else (*devices, self.platform)


async def open_devices(stack: AsyncExitStack, robot: Robot) -> Robot:
    """Enter every device on ``stack`` in order. If one fails, the caller's stack closes those
    already open, in reverse, so a failed bring-up leaves nothing running."""
    for device in robot.devices():
        await stack.enter_async_context(device)
    return robot


def require_wall_clock(
    kind: str, why: str = "its bytes arrive in real time and a virtual clock times every reply out"
) -> None:
    """``ConfigError`` if the running loop is on virtual time: a backend whose bytes move on the
    wall clock (a serial port, a pseudo-tty) would see every reply time out on it."""
    if clock.time_jumps(asyncio.get_running_loop()):
        raise ConfigError(
            [f"drivers.kind: {kind} needs the wall clock (sim.realtime: true or --realtime): {why}"]
        )


def load_backend(kind: str) -> Backend:
    """The backend named ``kind``, imported now."""
    try:
        target = BACKENDS[kind]
    except KeyError:
        known = ", ".join(sorted(BACKENDS))
        raise ConfigError([f"drivers.kind: unknown backend {kind!r} (known: {known})"]) from None
    module_name, _, attr = target.partition(":")
    module = importlib.import_module(module_name)
    backend: Backend = getattr(module, attr)
    return backend


@asynccontextmanager
async def open_robot(config: HarvestdConfig) -> AsyncIterator[Robot]:
    """Bring up the configured robot; on exit every device is closed in reverse order."""
    async with load_backend(config.drivers.kind)(config) as robot:
        yield robot
