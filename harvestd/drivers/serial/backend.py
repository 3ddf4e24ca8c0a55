"""The ``serial`` backend: the robot on its two boards, brought up as one transaction.

``open_serial_robot(config)`` opens the counter board's link, then the pulse board's (the Uno
waits out its reset-on-open), then every device in the ``Robot`` order, all on one
``AsyncExitStack``: if anything fails, what is already open is closed in reverse, and a
refused port (``WrongDevice``) has been sent nothing but HELLO. It needs the wall clock: on
virtual time it refuses with ``ConfigError`` before opening anything.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from contextlib import AsyncExitStack, asynccontextmanager
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from harvestd.config import HarvestdConfig
from harvestd.drivers import wire
from harvestd.drivers.interfaces import Camera
from harvestd.drivers.robot import Robot, open_devices, require_wall_clock
from harvestd.drivers.serial.boards import (
    PulseBoardInputs,
    SerialCounter,
    SerialPrismatic,
    SerialServos,
    SerialVacuum,
)
from harvestd.drivers.serial.link import SerialLink

if TYPE_CHECKING:
    from harvestd.drivers.sim.world import World


@dataclass(frozen=True, slots=True)
class BoardLinks:
    """The host ends of the two boards' ports."""

    pulse: SerialLink
    counter: SerialLink


def make_links(
    config: HarvestdConfig, pulse_path: str | None = None, counter_path: str | None = None
) -> BoardLinks:
    """The two links, not yet open; ``*_path`` overrides the YAML's port path."""
    drivers = config.drivers
    configure = wire.Configure(
        watchdog_ms=drivers.link.watchdog_ms,
        vacuum_safe_on=int(config.pick.vacuum.safe_state == "on"),
        valve_null_mv=round(config.arm.prismatic.pi.null_v * 1000.0),
    )
    pulse_port = drivers.pulse_board
    counter_port = drivers.counter_board
    if pulse_path is not None:
        pulse_port = pulse_port.model_copy(update={"path": pulse_path})
    if counter_path is not None:
        counter_port = counter_port.model_copy(update={"path": counter_path})
    return BoardLinks(
        pulse=SerialLink("pulse board", pulse_port, drivers.link, wire.BoardKind.PULSE, configure),
        counter=SerialLink(
            "counter board", counter_port, drivers.link, wire.BoardKind.COUNTER, configure
        ),
    )


@dataclass(frozen=True, slots=True)
class SerialDevices:
    servos: SerialServos
    counter: SerialCounter
    prismatic: SerialPrismatic
    vacuum: SerialVacuum
    links: BoardLinks

    def robot_fields(self) -> dict[str, Any]:
        """The robot's device fields (``Robot(**these, camera=...)``), and its links' counters."""
        return {
            "servos": self.servos,
            "counter": self.counter,
            "prismatic": self.prismatic,
            "vacuum": self.vacuum,
            "link_stats": {
                link.name: link.stats for link in (self.links.pulse, self.links.counter)
            },
        }


def make_devices(config: HarvestdConfig, links: BoardLinks) -> SerialDevices:
    """The devices on the links (not yet open)."""
    drivers = config.drivers
    counter = SerialCounter(links.counter, drivers.counter_board.stream_hz)
    inputs = PulseBoardInputs(links.pulse, drivers.pulse_board.stream_hz)
    return SerialDevices(
        servos=SerialServos(links.pulse, config, counter),
        counter=counter,
        prismatic=SerialPrismatic(inputs, config),
        vacuum=SerialVacuum(inputs, config),
        links=links,
    )


def make_camera(config: HarvestdConfig, sim_world: World | None = None) -> Camera:
    """``camera.kind``: the RealSense, or the simulated camera on ``sim_world`` (by default a
    world of its own: a bench without a camera, whose tree does not see the real arm)."""
    if config.camera.kind == "realsense":
        from harvestd.drivers.realsense import RealSenseCamera

        return RealSenseCamera(config)
    from harvestd.drivers.sim.camera import SimCamera
    from harvestd.drivers.sim.world import World

    if sim_world is None:
        sim_world = World(config, start_s=asyncio.get_running_loop().time())
    return SimCamera(sim_world, config)


async def start_boards(
    stack: AsyncExitStack,
    config: HarvestdConfig,
    *,
    pulse_path: str | None = None,
    counter_path: str | None = None,
) -> SerialDevices:
    """The devices on both boards with their links up (closed when ``stack`` unwinds); build
    the camera before this: a simulated camera's set-up blocks the loop for about as long as
    the boards' watchdog, which would trip between a link coming up and its first command."""
    devices = make_devices(config, make_links(config, pulse_path, counter_path))
    await open_links(stack, devices.links)
    return devices


async def open_links(stack: AsyncExitStack, links: BoardLinks) -> None:
    """Open both links on ``stack``, the counter board first (it answers at once, while the
    Uno boots for about 2 s); they close in reverse when the stack unwinds."""
    for link in (links.counter, links.pulse):
        stack.push_async_callback(link.close)
        await link.open()


@asynccontextmanager
async def open_serial_robot(config: HarvestdConfig) -> AsyncIterator[Robot]:
    """The robot on the boards named in ``drivers``, every device open; closed on exit.
    ``ConfigError`` on virtual time, before any port is opened."""
    require_wall_clock("serial")
    camera = make_camera(config)
    async with AsyncExitStack() as stack:
        devices = await start_boards(stack, config)
        robot = Robot(**devices.robot_fields(), camera=camera)
        await open_devices(stack, robot)
        yield robot
