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
from harvestd.motion import MotionResult, move_to
from harvestd.records import TRACE_SERIES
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


def test_a_recorded_trace_ends_where_the_motion_reports_it_ended() -> None:
    """The trace's last tick is the move's end as the motion measured it: the joints, the
    carriage, and the tube mouth's distance to the target (the record's approach error)."""
    config = config_from()
    model = ArmModel.from_config(config.arm)
    target = forward(model.links, Joints(math.radians(12.0), math.radians(-7.0), 0.35))

    async def main() -> MotionResult:
        async with open_sim_robot(config) as robot:
            feedback = Feedback(config, robot)
            carriage = Carriage(config, robot, feedback)
            await feedback.zero_at_home()
            return await move_to(config, robot, feedback, carriage, target, record_trace=True)

    motion = clock.run(main(), realtime=False)
    trace = motion.trace
    assert trace is not None
    n = len(trace.t_s)
    assert n > 50
    assert {len(getattr(trace, name)) for name in TRACE_SERIES} == {n}
    final = motion.joints_final
    assert (trace.pan_rad[-1], trace.tilt_rad[-1]) == (final.pan_rad, final.tilt_rad)
    assert trace.carriage_m[-1] == pytest.approx(final.prismatic_m, abs=1e-12)
    # The carriage was recorded on its way from home to the target, not only at the end.
    home = config.arm.home.prismatic_m
    assert trace.carriage_m[0] == pytest.approx(home, abs=READING_ERROR_M)
    assert max(trace.carriage_m) == pytest.approx(0.35, abs=config.control.prismatic_tolerance_m)
    mouth = (trace.x_m[-1], trace.y_m[-1], trace.z_m[-1])
    assert math.dist(mouth, (target.x_m, target.y_m, target.z_m)) == pytest.approx(
        motion.error_m, abs=1e-12
    )


def test_an_arrived_carriage_stays_arrived_and_sends_the_s2_no_further_leg() -> None:
    """A move's arrival is final. Nudged 6 mm off its target afterwards (beyond the 4 mm
    tolerance), the carriage is the supervisor's to judge against its hold: the move sends no
    trim leg, which would drive the carriage while it is meant to hold (a retry from where the
    arm stands once tripped ``carriage_drift`` so)."""
    config = config_from("")
    period = config.control.period_s

    async def main() -> tuple[list[bool], float, float | None]:
        async with open_sim_robot(config) as robot:
            feedback = Feedback(config, robot)
            carriage = Carriage(config, robot, feedback)
            await feedback.zero_at_home()
            loop = asyncio.get_running_loop()
            await carriage.move(0.2, config.control.prismatic_timeout_s)  # ticks until arrived
            hold = carriage.hold_m
            leg = robot.world.carriage.setpoint_m  # the S2's last command
            robot.world.carriage.position_m += 0.006  # by hand
            after = []
            for _ in range(40):
                await asyncio.sleep(period)
                after.append(await carriage.tick(loop.time(), period))
            return after, robot.world.carriage.setpoint_m - leg, hold

    after, new_command_m, hold = clock.run(main(), realtime=False)
    assert hold is not None
    assert all(after)
    assert new_command_m == 0.0
