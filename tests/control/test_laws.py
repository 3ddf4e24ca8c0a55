"""The velocity laws on an ideal integrator plant, and the saturation of their commands."""

from __future__ import annotations

import itertools
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from harvestd.config import HarvestdConfig
from harvestd.control.kinematics import ArmModel, JointLimits, forward_yz, jacobian_yz
from harvestd.control.laws import (
    JointVelocity,
    lyapunov,
    open_loop,
    saturate,
    saturate_joint,
    tracking_error,
)
from harvestd.control.trajectory import QuinticYZ, ReferenceSample

MODEL = ArmModel.from_config(HarvestdConfig().arm)
LINKS = MODEL.links
K = 8.0
DT = 1e-3


def _run(
    law: str, pan0: float, tilt0: float, ref: QuinticYZ, bias: tuple[float, float], seconds: float
) -> tuple[list[float], float]:
    """Integrate q' = omega + bias with Euler steps; return V over time and the final error."""
    pan, tilt = pan0, tilt0
    lyap: list[float] = []
    t = 0.0
    while t < seconds:
        r = ref.sample(t)
        if law == "lyapunov":
            w = lyapunov(LINKS, pan, tilt, r, K, K)
        else:
            w = open_loop(LINKS, pan, tilt, r)
        e_y, e_z = tracking_error(LINKS, pan, tilt, r)
        lyap.append(0.5 * (e_y**2 + e_z**2))
        pan += (w.pan_rad_s + bias[0]) * DT
        tilt += (w.tilt_rad_s + bias[1]) * DT
        t += DT
    e_y, e_z = tracking_error(LINKS, pan, tilt, ref.sample(t))
    return lyap, math.hypot(e_y, e_z)


@pytest.mark.parametrize(("pan0_deg", "tilt0_deg"), [(5.0, -4.0), (-10.0, 8.0), (0.0, 12.0)])
def test_lyapunov_drives_v_down_monotonically_from_offset_starts(
    pan0_deg: float, tilt0_deg: float
) -> None:
    y_goal, z_goal = forward_yz(LINKS, math.radians(-8.0), math.radians(6.0))
    # The reference starts at the home (y, z); the arm starts away from it.
    ref = QuinticYZ(LINKS.d2_m, LINKS.d1_m, y_goal, z_goal, 1.5)
    lyap, final = _run(
        "lyapunov", math.radians(pan0_deg), math.radians(tilt0_deg), ref, (0.0, 0.0), 3.0
    )
    assert lyap[0] > 1e-4
    # Monotone down to the Euler discretisation floor (V = 1e-9, an error of 45 um), where the
    # O(dt^2) curvature of eq. 1 that continuous-time Lyapunov analysis ignores takes over.
    steps = [(a, b) for a, b in itertools.pairwise(lyap) if a > 1e-9]
    assert len(steps) > 100
    assert all(b < a for a, b in steps)
    assert final < 1e-5


def test_bias_closed_loop_converges_open_loop_drifts() -> None:
    y_goal, z_goal = forward_yz(LINKS, math.radians(10.0), math.radians(-7.0))
    ref = QuinticYZ(LINKS.d2_m, LINKS.d1_m, y_goal, z_goal, 1.5)
    bias = (math.radians(0.5), math.radians(-0.4))  # a plant that runs 0.5 deg/s fast
    _, closed = _run("lyapunov", 0.0, 0.0, ref, bias, 3.0)
    _, opened = _run("open_loop", 0.0, 0.0, ref, bias, 3.0)
    # Constant bias b: closed loop settles at |b| d3 / k (~0.8 mm); open loop integrates it.
    assert closed < 1.5e-3
    assert opened > 0.015
    assert opened > 10 * closed


def test_open_loop_tracks_an_ideal_plant_exactly() -> None:
    y_goal, z_goal = forward_yz(LINKS, math.radians(-12.0), math.radians(9.0))
    ref = QuinticYZ(LINKS.d2_m, LINKS.d1_m, y_goal, z_goal, 1.5)
    _, final = _run("open_loop", 0.0, 0.0, ref, (0.0, 0.0), 2.0)
    assert final < 1e-3


LIMITS = JointLimits(math.radians(-25), math.radians(25), math.radians(60), math.radians(400))


@given(
    st.floats(math.radians(-25), math.radians(25)),
    st.floats(-50.0, 50.0),
    st.floats(-1.0, 1.0),
)
def test_saturation_bounds_velocity_acceleration_and_position(
    q: float, v: float, prev: float
) -> None:
    dt = 0.005
    out = saturate_joint(LIMITS, q, v, prev, dt)
    assert abs(out) <= LIMITS.max_velocity + 1e-12
    assert LIMITS.lower - 1e-12 <= q + out * dt <= LIMITS.upper + 1e-12
    # Toward a limit it can still stop before it at max acceleration.
    room = (LIMITS.upper - q) if out > 0 else (q - LIMITS.lower)
    assert out**2 <= 2 * LIMITS.max_acceleration * max(room, 0.0) + 1e-12
    # The rate limit holds unless the position guard forces a faster stop.
    if abs(out - prev) > LIMITS.max_acceleration * dt + 1e-12:
        assert abs(out) < abs(prev)


def test_saturation_at_the_limit_refuses_to_push_outward() -> None:
    at_upper = saturate_joint(LIMITS, LIMITS.upper, 1.0, 0.0, 0.005)
    assert at_upper <= 0.0
    inward = saturate_joint(LIMITS, LIMITS.upper, -1.0, 0.0, 0.005)
    assert inward < 0.0


def test_saturate_applies_to_both_joints() -> None:
    out = saturate(
        LIMITS, LIMITS, 0.0, 0.0, JointVelocity(10.0, -10.0), JointVelocity(1.0, -1.0), 0.005
    )
    assert out.pan_rad_s == pytest.approx(
        min(LIMITS.max_velocity, 1.0 + LIMITS.max_acceleration * 0.005)
    )
    assert out.tilt_rad_s == pytest.approx(-out.pan_rad_s)


_LIMIT = math.radians(25.0)


@given(
    st.floats(-_LIMIT, _LIMIT),
    st.floats(-_LIMIT, _LIMIT),
    st.floats(-0.5, 0.5),
    st.floats(-0.5, 0.5),
)
def test_the_laws_joint_velocities_give_the_wanted_mouth_velocity(
    pan: float, tilt: float, vy: float, vz: float
) -> None:
    # J (checked against finite differences in test_kinematics) maps the command back to v.
    y, z = forward_yz(LINKS, pan, tilt)
    w = open_loop(LINKS, pan, tilt, ReferenceSample(y, z, vy, vz, 0.0, 0.0))
    (a, b), (c, d) = jacobian_yz(LINKS, pan, tilt)
    assert a * w.pan_rad_s + b * w.tilt_rad_s == pytest.approx(vy, abs=1e-9)
    assert c * w.pan_rad_s + d * w.tilt_rad_s == pytest.approx(vz, abs=1e-9)


@pytest.mark.parametrize(("pan_deg", "tilt_deg"), [(88.0, 0.0), (0.0, -88.0), (120.0, 0.0)])
def test_the_laws_refuse_a_pose_near_a_singularity(pan_deg: float, tilt_deg: float) -> None:
    pan, tilt = math.radians(pan_deg), math.radians(tilt_deg)
    y, z = forward_yz(LINKS, pan, tilt)
    with pytest.raises(ValueError, match="singularity"):
        open_loop(LINKS, pan, tilt, ReferenceSample(y, z, 0.1, 0.1, 0.0, 0.0))
