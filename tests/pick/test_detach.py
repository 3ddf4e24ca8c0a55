"""The detach on the simulated robot, called directly: where it leaves the carriage, and the
set-point it records for a carriage without a transducer."""

from __future__ import annotations

import pytest

from harvestd import clock
from harvestd.carriage import Carriage
from harvestd.control.kinematics import ArmModel
from harvestd.detach import DetachResult, detach
from harvestd.drivers.sim.backend import open_sim_robot
from harvestd.feedback import Feedback
from harvestd.motion import move_to
from harvestd.planner import mouth_target
from tests.pick.pickrig import config_from

PRESSURE = (
    "pick:\n  detach:\n    mode: {mode}\narm:\n  prismatic:\n    transducer_fitted: {fitted}\n"
)


def _detach_at_an_apple(mode: str, fitted: bool) -> tuple[DetachResult, float, float, float]:
    """Approach the first reachable apple and detach it: the result, where the approach left
    the carriage, the set-point the feedback holds after, and the true carriage (metres)."""
    config = config_from(PRESSURE.format(mode=mode, fitted=str(fitted).lower()))
    model = ArmModel.from_config(config.arm)

    async def main() -> tuple[DetachResult, float, float, float]:
        async with open_sim_robot(config) as robot:
            feedback = Feedback(config, robot)
            carriage = Carriage(config, robot, feedback)
            await feedback.zero_at_home()
            for apple in robot.world.scene.apples:
                found = mouth_target(model, tuple(apple.rest_m), apple.radius_m, 0.0)
                if not isinstance(found, str) and found.joints.prismatic_m > 0.15:
                    break
            else:
                raise AssertionError("the seeded scene has no reachable apple")
            motion = await move_to(config, robot, feedback, carriage, found.point)
            arrived = motion.joints_final.prismatic_m
            result = await detach(config, robot, carriage)
            truth = robot.world.joint_truth().prismatic_m
            return result, arrived, feedback.carriage_setpoint_m, truth

    return clock.run(main(), realtime=False)


@pytest.mark.parametrize("fitted", [True, False])
def test_a_pressure_detach_records_the_pull_back_and_says_where_it_left_the_carriage(
    fitted: bool,
) -> None:
    config = config_from()
    result, arrived, setpoint, truth = _detach_at_an_apple("pressure", fitted)
    assert result.outcome == "detached"
    pull_to = arrived - config.pick.detach.pull_back_m
    assert setpoint == pytest.approx(pull_to, abs=1e-12)  # Feedback.carriage() without a BTL6
    if fitted:
        assert result.carriage_m == pytest.approx(truth, abs=0.0015)  # as the BTL6 reads it
    else:
        assert result.carriage_m == pytest.approx(pull_to, abs=1e-12)
    # Either way, back from the tree where the apple was: not the approach's carriage position.
    assert truth == pytest.approx(pull_to, abs=0.02)
    assert result.carriage_m < arrived - 0.5 * config.pick.detach.pull_back_m


def test_an_open_loop_detach_leaves_the_carriage_where_the_approach_did() -> None:
    result, arrived, setpoint, truth = _detach_at_an_apple("open_loop", True)
    assert result.outcome == "detached"
    assert result.carriage_m == arrived
    assert truth == pytest.approx(arrived, abs=0.0015)
    assert setpoint == pytest.approx(arrived, abs=0.004)  # the approach's own set-point
