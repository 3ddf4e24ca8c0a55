"""Camera geometry: the extrinsics' conventions, their inverse, pinhole projection."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from harvestd.config.camera import ExtrinsicsConfig, IntrinsicsConfig
from harvestd.perception.geometry import (
    base_to_camera,
    camera_to_base,
    deproject,
    intrinsics_from_config,
    project,
)

K = intrinsics_from_config(IntrinsicsConfig())
angles = st.floats(-80.0, 80.0)


def test_default_camera_looks_forward_and_down_by_its_pitch() -> None:
    to_base = camera_to_base(ExtrinsicsConfig())
    pitch = math.radians(18.0)
    origin = np.array([-0.30, 0.09, 0.55])
    # 1 m along the optical axis: forward and down by the pitch, no sideways motion.
    expected = origin + np.array([math.cos(pitch), 0.0, -math.sin(pitch)])
    assert to_base.apply([0.0, 0.0, 1.0]) == pytest.approx(expected, abs=1e-12)
    # Optical x is to the right (base -y); optical y is down (base -z, tilted by the pitch).
    right = to_base.apply([1.0, 0.0, 0.0]) - origin
    down = to_base.apply([0.0, 1.0, 0.0]) - origin
    assert right == pytest.approx([0.0, -1.0, 0.0], abs=1e-12)
    assert down == pytest.approx([-math.sin(pitch), 0.0, -math.cos(pitch)], abs=1e-12)


def test_yaw_turns_the_view_to_the_left_and_roll_about_the_view() -> None:
    yawed = camera_to_base(ExtrinsicsConfig(x_m=0.0, y_m=0.0, z_m=0.0, pitch_deg=0.0, yaw_deg=90.0))
    assert yawed.apply([0.0, 0.0, 1.0]) == pytest.approx([0.0, 1.0, 0.0], abs=1e-12)
    rolled = camera_to_base(
        ExtrinsicsConfig(x_m=0.0, y_m=0.0, z_m=0.0, pitch_deg=0.0, roll_deg=90.0)
    )
    assert rolled.apply([0.0, 0.0, 1.0]) == pytest.approx([1.0, 0.0, 0.0], abs=1e-12)
    # Rolled +90 deg about its forward axis (its left side up), the image's right points down.
    assert rolled.apply([1.0, 0.0, 0.0]) == pytest.approx([0.0, 0.0, -1.0], abs=1e-12)


@given(
    roll=angles,
    pitch=angles,
    yaw=angles,
    x=st.floats(-2, 2),
    y=st.floats(-2, 2),
    z=st.floats(-2, 2),
    point=st.tuples(st.floats(-3, 3), st.floats(-3, 3), st.floats(-3, 3)),
)
def test_extrinsics_round_trip(
    roll: float,
    pitch: float,
    yaw: float,
    x: float,
    y: float,
    z: float,
    point: tuple[float, float, float],
) -> None:
    ext = ExtrinsicsConfig(x_m=x, y_m=y, z_m=z, roll_deg=roll, pitch_deg=pitch, yaw_deg=yaw)
    to_base, to_cam = camera_to_base(ext), base_to_camera(ext)
    p = np.array(point)
    assert to_cam.apply(to_base.apply(p)) == pytest.approx(p, abs=1e-9)
    assert to_base.then(to_cam).apply(p) == pytest.approx(p, abs=1e-9)
    r = to_base.rotation
    assert r @ r.T == pytest.approx(np.eye(3), abs=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-12)
    # Distances are kept: a rigid motion.
    q = p + np.array([0.1, -0.2, 0.3])
    assert np.linalg.norm(to_base.apply(q) - to_base.apply(p)) == pytest.approx(
        np.linalg.norm(q - p), abs=1e-12
    )


@given(u=st.floats(0, 1279), v=st.floats(0, 719), z=st.floats(0.2, 5.0))
def test_deproject_then_project_returns_the_pixel(u: float, v: float, z: float) -> None:
    p = deproject(u, v, z, K)
    assert p[2] == z
    assert project(p, K) == pytest.approx([u, v], abs=1e-9)


def test_principal_point_deprojects_onto_the_axis() -> None:
    assert deproject(640.0, 360.0, 1.5, K) == pytest.approx([0.0, 0.0, 1.5])
    assert deproject(640.0 + 910.0, 360.0, 2.0, K) == pytest.approx([2.0, 0.0, 2.0])
