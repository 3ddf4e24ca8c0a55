"""Forward and inverse kinematics (eq. 1, 2), the Jacobian and the workspace checks."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from harvestd.config import HarvestdConfig
from harvestd.control.kinematics import (
    ArmModel,
    Joints,
    Point,
    forward,
    forward_yz,
    inverse,
    jacobian_yz,
    solve,
)
from harvestd.errors import UnreachableError

MODEL = ArmModel.from_config(HarvestdConfig().arm)
LINKS = MODEL.links
LIMIT = math.radians(25.0)

joints = st.builds(
    Joints,
    st.floats(-LIMIT, LIMIT),
    st.floats(-LIMIT, LIMIT),
    st.floats(0.0, 0.61),
)


@given(joints)
def test_ik_inverts_fk_across_the_workspace(q: Joints) -> None:
    back = inverse(LINKS, forward(LINKS, q))
    assert back.pan_rad == pytest.approx(q.pan_rad, abs=1e-9)
    assert back.tilt_rad == pytest.approx(q.tilt_rad, abs=1e-9)
    assert back.prismatic_m == pytest.approx(q.prismatic_m, abs=1e-9)


@given(joints)
def test_fk_inverts_ik_for_reachable_points(q: Joints) -> None:
    p = forward(LINKS, q)
    again = forward(LINKS, solve(MODEL, p))
    assert (again.x_m, again.y_m, again.z_m) == pytest.approx((p.x_m, p.y_m, p.z_m), abs=1e-9)


# The paper's validation targets (Section IV.A) and what eq. 2 gives for them. The paper lists
# tilt 8.6/-23.1/8.6 deg, which eq. 2 does not produce for its points: eq. 2 is what is tested.
PAPER_CASES = [
    ((0.6876, -0.0505, 0.011), -11.51, 4.40),
    ((0.5874, -0.1483, 0.3695), -19.85, -27.76),
    ((0.6936, 0.1938, 0.01), 8.64, 4.44),
]


@pytest.mark.parametrize(("target", "pan_deg", "tilt_deg"), PAPER_CASES)
def test_paper_cases_follow_eq2(
    target: tuple[float, float, float], pan_deg: float, tilt_deg: float
) -> None:
    q = inverse(LINKS, Point(*target))
    assert math.degrees(q.pan_rad) == pytest.approx(pan_deg, abs=0.01)
    assert math.degrees(q.tilt_rad) == pytest.approx(tilt_deg, abs=0.01)
    assert q.prismatic_m == pytest.approx(0.005, abs=0.0015)


def test_case_2_is_refused_under_the_default_tilt_limit() -> None:
    with pytest.raises(UnreachableError) as info:
        solve(MODEL, Point(0.5874, -0.1483, 0.3695))
    assert info.value.joint == "tilt"
    assert info.value.needed == pytest.approx(-27.76, abs=0.01)
    assert "-25.00" in str(info.value)


def test_cases_1_and_3_are_accepted() -> None:
    for target, _, _ in (PAPER_CASES[0], PAPER_CASES[2]):
        solve(MODEL, Point(*target))


def test_out_of_reach_lateral_target_names_pan() -> None:
    with pytest.raises(UnreachableError) as info:
        solve(MODEL, Point(0.8, 1.0, 0.0))
    assert info.value.joint == "pan"


def test_pan_limit_names_the_value_and_limit() -> None:
    y = LINKS.d2_m + LINKS.d3_m * math.sin(math.radians(30.0))
    with pytest.raises(UnreachableError) as info:
        solve(MODEL, Point(0.8, y, LINKS.d1_m))
    assert info.value.joint == "pan"
    assert info.value.needed == pytest.approx(30.0, abs=1e-6)


def test_carriage_stroke_is_checked() -> None:
    with pytest.raises(UnreachableError) as info:
        solve(MODEL, Point(1.5, LINKS.d2_m, LINKS.d1_m))
    assert info.value.joint == "prismatic"
    assert info.value.needed == pytest.approx(1.5 - LINKS.d3_m, abs=1e-9)
    with pytest.raises(UnreachableError):
        solve(MODEL, Point(0.5, LINKS.d2_m, LINKS.d1_m))


@given(st.floats(-LIMIT, LIMIT), st.floats(-LIMIT, LIMIT))
def test_jacobian_matches_finite_differences(pan: float, tilt: float) -> None:
    h = 1e-6
    jac = jacobian_yz(LINKS, pan, tilt)
    y_p, z_p = forward_yz(LINKS, pan + h, tilt)
    y_m, z_m = forward_yz(LINKS, pan - h, tilt)
    y_tp, z_tp = forward_yz(LINKS, pan, tilt + h)
    y_tm, z_tm = forward_yz(LINKS, pan, tilt - h)
    numeric = (
        ((y_p - y_m) / (2 * h), (y_tp - y_tm) / (2 * h)),
        ((z_p - z_m) / (2 * h), (z_tp - z_tm) / (2 * h)),
    )
    for row, num_row in zip(jac, numeric, strict=True):
        assert row == pytest.approx(num_row, abs=1e-6)
