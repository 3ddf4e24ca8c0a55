"""The ``sim`` backend: the simulated robot, in process, on the running loop's clock.

``open_sim_robot(config)`` yields a ``SimRobot``: the ``Robot`` bundle with every device open,
plus ``world``, the plant behind them (ground truth, the firmware API, faults) for tests,
benchmarks and the ``harvestd sim`` command. The world starts at the loop's time when the
robot is opened, so the same code runs on virtual time and on the wall clock. On virtual time
it installs the simulated OS scheduler's wake-up jitter on the loop while it is open
(``scheduler.WakeJitter``, ``sim.disturbances.wake_jitter``): the wall clock has its own.

Its camera is the simulated one, rendering this world: ``camera.kind: realsense`` is refused with
a ``ConfigError`` (a real camera would not see the simulated tree; ``kind: emulated`` or
``serial`` drive a RealSense).
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from contextlib import AsyncExitStack, asynccontextmanager
from dataclasses import dataclass, field

from harvestd import clock
from harvestd.config import HarvestdConfig
from harvestd.drivers.robot import Robot, open_devices
from harvestd.drivers.sim.camera import SimCamera
from harvestd.drivers.sim.devices import (
    HostLink,
    SimCounter,
    SimPlatform,
    SimPrismatic,
    SimServos,
    SimVacuum,
)
from harvestd.drivers.sim.scheduler import WakeJitter
from harvestd.drivers.sim.world import World
from harvestd.errors import ConfigError


@dataclass(frozen=True, slots=True)
class SimRobot(Robot):
    """The simulated robot's devices and the world they act on."""

    world: World = field(kw_only=True)


def check_sim_config(config: HarvestdConfig) -> None:
    """``ConfigError`` for the settings this backend cannot honour."""
    if config.camera.kind != "sim":
        raise ConfigError(
            [
                f"camera.kind: {config.camera.kind!r} cannot be used with drivers.kind: sim "
                "(its camera renders the simulated tree); use camera.kind: sim, or drivers.kind: "
                "serial or emulated"
            ]
        )


def build_sim_robot(config: HarvestdConfig, world: World) -> SimRobot:
    """The devices on ``world``, not yet open; ``ConfigError`` for a setting the simulated
    robot cannot honour."""
    check_sim_config(config)
    line = HostLink(world, config)  # servos, carriage and vacuum share the pulse board's line
    return SimRobot(
        servos=SimServos(world, config, line),
        counter=SimCounter(world, config),
        prismatic=SimPrismatic(world, config, line),
        vacuum=SimVacuum(world, config, line),
        camera=SimCamera(world, config),
        platform=SimPlatform(world, config),
        world=world,
    )


@asynccontextmanager
async def open_sim_robot(config: HarvestdConfig) -> AsyncIterator[SimRobot]:
    """A world starting now and the robot on it, every device open; all closed on exit."""
    loop = asyncio.get_running_loop()
    world = World(config, start_s=loop.time())
    robot = build_sim_robot(config, world)
    async with AsyncExitStack() as stack:
        if clock.is_virtual(loop) and config.sim.disturbances.on("wake_jitter"):
            jitter = WakeJitter(config.sim.scheduler, world.rng_for("scheduler"))
            stack.enter_context(jitter.installed(loop))
        await open_devices(stack, robot)
        yield robot
