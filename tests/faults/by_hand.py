"""What the operator does by hand after the pan/tilt reference is lost, done on the simulated
robot with the plant's truth standing in for their eyes: push the arm to its true home pose
with the drives disabled (which the counter cannot see), so that ``home(declare=True)`` can
declare it home."""

from __future__ import annotations

import asyncio
import math

from harvestd.drivers.sim.backend import SimRobot


def push_home_by_hand(robot: SimRobot) -> None:
    """Put pan and tilt at their home angles with the drives disabled: nothing is counted."""
    world = robot.world
    home = world.config.arm.home
    world.advance_to(asyncio.get_running_loop().time())
    world.pan.move_by_hand(math.radians(home.pan_deg))
    world.tilt.move_by_hand(math.radians(home.tilt_deg))
