"""Eq. 8 on the simulated robot: it settles below ``control.settle_tolerance_m`` in truth (the
plant's mouth at rest), the baselines do not, and the backlash model is what closes the gap
between the counted angles and the joints."""

from __future__ import annotations

import asyncio
import math
import statistics
from dataclasses import dataclass

import pytest

from harvestd import clock
from harvestd.carriage import Carriage
from harvestd.config import HarvestdConfig
from harvestd.control.kinematics import ArmModel, Joints, Point, forward
from harvestd.drivers.sim.backend import open_sim_robot
from harvestd.feedback import Feedback
from harvestd.motion import move_to
from tests.pick.pickrig import config_from

# Approaches from home and back, each joint driven both ways (deg, deg, m).
POSES = ((12.0, -7.0, 0.35), (-18.0, 15.0, 0.10), (20.0, 21.0, 0.45), (-9.0, -20.0, 0.25))


@dataclass(frozen=True)
class Move:
    settled: bool
    accepted: bool
    measured_yz_m: float
    true_yz_m: float
    carriage_off_m: float  # true carriage at the end against its target


def _moves(config: HarvestdConfig, law: str) -> list[Move]:
    model = ArmModel.from_config(config.arm)
    targets: list[Point] = []
    for pan, tilt, d in POSES:
        targets.append(forward(model.links, Joints(math.radians(pan), math.radians(tilt), d)))
        targets.append(forward(model.links, model.home))

    async def main() -> list[Move]:
        moves = []
        async with open_sim_robot(config) as robot:
            world = robot.world
            feedback = Feedback(config, robot)
            carriage = Carriage(config, robot, feedback)
            await feedback.zero_at_home()
            for target in targets:
                motion = await move_to(config, robot, feedback, carriage, target, law=law)
                rest = world.rest_mouth_m()
                moves.append(
                    Move(
                        motion.settled,
                        motion.accepted,
                        motion.yz_error_m,
                        math.hypot(rest[1] - target.y_m, rest[2] - target.z_m),
                        abs(world.joint_truth().prismatic_m - motion.joints_target.prismatic_m),
                    )
                )
        return moves

    return clock.run(main(), realtime=False)


@pytest.mark.parametrize("latency_s", [0.003, 0.005])
def test_eq8_settles_below_the_settle_tolerance_in_truth(latency_s: float) -> None:
    """Measured and true: every move ends settled, the mouth at rest within the settle
    tolerance of the target, also with the link's latency above the one the gains and the
    feed-forward assume."""
    config = config_from(f"sim:\n  link:\n    command_latency_s: {latency_s}\n")
    settle = config.control.settle_tolerance_m
    moves = _moves(config, "lyapunov")
    assert all(m.settled and m.accepted for m in moves)
    assert max(m.measured_yz_m for m in moves) <= settle
    assert max(m.true_yz_m for m in moves) <= settle
    # Both ends are required: the carriage is there too (its S2 accepts up to 3 tolerances).
    assert max(m.carriage_off_m for m in moves) <= 3 * config.control.prismatic_tolerance_m


def test_eq8_beats_open_loop_in_truth() -> None:
    """The same moves: open loop integrates what the pulse board makes of its rates (whole
    steps/s on timer ticks, the acceleration clamp) and keeps the error at t_f; eq. 8 sees it
    in the counts and removes it."""
    config = config_from()
    eq8 = statistics.mean(m.true_yz_m for m in _moves(config, "lyapunov"))
    open_loop = statistics.mean(m.true_yz_m for m in _moves(config, "open_loop"))
    assert eq8 < 0.5 * config.control.settle_tolerance_m
    assert open_loop > 2.0 * eq8


def test_without_the_backlash_model_the_truth_stays_half_a_backlash_off() -> None:
    """With the model off (backlash_deg 0) eq. 8 still settles on the counted angles, but the
    joints sit half their backlash behind them: the true error is what the model removes."""
    config = config_from("arm:\n  pan:\n    backlash_deg: 0.0\n  tilt:\n    backlash_deg: 0.0\n")
    moves = _moves(config, "lyapunov")
    assert max(m.measured_yz_m for m in moves) <= config.control.settle_tolerance_m
    # Half the tilt backlash (0.2 deg) at the 0.70 m tube is 1.2 mm, half the pan's 0.6 mm.
    assert statistics.mean(m.true_yz_m for m in moves) > 0.7e-3


def test_the_belief_follows_the_joints_through_reversals() -> None:
    """Pan and tilt driven back and forth by velocity commands: at rest, the backlash-corrected
    angles are the true joints (to a count); the counted angles are half a backlash off."""
    config = config_from()

    async def main() -> list[tuple[tuple[float, float], tuple[float, float], tuple[float, float]]]:
        ends = []
        async with open_sim_robot(config) as robot:
            world = robot.world
            feedback = Feedback(config, robot)
            await feedback.zero_at_home()
            loop = asyncio.get_running_loop()
            for w_pan, w_tilt in ((0.2, -0.1), (-0.05, 0.15), (0.01, -0.3), (-0.2, 0.02)):
                await robot.servos.set_velocity(w_pan, w_tilt)
                for _ in range(40):
                    await asyncio.sleep(0.005)
                    await feedback.revolute(loop.time())
                await robot.servos.stop()
                await asyncio.sleep(0.2)
                believed = await feedback.revolute(loop.time())
                counted = feedback.joints_from(await robot.counter.read())
                truth = world.joint_truth()
                ends.append((believed, counted, (truth.pan_rad, truth.tilt_rad)))
        return ends

    pan_count = 1.0 / config.arm.pan.counts_per_rad
    tilt_count = 1.0 / config.arm.tilt.counts_per_rad
    for believed, counted, truth in clock.run(main(), realtime=False):
        assert believed[0] == pytest.approx(truth[0], abs=pan_count)
        assert believed[1] == pytest.approx(truth[1], abs=tilt_count)
        assert abs(counted[0] - truth[0]) == pytest.approx(
            0.5 * config.arm.pan.backlash_rad, abs=pan_count
        )
        assert abs(counted[1] - truth[1]) == pytest.approx(
            0.5 * config.arm.tilt.backlash_rad, abs=tilt_count
        )
