"""The detach on the simulated robot, called directly: a pressure detach ends when the apple
comes off, else pulls; where it leaves the carriage, and the set-point it records for a carriage
without a transducer."""

from __future__ import annotations

import asyncio
from dataclasses import dataclass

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


@dataclass(frozen=True)
class Detached:
    """What a detach at an apple did: its result, where the approach left the carriage, the
    set-point the feedback holds after, the true carriage before and after (metres), the
    stem's break in the plant (s after the detach began; None if it held) and the vacuum relay
    50 ms after."""

    result: DetachResult
    arrived_m: float
    setpoint_m: float
    truth_before_m: float
    truth_m: float
    let_go_s: float | None
    vacuum_on: bool


def _detach_at_an_apple(mode: str, fitted: bool, extra: str = "") -> Detached:
    """Approach the first reachable apple with the carriage out beyond 0.15 m, and detach it."""
    config = config_from(PRESSURE.format(mode=mode, fitted=str(fitted).lower()) + extra)
    model = ArmModel.from_config(config.arm)

    async def main() -> Detached:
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
            t0 = asyncio.get_running_loop().time()
            truth_before = robot.world.joint_truth().prismatic_m
            result = await detach(config, robot, carriage)
            world = robot.world
            await asyncio.sleep(0.05)  # the relay's command latency
            world.advance_to(asyncio.get_running_loop().time())
            let_go = [e.t_s - t0 for e in world.vacuum.events if e.kind == "detach"]
            return Detached(
                result,
                motion.joints_final.prismatic_m,
                feedback.carriage_setpoint_m,
                truth_before,
                world.joint_truth().prismatic_m,
                let_go[0] if let_go else None,
                world.vacuum.on,
            )

    return clock.run(main(), realtime=False)


STRONG_STEMS = "sim:\n  scene:\n    stem_hold_median_s: {s}\n    stem_hold_sigma: 0.0\n"


@pytest.mark.parametrize("fitted", [True, False])
def test_a_pressure_detach_ends_when_the_apple_comes_off(fitted: bool) -> None:
    rules = config_from().pick.detach
    d = _detach_at_an_apple("pressure", fitted)
    assert (d.result.outcome, d.result.separated) == ("detached", True)
    assert d.let_go_s is not None
    # Soon after the stem let go (the dip and recovery take ~0.13 s), not after the full hold.
    assert d.let_go_s < d.result.duration_s < d.let_go_s + 0.2
    assert d.result.duration_s < rules.hold_s
    # Nothing pulled: the carriage is where the approach left it.
    assert d.setpoint_m == pytest.approx(d.arrived_m, abs=0.004)
    # Not pulled back (a pull goes 8 cm); without a transducer the approach ends on the S2's
    # settling time, and the carriage may still be coming to rest a few mm further on.
    assert d.truth_before_m - 0.002 < d.truth_m < d.truth_before_m + 0.01
    assert d.vacuum_on  # it holds the apple for the return


@pytest.mark.parametrize("fitted", [True, False])
def test_a_stem_that_outlasts_the_hold_is_pulled_and_the_pull_back_recorded(
    fitted: bool,
) -> None:
    rules = config_from().pick.detach
    d = _detach_at_an_apple("pressure", fitted, STRONG_STEMS.format(s=1.4))
    assert d.result.outcome == "detached"
    assert d.let_go_s is not None
    assert d.let_go_s > rules.hold_s  # the pull broke it
    assert d.result.duration_s > d.let_go_s
    pull_to = d.arrived_m - rules.pull_back_m
    assert d.setpoint_m == pytest.approx(pull_to, abs=1e-12)  # Feedback.carriage() without a BTL6
    if fitted:
        assert d.result.carriage_m == pytest.approx(d.truth_m, abs=0.02)  # as the BTL6 reads it
    else:
        assert d.result.carriage_m == pytest.approx(pull_to, abs=1e-12)
    # Back from the tree where the apple was: not the approach's carriage position.
    assert d.result.carriage_m < d.arrived_m - 0.2 * rules.pull_back_m
    assert d.vacuum_on


def test_a_stem_too_strong_to_pull_is_a_slip_with_the_vacuum_off() -> None:
    d = _detach_at_an_apple("pressure", True, STRONG_STEMS.format(s=20.0))
    assert d.result.outcome == "slipped"  # pulled out of the mouth
    assert d.let_go_s is None
    assert not d.vacuum_on


def test_an_open_loop_detach_leaves_the_carriage_where_the_approach_did() -> None:
    d = _detach_at_an_apple("open_loop", True)
    assert d.result.outcome == "detached"
    assert d.result.duration_s == pytest.approx(config_from().pick.detach.hold_s, abs=0.01)
    assert d.result.carriage_m == d.arrived_m
    assert d.truth_m == pytest.approx(d.arrived_m, abs=0.0015)
    assert d.setpoint_m == pytest.approx(d.arrived_m, abs=0.004)  # the approach's own set-point
