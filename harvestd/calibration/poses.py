"""The poses a calibration visits: spread over the workspace, safe, in a short order. Pure.

Candidates are a grid over pan, tilt (each within its limits less the calibration's margin) and
the carriage (``carriage_min_m``..``carriage_max_m``). A candidate is kept only if every joint
is within its limits and the marker faces the configured camera (its normal within
``max_view_angle_deg`` of the line to the camera) with its 4 corners in front of the camera and
inside the image by ``image_margin_px``. Of those, ``poses`` are chosen by farthest-point
sampling in the joints' normalised ranges (the corners of the workspace first, which fix the
extrinsics best), then ordered by nearest neighbour from home so that the moves stay short.
Radians and metres; base frame x forward, y left, z up.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from harvestd.calibration.model import MARKER_NORMAL_IN_TUBE, corners_in_base, tube_pose
from harvestd.config import HarvestdConfig
from harvestd.control.kinematics import ArmModel, Joints, check_limits
from harvestd.errors import ConfigError, UnreachableError
from harvestd.perception.geometry import base_to_camera, intrinsics_from_config, project

FloatArray = npt.NDArray[np.float64]

_GRID = 9  # candidates per pan and tilt range
_CARRIAGE_STEPS = 4  # candidates along the carriage range


def _range(lower: float, upper: float, margin: float, name: str) -> tuple[float, float]:
    low, high = lower + margin, upper - margin
    if low > high:
        raise ConfigError(
            [f"calibration.{name}_margin_deg: leaves no {name} range inside its limits"]
        )
    return low, high


def marker_visible(config: HarvestdConfig, q: Joints) -> str | None:
    """Why the marker cannot be measured at ``q`` from the configured camera, or None if it can
    (facing the camera within the view angle, all corners in front and inside the image)."""
    cal, marker = config.calibration, config.marker
    model = ArmModel.from_config(config.arm)
    rotation, mouth = tube_pose(model.links, q)
    centre = rotation @ np.array([marker.x_m, marker.y_m, marker.z_m]) + mouth
    ext = config.camera.extrinsics
    to_camera = np.array([ext.x_m, ext.y_m, ext.z_m]) - centre
    normal = rotation @ MARKER_NORMAL_IN_TUBE
    cos_view = float(normal @ to_camera) / float(np.linalg.norm(to_camera))
    if cos_view < math.cos(math.radians(cal.max_view_angle_deg)):
        angle = math.degrees(math.acos(max(-1.0, min(1.0, cos_view))))
        return f"the marker is {angle:.0f} deg off the camera (max {cal.max_view_angle_deg:g})"
    optical = base_to_camera(ext).apply(
        corners_in_base(model.links, q, [marker.x_m, marker.y_m, marker.z_m], marker.size_m)
    )
    if not (optical[:, 2] > 0.0).all():
        return "the marker is behind the camera"
    intrinsics = intrinsics_from_config(config.camera.intrinsics)
    pixels = project(optical, intrinsics)
    margin = cal.image_margin_px
    inside = (
        (pixels[:, 0] >= margin)
        & (pixels[:, 0] <= intrinsics.width_px - 1 - margin)
        & (pixels[:, 1] >= margin)
        & (pixels[:, 1] <= intrinsics.height_px - 1 - margin)
    )
    if not inside.all():
        return f"the marker leaves the image (margin {margin:g} px)"
    return None


def candidates(config: HarvestdConfig) -> list[Joints]:
    """Every grid pose that is within the limits and sees the marker (module docstring)."""
    cal = config.calibration
    model = ArmModel.from_config(config.arm)
    pans = np.linspace(
        *_range(model.pan.lower, model.pan.upper, math.radians(cal.pan_margin_deg), "pan"), _GRID
    )
    tilts = np.linspace(
        *_range(model.tilt.lower, model.tilt.upper, math.radians(cal.tilt_margin_deg), "tilt"),
        _GRID,
    )
    carriages = np.linspace(cal.carriage_min_m, cal.carriage_max_m, _CARRIAGE_STEPS)
    kept: list[Joints] = []
    for d in carriages:
        for tilt in tilts:
            for pan in pans:
                q = Joints(float(pan), float(tilt), float(d))
                try:
                    check_limits(model, q)
                except UnreachableError:
                    continue
                if marker_visible(config, q) is None:
                    kept.append(q)
    return kept


def _normalised(config: HarvestdConfig, poses: list[Joints]) -> FloatArray:
    model = ArmModel.from_config(config.arm)
    cal = config.calibration
    spans = (
        model.pan.upper - model.pan.lower,
        model.tilt.upper - model.tilt.lower,
        max(cal.carriage_max_m - cal.carriage_min_m, 1e-9),
    )
    return np.array(
        [(q.pan_rad / spans[0], q.tilt_rad / spans[1], q.prismatic_m / spans[2]) for q in poses]
    )


def calibration_poses(config: HarvestdConfig, count: int | None = None) -> list[Joints]:
    """``count`` poses (default ``calibration.poses``) spread over the workspace, safe, in the
    order to visit them from home. ``ConfigError`` if fewer safe poses exist than asked for."""
    wanted = config.calibration.poses if count is None else count
    if wanted < 1:
        raise ConfigError([f"calibration.poses: {wanted} poses asked for; at least 1"])
    pool = candidates(config)
    if len(pool) < wanted:
        raise ConfigError(
            [
                f"calibration.poses: {wanted} poses asked for, but only {len(pool)} safe poses "
                "see the marker (widen the carriage range, narrow the margins, or check "
                "camera.extrinsics and marker)"
            ]
        )
    points = _normalised(config, pool)
    centre = points.mean(axis=0)
    chosen = [int(np.argmax(np.linalg.norm(points - centre, axis=1)))]  # a workspace corner
    nearest = np.linalg.norm(points - points[chosen[0]], axis=1)
    while len(chosen) < wanted:
        pick = int(np.argmax(nearest))
        chosen.append(pick)
        nearest = np.minimum(nearest, np.linalg.norm(points - points[pick], axis=1))
    return _short_order(config, [pool[i] for i in chosen])


def _short_order(config: HarvestdConfig, poses: list[Joints]) -> list[Joints]:
    """Nearest neighbour from home, in the normalised joint ranges."""
    model = ArmModel.from_config(config.arm)
    points = _normalised(config, poses)
    here = _normalised(config, [model.home])[0]
    left = list(range(len(poses)))
    order: list[int] = []
    while left:
        nxt = min(left, key=lambda i: (float(np.linalg.norm(points[i] - here)), i))
        order.append(nxt)
        left.remove(nxt)
        here = points[nxt]
    return [poses[i] for i in order]
