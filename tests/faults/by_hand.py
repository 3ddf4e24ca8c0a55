"""What the operator does by hand after the pan/tilt reference is lost, done on the simulated
robot with the plant's truth standing in for their eyes: push the arm to its true home pose
with the drives disabled (which the counter cannot see), so that ``home(declare=True)`` can
declare it home."""

from __future__ import annotations

import asyncio

from harvestd.control.kinematics import ArmModel
from harvestd.drivers.sim.backend import SimRobot


def push_home_by_hand(robot: SimRobot) -> None:
    """Put pan and tilt at their home angles with the drives disabled: nothing is counted."""
    world = robot.world
    home = ArmModel.from_config(world.config.arm).home
    world.advance_to(asyncio.get_running_loop().time())
    world.pan.move_by_hand(home.pan_rad)
    world.tilt.move_by_hand(home.tilt_rad)
