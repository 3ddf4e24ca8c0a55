"""The default joint limits on the simulated robot: the widest moves of the workspace, out and
home again, run on quintics as short as the limits allow (less the feedback's headroom), stay
within the pulse board's step rate and the joints' velocity limits, and ask the servos' shafts
less than their own limits (docs/simulation.md, Joint limits)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from harvestd import clock
from harvestd.carriage import Carriage
from harvestd.config import HarvestdConfig
from harvestd.control.kinematics import ArmModel, Joints, Point, forward, forward_yz
from harvestd.control.trajectory import fastest_duration
from harvestd.drivers.sim.backend import open_sim_robot
from harvestd.drivers.sim.world import TraceSample
from harvestd.feedback import Feedback
from harvestd.motion import MotionResult, move_to

CONFIG = HarvestdConfig()
MODEL = ArmModel.from_config(CONFIG.arm)
CORNERS_DEG = [(-25.0, -25.0), (25.0, 25.0), (25.0, -25.0), (-25.0, 25.0), (0.0, 0.0)]


def _reference_end_s(motion: MotionResult, target: Point) -> float:
    """When the recorded reference reached the target (s after the move began)."""
    trace = motion.trace
    assert trace is not None
    t = np.array(trace.t_s)
    off = np.hypot(np.array(trace.y_ref_m) - target.y_m, np.array(trace.z_ref_m) - target.z_m)
    at = np.flatnonzero(off < 1e-9)
    return float(t[at[0]])


def _moves() -> tuple[list[tuple[MotionResult, float, float]], list[TraceSample]]:
    """From home through the corners of the pan-tilt range and home again, the carriage out at
    0.3 m: each move with its reference's end and the fastest duration from where it began."""

    async def main() -> tuple[list[tuple[MotionResult, float, float]], list[TraceSample]]:
        moves = []
        async with open_sim_robot(CONFIG) as robot:
            feedback = Feedback(CONFIG, robot)
            carriage = Carriage(CONFIG, robot, feedback)
            await feedback.zero_at_home()
            pan, tilt = 0.0, 0.0
            for pan_deg, tilt_deg in CORNERS_DEG:
                joints = Joints(math.radians(pan_deg), math.radians(tilt_deg), 0.3)
                target = forward(MODEL.links, joints)
                y0, z0 = forward_yz(MODEL.links, pan, tilt)
                fastest = fastest_duration(
                    MODEL,
                    y0,
                    z0,
                    target.y_m,
                    target.z_m,
                    floor_s=CONFIG.control.trajectory.min_duration_s,
                    headroom=CONFIG.control.trajectory.headroom,
                )
                motion = await move_to(CONFIG, robot, feedback, carriage, target, record_trace=True)
                moves.append((motion, _reference_end_s(motion, target), fastest))
                pan, tilt = motion.joints_final.pan_rad, motion.joints_final.tilt_rad
            return moves, list(robot.world.trace)

    return clock.run(main(), realtime=False)


@pytest.fixture(scope="module")
def moves() -> tuple[list[tuple[MotionResult, float, float]], list[TraceSample]]:
    return _moves()


def test_every_move_and_the_way_home_run_the_fastest_quintic_and_settle(
    moves: tuple[list[tuple[MotionResult, float, float]], list[TraceSample]],
) -> None:
    period = CONFIG.control.period_s
    for motion, reference_s, fastest_s in moves[0]:
        assert motion.settled
        assert reference_s == pytest.approx(fastest_s, abs=period + 1e-9)
        assert motion.yz_error_m <= CONFIG.control.tolerance_m
    # The corner-to-corner swings are long enough that the joint limits, not the floor, set them.
    assert max(f for _, _, f in moves[0]) > 1.5 * CONFIG.control.trajectory.min_duration_s


def test_the_pulses_and_the_shafts_stay_within_their_limits(
    moves: tuple[list[tuple[MotionResult, float, float]], list[TraceSample]],
) -> None:
    trace = moves[1]
    arm, servos = CONFIG.arm, CONFIG.sim.servos
    dt = CONFIG.sim.substep_s
    for axis, joint in (("pan", arm.pan), ("tilt", arm.tilt)):
        pulses = np.array([getattr(s, f"{axis}_pulse_hz") for s in trace])
        shaft = np.array([getattr(s, f"{axis}_shaft_rad_s") for s in trace])
        joint_rad = np.array([getattr(s, f"{axis}_joint_rad") for s in trace])
        assert np.max(np.abs(pulses)) <= arm.max_step_rate_hz
        assert arm.max_step_rate_hz <= servos.max_rate_hz
        # The joint itself: within its velocity limit (2 % for the shaft's lag catching up).
        joint_speed = np.abs(np.diff(joint_rad)) / dt
        assert np.max(joint_speed) <= 1.02 * joint.max_velocity_rad_s
        # The servo is asked less than its own limits: it never becomes the binding one.
        shaft_rev_s = np.abs(shaft) / (2.0 * math.pi)
        assert np.max(shaft_rev_s) * 60.0 < 0.9 * servos.shaft_speed_limit_rpm
        shaft_accel = np.abs(np.diff(shaft)) / dt / (2.0 * math.pi)
        assert np.max(shaft_accel) < 0.9 * servos.shaft_accel_limit_rev_s2


@pytest.mark.parametrize(("pan_deg", "tilt_deg"), [(2.0, 0.0), (0.0, 2.0), (1.5, -1.0)])
def test_a_short_move_takes_the_quintics_own_bound(pan_deg: float, tilt_deg: float) -> None:
    """Near home the joint path of the (y, z) quintic is itself nearly a quintic in each joint,
    so the fastest duration is the analytic one: the largest of 15/8 · Δq / v_max and
    sqrt(10/√3 · Δq / a_max) over the joints (to 1 %)."""
    start = Joints(0.0, 0.0, 0.0)
    end = Joints(math.radians(pan_deg), math.radians(tilt_deg), 0.0)
    y0, z0 = forward_yz(MODEL.links, start.pan_rad, start.tilt_rad)
    y1, z1 = forward_yz(MODEL.links, end.pan_rad, end.tilt_rad)
    analytic = max(
        max(
            15 / 8 * abs(d) / j.max_velocity,
            math.sqrt(10 / math.sqrt(3) * abs(d) / j.max_acceleration),
        )
        for d, j in ((end.pan_rad, MODEL.pan), (end.tilt_rad, MODEL.tilt))
    )
    assert fastest_duration(MODEL, y0, z0, y1, z1) == pytest.approx(analytic, rel=0.01)
