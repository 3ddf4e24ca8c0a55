"""The quintic reference (eq. 3, 4) and its fastest duration within the joint limits."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from harvestd.config import HarvestdConfig
from harvestd.control.kinematics import ArmModel, inverse_yz
from harvestd.control.trajectory import (
    QUINTIC_PEAK_ACCELERATION,
    QUINTIC_PEAK_VELOCITY,
    QuinticYZ,
    fastest_duration,
)

MODEL = ArmModel.from_config(HarvestdConfig().arm)


@given(
    st.floats(-0.2, 0.35),
    st.floats(-0.2, 0.3),
    st.floats(-0.2, 0.35),
    st.floats(-0.2, 0.3),
    st.floats(0.2, 5.0),
)
def test_six_boundary_conditions(y0: float, z0: float, y1: float, z1: float, tf: float) -> None:
    q = QuinticYZ(y0, z0, y1, z1, tf)
    start, end = q.sample(0.0), q.sample(tf)
    assert (start.y_m, start.z_m) == pytest.approx((y0, z0), abs=1e-12)
    assert (end.y_m, end.z_m) == pytest.approx((y1, z1), abs=1e-12)
    for s in (start, end):
        assert (s.vy_m_s, s.vz_m_s, s.ay_m_s2, s.az_m_s2) == pytest.approx((0, 0, 0, 0), abs=1e-12)


def test_samples_agree_with_the_polynomial_coefficients() -> None:
    q = QuinticYZ(0.1, 0.05, -0.05, 0.2, 1.7)
    (ay, az) = q.coefficients()
    for t in np.linspace(0.0, 1.7, 11):
        s = q.sample(float(t))
        assert s.y_m == pytest.approx(sum(a * t**i for i, a in enumerate(ay)), abs=1e-12)
        assert s.z_m == pytest.approx(sum(a * t**i for i, a in enumerate(az)), abs=1e-12)
        assert s.vy_m_s == pytest.approx(
            sum(i * a * t ** (i - 1) for i, a in enumerate(ay) if i), abs=1e-12
        )


def test_peak_velocity_and_acceleration_factors() -> None:
    distance, tf = 0.3, 2.0
    q = QuinticYZ(0.0, 0.0, distance, 0.0, tf)
    ts = np.linspace(0.0, tf, 20001)
    v = max(abs(q.sample(float(t)).vy_m_s) for t in ts)
    a = max(abs(q.sample(float(t)).ay_m_s2) for t in ts)
    assert v == pytest.approx(QUINTIC_PEAK_VELOCITY * distance / tf, rel=1e-6)
    assert a == pytest.approx(QUINTIC_PEAK_ACCELERATION * distance / tf**2, rel=1e-4)


def _joint_peaks(q: QuinticYZ, samples: int = 8001) -> tuple[list[float], list[float]]:
    """Joint velocity/acceleration peaks by differentiating the joint path in time."""
    ts = np.linspace(0.0, q.duration_s, samples)
    path = np.array(
        [inverse_yz(MODEL.links, q.sample(float(t)).y_m, q.sample(float(t)).z_m) for t in ts]
    )
    dt = ts[1] - ts[0]
    vel = np.gradient(path, dt, axis=0, edge_order=2)
    acc = np.gradient(vel, dt, axis=0, edge_order=2)
    return list(np.max(np.abs(vel), axis=0)), list(np.max(np.abs(acc), axis=0))


@pytest.mark.parametrize(
    ("start", "end"),
    [
        ((0.0889, 0.0635), (-0.0505, 0.011)),
        ((0.0889, 0.0635), (0.30, -0.15)),
        ((-0.1, 0.2), (0.3, 0.2)),
    ],
)
def test_fastest_duration_reaches_and_never_exceeds_a_limit(
    start: tuple[float, float], end: tuple[float, float]
) -> None:
    tf = fastest_duration(MODEL, *start, *end)
    v_peaks, a_peaks = _joint_peaks(QuinticYZ(*start, *end, tf))
    ratios = [
        v_peaks[0] / MODEL.pan.max_velocity,
        v_peaks[1] / MODEL.tilt.max_velocity,
        a_peaks[0] / MODEL.pan.max_acceleration,
        a_peaks[1] / MODEL.tilt.max_acceleration,
    ]
    assert max(ratios) <= 1.0 + 1e-3  # never exceeds (within the sampling of the check)
    assert max(ratios) >= 0.99  # and really reaches one limit
    # Any faster and a limit is broken.
    v_fast, a_fast = _joint_peaks(QuinticYZ(*start, *end, tf * 0.97))
    assert (
        max(
            v_fast[0] / MODEL.pan.max_velocity,
            v_fast[1] / MODEL.tilt.max_velocity,
            a_fast[0] / MODEL.pan.max_acceleration,
            a_fast[1] / MODEL.tilt.max_acceleration,
        )
        > 1.0
    )


def test_fastest_duration_floor() -> None:
    assert fastest_duration(MODEL, 0.1, 0.06, 0.1001, 0.06, floor_s=0.3) == 0.3


def test_duration_must_be_positive() -> None:
    with pytest.raises(ValueError, match="duration_s"):
        QuinticYZ(0.0, 0.0, 1.0, 1.0, 0.0)
    assert math.isfinite(QuinticYZ(0, 0, 1, 1, 1.0).sample(5.0).y_m)


@pytest.mark.parametrize("headroom", [0.8, 0.5])
def test_fastest_duration_leaves_the_headroom_of_every_limit(headroom: float) -> None:
    """With a headroom h the peaks reach h of one limit and no more of any: t_f grows by 1/h
    where a velocity binds and by 1/sqrt(h) where an acceleration does."""
    start, end = (0.0889, 0.0635), (0.30, -0.15)
    tf = fastest_duration(MODEL, *start, *end, headroom=headroom)
    v_peaks, a_peaks = _joint_peaks(QuinticYZ(*start, *end, tf))
    ratios = [
        v_peaks[0] / MODEL.pan.max_velocity,
        v_peaks[1] / MODEL.tilt.max_velocity,
        a_peaks[0] / MODEL.pan.max_acceleration,
        a_peaks[1] / MODEL.tilt.max_acceleration,
    ]
    assert headroom * 0.99 <= max(ratios) <= headroom * (1.0 + 1e-3)
    full = fastest_duration(MODEL, *start, *end)
    assert full / headroom**0.5 - 1e-9 <= tf <= full / headroom + 1e-9
    with pytest.raises(ValueError, match="headroom"):
        fastest_duration(MODEL, *start, *end, headroom=0.0)
