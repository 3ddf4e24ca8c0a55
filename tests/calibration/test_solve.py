"""The solver against synthetic corners: a camera a few millimetres and tenths of a degree off
the configured one, seen through the pinhole with pixel noise (``synthetic.py``), the marker a
few millimetres off its configured place and solved with the camera."""

from __future__ import annotations

import math

import numpy as np
import pytest

from harvestd.calibration.poses import calibration_poses
from harvestd.calibration.solve import CalibrationRefused, Observation, Solution, solve
from harvestd.config import HarvestdConfig
from harvestd.config.camera import ExtrinsicsConfig
from harvestd.config.overrides import with_overrides
from harvestd.control.kinematics import ArmModel, Joints
from harvestd.perception.geometry import intrinsics_from_config
from tests.calibration.synthetic import observe, perturbed

CONFIG = with_overrides(HarvestdConfig(), {"calibration": {"solve_marker": True}})
LINKS = ArmModel.from_config(CONFIG.arm).links
INTRINSICS = intrinsics_from_config(CONFIG.camera.intrinsics)
# The finder's corner noise after averaging calibration.frames_per_pose frames, px.
NOISE_PX = 0.15


def _truth(seed: int) -> tuple[ExtrinsicsConfig, tuple[float, float, float]]:
    rng = np.random.default_rng(seed)
    m = CONFIG.marker
    marker = tuple(float(v) for v in np.array([m.x_m, m.y_m, m.z_m]) + rng.uniform(-5e-3, 5e-3, 3))
    return perturbed(CONFIG.camera.extrinsics, rng), (marker[0], marker[1], marker[2])


def _solve(observations: list[Observation], config: HarvestdConfig = CONFIG) -> Solution:
    return solve(
        LINKS, INTRINSICS, config.camera.extrinsics, config.marker, observations, config.calibration
    )


def _errors(solution: Solution, camera: ExtrinsicsConfig) -> tuple[float, float]:
    e = solution.extrinsics
    mm = math.dist((e.x_m, e.y_m, e.z_m), (camera.x_m, camera.y_m, camera.z_m)) * 1e3
    deg = max(
        abs(e.roll_deg - camera.roll_deg),
        abs(e.pitch_deg - camera.pitch_deg),
        abs(e.yaw_deg - camera.yaw_deg),
    )
    return mm, deg


@pytest.mark.parametrize("seed", range(5))
def test_twelve_poses_recover_the_camera_to_a_millimetre_and_a_fifth_of_a_degree(
    seed: int,
) -> None:
    camera, marker = _truth(seed)
    rng = np.random.default_rng(100 + seed)
    observations = observe(CONFIG, camera, marker, calibration_poses(CONFIG), rng, NOISE_PX)
    solution = _solve(observations)
    mm, deg = _errors(solution, camera)
    assert mm <= 1.0
    assert deg <= 0.2
    assert math.dist(solution.marker_m, marker) * 1e3 <= 1.5
    # The configured camera was off by millimetres: its corners were pixels off; the fit's
    # residual is the noise's (a 2-D residual of sigma 0.15 px per axis: RMS ~0.2 px).
    start_mm, _ = _errors(solution, CONFIG.camera.extrinsics)
    assert start_mm > 2.0 * mm
    assert solution.start_rms_px > 5.0 * solution.rms_px
    assert 0.1 < solution.rms_px < 0.35
    assert len(solution.pose_rms_px) == 12
    # The covariance's uncertainty is the size of the error, not far off it.
    assert 0.1 < max(solution.sigma_position_mm) < 1.0
    assert mm < 4.0 * max(solution.sigma_position_mm)


def test_noiseless_corners_are_solved_exactly() -> None:
    camera, marker = _truth(7)
    rng = np.random.default_rng(7)
    solution = _solve(observe(CONFIG, camera, marker, calibration_poses(CONFIG), rng, 0.0))
    mm, deg = _errors(solution, camera)
    assert mm < 1e-4
    assert deg < 1e-5
    assert solution.rms_px < 1e-4


def test_too_few_poses_seen_is_refused_before_any_fit() -> None:
    camera, marker = _truth(1)
    poses = calibration_poses(CONFIG)[:5]
    rng = np.random.default_rng(1)
    with pytest.raises(CalibrationRefused, match=r"seen at 5 poses.*min_poses_seen \(6\)") as info:
        _solve(observe(CONFIG, camera, marker, poses, rng, NOISE_PX))
    assert info.value.solution is None


def test_an_outlier_pose_is_refused_and_named() -> None:
    camera, marker = _truth(2)
    rng = np.random.default_rng(2)
    observations = observe(CONFIG, camera, marker, calibration_poses(CONFIG), rng, NOISE_PX)
    bad = observations[4]
    observations[4] = Observation(bad.joints, bad.corners_px + np.array([25.0, -18.0]))
    with pytest.raises(CalibrationRefused, match=r"pose 5 is an outlier") as info:
        _solve(observations)
    assert info.value.solution is not None
    assert info.value.solution.worst_pose == 4


def test_a_high_residual_is_refused() -> None:
    camera, marker = _truth(3)
    rng = np.random.default_rng(3)
    observations = observe(CONFIG, camera, marker, calibration_poses(CONFIG), rng, 1.0)
    with pytest.raises(CalibrationRefused, match=r"corner RMS is .* px > calibration.max_rms_px"):
        _solve(observations)


def test_poses_that_do_not_spread_are_refused() -> None:
    camera, marker = _truth(4)
    rng = np.random.default_rng(4)
    one = Joints(0.05, -0.05, 0.1)
    observations = observe(CONFIG, camera, marker, [one] * 12, rng, NOISE_PX)
    with pytest.raises(CalibrationRefused, match=r"singular|leave the camera loose"):
        _solve(observations)


def test_poses_close_together_leave_the_camera_loose() -> None:
    camera, marker = _truth(5)
    rng = np.random.default_rng(5)
    poses = [Joints(0.01 * i, -0.01 * i, 0.1 + 0.002 * i) for i in range(12)]
    observations = observe(CONFIG, camera, marker, poses, rng, NOISE_PX)
    with pytest.raises(CalibrationRefused, match=r"leave the camera loose|singular"):
        _solve(observations)


def test_the_marker_can_be_held_at_its_configured_place() -> None:
    camera, _ = _truth(6)
    m = CONFIG.marker
    rng = np.random.default_rng(6)
    held = CONFIG.model_copy(
        update={"calibration": CONFIG.calibration.model_copy(update={"solve_marker": False})}
    )
    observations = observe(
        held, camera, (m.x_m, m.y_m, m.z_m), calibration_poses(held), rng, NOISE_PX
    )
    solution = _solve(observations, held)
    assert solution.marker_m == (m.x_m, m.y_m, m.z_m)
    assert not solution.marker_solved
    assert solution.sigma_marker_mm == (0.0, 0.0, 0.0)
    mm, deg = _errors(solution, camera)
    assert mm <= 1.0
    assert deg <= 0.2


@pytest.mark.parametrize(
    ("corners", "message"),
    [
        (np.zeros((3, 2)), r"4 \(u, v\) pairs, got shape \(3, 2\)"),
        (np.full((4, 2), np.nan), "non-finite pixel"),
    ],
)
def test_a_malformed_observation_is_refused(corners: np.ndarray, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        Observation(Joints(0.0, 0.0, 0.1), corners)


def test_non_finite_joints_are_refused() -> None:
    with pytest.raises(ValueError, match="non-finite"):
        Observation(Joints(math.nan, 0.0, 0.1), np.zeros((4, 2)))
