"""What the operator does by hand after the pan/tilt reference is lost, done on the simulated
robot with the plant's truth standing in for their eyes: jog the arm to its true home pose (in
the pulse board's positioning mode), so that ``home(declare=True)`` can declare it home."""

from __future__ import annotations

import asyncio
import math

from harvestd.drivers.sim.backend import SimRobot


async def jog_to_true_home(robot: SimRobot) -> None:
    """Move pan and tilt until the true joints are at their home angles (to the gearboxes'
    backlash), then stop. The carriage is left to homing, which sends it home itself."""
    world = robot.world
    config = world.config
    loop = asyncio.get_running_loop()
    world.advance_to(loop.time())
    truth = world.joint_truth()
    reading = await robot.counter.read()
    arm = config.arm
    # move_to takes angles from the counter's zero: shift where it is by the true offset.
    pan = reading.pan_counts / arm.pan.counts_per_rad - (
        truth.pan_rad - math.radians(arm.home.pan_deg)
    )
    tilt = reading.tilt_counts / arm.tilt.counts_per_rad - (
        truth.tilt_rad - math.radians(arm.home.tilt_deg)
    )
    await robot.servos.move_to(pan, tilt)
    await asyncio.sleep(config.drivers.link.heartbeat_ms / 1000.0)
    while True:
        world.advance_to(loop.time())
        if world.pan.is_idle() and world.tilt.is_idle():
            break
        await asyncio.sleep(0.02)
    await robot.servos.stop()
    await asyncio.sleep(0.05)  # the shafts settle behind the pulses
