"""The plant's geometry against the controller's and the perception's, two derivations each.

``drivers/sim/geometry.py`` builds the arm and the camera from rigid transforms; the
controller writes eq. 1 out (``control/kinematics.py``) and the perception composes its own
camera pose (``perception/geometry.py``). They must agree to rounding; and the simulator must
not use the other two, or an error in them would move the simulated robot too.
"""

from __future__ import annotations

import ast
import math
from pathlib import Path

import numpy as np
import pytest

from harvestd.config import HarvestdConfig
from harvestd.config.camera import CameraConfig, ExtrinsicsConfig
from harvestd.control.kinematics import Joints, Links, forward, tube_axis, tube_rotation
from harvestd.drivers.sim.geometry import ArmChain, CameraGeometry
from harvestd.perception.geometry import (
    camera_to_base,
    intrinsics_from_config,
    project,
    ray_directions,
)

ARM = HarvestdConfig().arm
CHAIN = ArmChain.from_config(ARM)
LINKS = Links(ARM.d1_m, ARM.d2_m, ARM.d3_m)
SIM_PACKAGE = Path(__file__).resolve().parents[2] / "harvestd" / "drivers" / "sim"


def _random_joints(rng: np.random.Generator, n: int) -> list[Joints]:
    # Whole turns, not just the joint limits: a sign or an axis wrong anywhere shows.
    return [
        Joints(
            float(rng.uniform(-math.pi, math.pi)),
            float(rng.uniform(-math.pi, math.pi)),
            float(rng.uniform(-1.0, 1.0)),
        )
        for _ in range(n)
    ]


def test_the_chain_puts_the_mouth_where_eq_1_does() -> None:
    for q in _random_joints(np.random.default_rng(1), 2000):
        mouth, axis = CHAIN.pose(q.pan_rad, q.tilt_rad, q.prismatic_m)
        p = forward(LINKS, q)
        assert mouth == pytest.approx((p.x_m, p.y_m, p.z_m), abs=1e-12)
        assert axis == pytest.approx(tube_axis(q), abs=1e-12)


def test_the_chain_turns_the_tube_frame_as_the_controller_does() -> None:
    """The whole tube frame (the marker rides it), not only its axis."""
    for q in _random_joints(np.random.default_rng(3), 2000):
        frame = CHAIN.mouth_frame(q.pan_rad, q.tilt_rad, q.prismatic_m)
        assert np.array(tube_rotation(q)) == pytest.approx(frame[:3, :3], abs=1e-12)


def test_the_chain_along_a_path_is_the_chain_at_each_point() -> None:
    joints = _random_joints(np.random.default_rng(2), 7)
    mouths, axes = CHAIN.along_path(
        [q.pan_rad for q in joints], [q.tilt_rad for q in joints], [q.prismatic_m for q in joints]
    )
    for q, mouth, axis in zip(joints, mouths, axes, strict=True):
        assert (mouth, axis) == CHAIN.pose(q.pan_rad, q.tilt_rad, q.prismatic_m)


def test_the_chain_is_the_arm_described_in_words() -> None:
    d1, d2, d3 = ARM.d1_m, ARM.d2_m, ARM.d3_m
    # Straight ahead: the mouth is d3 in front of the centre, which rides the carriage.
    assert CHAIN.mouth(0.0, 0.0, 0.25) == pytest.approx((0.25 + d3, d2, d1), abs=1e-15)
    # Tilt > 0 takes the mouth down, pan > 0 to the left; a quarter turn points the tube so.
    assert CHAIN.axis(0.0, math.pi / 2) == pytest.approx((0.0, 0.0, -1.0), abs=1e-15)
    assert CHAIN.axis(math.pi / 2, 0.0) == pytest.approx((0.0, 1.0, 0.0), abs=1e-15)
    # Tilt is the outer joint: with the tube turned fully left, tilting it only spins it.
    assert CHAIN.mouth(math.pi / 2, 0.7, 0.0) == pytest.approx((0.0, d2 + d3, d1), abs=1e-15)
    frame = CHAIN.mouth_frame(0.3, -0.4, 0.1)
    rotation = frame[:3, :3]
    assert rotation @ rotation.T == pytest.approx(np.eye(3), abs=1e-15)
    assert np.linalg.det(rotation) == pytest.approx(1.0)


def test_the_mouth_moves_at_most_d3_per_radian_and_with_the_carriage() -> None:
    """The bound the world uses to skip the mouth's path when no apple is within reach."""
    rng = np.random.default_rng(3)
    for a, b in zip(_random_joints(rng, 500), _random_joints(rng, 500), strict=True):
        moved = math.dist(
            CHAIN.mouth(a.pan_rad, a.tilt_rad, a.prismatic_m),
            CHAIN.mouth(b.pan_rad, b.tilt_rad, b.prismatic_m),
        )
        bound = ARM.d3_m * (abs(a.pan_rad - b.pan_rad) + abs(a.tilt_rad - b.tilt_rad))
        assert moved <= bound + abs(a.prismatic_m - b.prismatic_m) + 1e-12


@pytest.mark.parametrize("seed", range(5))
def test_the_camera_pose_is_the_perceptions(seed: int) -> None:
    rng = np.random.default_rng(seed)
    extrinsics = ExtrinsicsConfig(
        x_m=float(rng.uniform(-1, 1)),
        y_m=float(rng.uniform(-1, 1)),
        z_m=float(rng.uniform(-1, 1)),
        roll_deg=float(rng.uniform(-180, 180)),
        pitch_deg=float(rng.uniform(-90, 90)),
        yaw_deg=float(rng.uniform(-180, 180)),
    )
    camera = CameraConfig(extrinsics=extrinsics)
    plant = CameraGeometry(camera)
    theirs = camera_to_base(extrinsics)
    optical = rng.uniform(-2.0, 2.0, (50, 3))
    assert plant.to_base(optical) == pytest.approx(theirs.apply(optical), abs=1e-12)
    base = rng.uniform(-2.0, 2.0, (50, 3))
    assert plant.to_optical(base) == pytest.approx(theirs.inverse().apply(base), abs=1e-12)
    ahead = optical + np.array([0.0, 0.0, 3.0])  # in front of the camera
    pixels = [plant.pixel(p) for p in ahead]
    intrinsics = intrinsics_from_config(camera.intrinsics)
    assert np.array(pixels) == pytest.approx(project(ahead, intrinsics), abs=1e-9)
    for mine, perceptions in zip(plant.ray_slopes(), ray_directions(intrinsics), strict=True):
        assert mine == pytest.approx(perceptions, abs=1e-15)


def test_the_camera_is_the_one_described_in_words() -> None:
    camera = CameraGeometry(CameraConfig())
    e = CameraConfig().extrinsics
    to_base = camera.optical_to_base
    # The optical centre is where the body is; pitch > 0 looks forward and down.
    assert to_base[:3, 3] == pytest.approx([e.x_m, e.y_m, e.z_m])
    look = to_base[:3, 2]
    pitch = math.radians(e.pitch_deg)
    assert look == pytest.approx([math.cos(pitch), 0.0, -math.sin(pitch)], abs=1e-15)
    # The image's right is the robot's right (-y), its bottom is down-ish.
    assert to_base[:3, 0] == pytest.approx([0.0, -1.0, 0.0], abs=1e-15)
    assert to_base[2, 1] < 0.0
    # A point on the optical axis lands on the principal point.
    u, v = camera.pixel((0.0, 0.0, 1.5))
    assert (u, v) == (camera.intrinsics.cx_px, camera.intrinsics.cy_px)


def test_the_simulator_uses_neither_the_controllers_nor_the_perceptions_code() -> None:
    borrowed = []
    for source in sorted(SIM_PACKAGE.glob("*.py")):
        for node in ast.walk(ast.parse(source.read_text(encoding="utf-8"))):
            names = []
            if isinstance(node, ast.ImportFrom) and node.module is not None:
                names = [node.module]
            elif isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            for name in names:
                if name.startswith(("harvestd.control", "harvestd.perception", "harvestd.planner")):
                    borrowed.append(f"{source.name}: {name}")
    assert borrowed == []
