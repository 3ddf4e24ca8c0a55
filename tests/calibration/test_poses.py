"""The calibration's poses: as many as asked, safe, spread, deterministic, in a short order."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from harvestd.calibration.poses import calibration_poses, candidates, marker_visible
from harvestd.config import HarvestdConfig
from harvestd.control.kinematics import ArmModel, Joints
from harvestd.errors import ConfigError

CONFIG = HarvestdConfig()
MODEL = ArmModel.from_config(CONFIG.arm)


def _path_length(poses: list[Joints]) -> float:
    start = [MODEL.home, *poses]
    return sum(
        math.dist((a.pan_rad, a.tilt_rad), (b.pan_rad, b.tilt_rad))
        for a, b in itertools.pairwise(start)
    )


@pytest.mark.parametrize("count", [4, 6, 12, 20])
def test_the_poses_are_within_the_margins_and_see_the_marker(count: int) -> None:
    cal = CONFIG.calibration
    poses = calibration_poses(CONFIG, count)
    assert len(poses) == count
    assert len(set(poses)) == count
    pan_m, tilt_m = math.radians(cal.pan_margin_deg), math.radians(cal.tilt_margin_deg)
    for q in poses:
        assert MODEL.pan.lower + pan_m - 1e-12 <= q.pan_rad <= MODEL.pan.upper - pan_m + 1e-12
        assert MODEL.tilt.lower + tilt_m - 1e-12 <= q.tilt_rad <= MODEL.tilt.upper - tilt_m + 1e-12
        assert cal.carriage_min_m <= q.prismatic_m <= cal.carriage_max_m
        assert marker_visible(CONFIG, q) is None


def test_the_poses_spread_to_the_corners_of_the_workspace() -> None:
    poses = calibration_poses(CONFIG, 12)
    pans = [q.pan_rad for q in poses]
    tilts = [q.tilt_rad for q in poses]
    carriages = [q.prismatic_m for q in poses]
    margin = math.radians(CONFIG.calibration.pan_margin_deg)
    assert max(pans) == pytest.approx(MODEL.pan.upper - margin)
    assert min(pans) == pytest.approx(MODEL.pan.lower + margin)
    assert max(tilts) - min(tilts) == pytest.approx(
        MODEL.tilt.upper - MODEL.tilt.lower - 2 * margin
    )
    assert min(carriages) == CONFIG.calibration.carriage_min_m
    assert max(carriages) == pytest.approx(CONFIG.calibration.carriage_max_m)


def test_the_order_is_deterministic_and_shorter_than_the_choice_order() -> None:
    first, again = calibration_poses(CONFIG, 12), calibration_poses(CONFIG, 12)
    assert first == again
    shuffled = list(first)
    np.random.default_rng(0).shuffle(shuffled)  # type: ignore[arg-type]
    assert _path_length(first) < _path_length(shuffled)


def test_a_marker_turned_away_from_the_camera_is_not_used() -> None:
    behind = CONFIG.model_copy(
        update={
            "camera": CONFIG.camera.model_copy(
                update={"extrinsics": CONFIG.camera.extrinsics.model_copy(update={"x_m": 2.5})}
            )
        }
    )
    assert "off the camera" in (marker_visible(behind, Joints(0.0, 0.0, 0.1)) or "")
    assert candidates(behind) == []
    with pytest.raises(ConfigError, match=r"calibration.poses: 12 poses asked for, but only 0"):
        calibration_poses(behind)


def test_a_marker_outside_the_image_is_not_used() -> None:
    narrow = HarvestdConfig.model_validate({"calibration": {"image_margin_px": 300.0}})
    assert all(marker_visible(narrow, q) is None for q in candidates(narrow))
    assert len(candidates(narrow)) < len(candidates(CONFIG))
    reason = next(
        marker_visible(narrow, q) for q in (Joints(MODEL.pan.upper, MODEL.tilt.upper, 0.05),)
    )
    assert reason is not None
    assert "leaves the image" in reason


def test_margins_that_leave_no_range_are_a_config_error() -> None:
    wide = HarvestdConfig.model_validate({"calibration": {"pan_margin_deg": 26.0}})
    with pytest.raises(ConfigError, match=r"calibration\.pan_margin_deg: leaves no pan range"):
        calibration_poses(wide)


def test_an_impossible_count_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="at least 1"):
        calibration_poses(CONFIG, 0)
