"""The approach's carriage on the simulated robot: a move ends with the carriage at rest on its
target, and the motion reports where it really is."""

from __future__ import annotations

import asyncio
import math

import pytest

from harvestd import clock
from harvestd.carriage import Carriage
from harvestd.control.kinematics import ArmModel, Joints, forward
from harvestd.drivers.sim.backend import open_sim_robot
from harvestd.feedback import Feedback
from harvestd.motion import move_to
from tests.pick.pickrig import config_from

# What a BTL6 reading may be off the true carriage: noise (0.2 mm, 1 sigma) and its 0.6 mm step.
READING_ERROR_M = 0.0015
CARRIAGE_TARGETS_M = (0.10, 0.30, 0.52, 0.20, 0.45, 0.05)


@pytest.mark.parametrize("mode", ["s2_setpoint", "host_pi"])
def test_a_move_ends_with_the_carriage_at_rest_where_the_motion_says(mode: str) -> None:
    config = config_from(f"arm:\n  prismatic:\n    mode: {mode}\n")
    model = ArmModel.from_config(config.arm)
    tolerance = config.control.prismatic_tolerance_m

    async def main() -> list[tuple[float, float, float, float]]:
        ends = []
        async with open_sim_robot(config) as robot:
            world = robot.world
            feedback = Feedback(config, robot)
            carriage = Carriage(config, robot, feedback)
            await feedback.zero_at_home()
            for i, d in enumerate(CARRIAGE_TARGETS_M):
                pan, tilt = math.radians(10.0 - 4.0 * i), math.radians(-6.0 + 3.0 * i)
                motion = await move_to(
                    config, robot, feedback, carriage, forward(model.links, Joints(pan, tilt, d))
                )
                at_end = world.joint_truth().prismatic_m
                await asyncio.sleep(0.3)
                later = world.joint_truth().prismatic_m
                ends.append(
                    (
                        motion.joints_target.prismatic_m,
                        motion.joints_final.prismatic_m,
                        at_end,
                        later,
                    )
                )
        return ends

    for target, reported, at_end, later in clock.run(main(), realtime=False):
        assert abs(reported - target) <= tolerance + 1e-9
        assert at_end == pytest.approx(reported, abs=READING_ERROR_M)
        # At rest: it does not go on past where the motion ended.
        assert later == pytest.approx(at_end, abs=0.001)
