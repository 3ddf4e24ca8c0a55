"""Marker corners as a camera other than the configured one sees them: the test's truth.

The "true" camera is the configured one moved by a few millimetres and turned by a few tenths
of a degree; the true marker sits a few millimetres off its configured place. Corners are
projected through the true camera at the true joints, plus Gaussian pixel noise."""

from __future__ import annotations

import numpy as np

from harvestd.calibration.model import corners_in_base
from harvestd.calibration.solve import Observation
from harvestd.config import HarvestdConfig
from harvestd.config.camera import ExtrinsicsConfig
from harvestd.control.kinematics import ArmModel, Joints
from harvestd.perception.geometry import base_to_camera, intrinsics_from_config, project


def perturbed(
    extrinsics: ExtrinsicsConfig, rng: np.random.Generator, mm: float = 5.0, deg: float = 0.5
) -> ExtrinsicsConfig:
    """``extrinsics`` moved by up to ``mm`` per axis and turned by up to ``deg`` per angle."""
    dx, dy, dz = rng.uniform(-mm, mm, 3) * 1e-3
    dr, dp, dw = rng.uniform(-deg, deg, 3)
    return ExtrinsicsConfig(
        x_m=extrinsics.x_m + dx,
        y_m=extrinsics.y_m + dy,
        z_m=extrinsics.z_m + dz,
        roll_deg=extrinsics.roll_deg + dr,
        pitch_deg=extrinsics.pitch_deg + dp,
        yaw_deg=extrinsics.yaw_deg + dw,
    )


def observe(
    config: HarvestdConfig,
    true_camera: ExtrinsicsConfig,
    true_marker_m: tuple[float, float, float],
    poses: list[Joints],
    rng: np.random.Generator,
    noise_px: float,
) -> list[Observation]:
    """What the finder reports at each pose (joint readings = the true joints)."""
    links = ArmModel.from_config(config.arm).links
    intrinsics = intrinsics_from_config(config.camera.intrinsics)
    to_camera = base_to_camera(true_camera)
    out = []
    for q in poses:
        corners = corners_in_base(links, q, true_marker_m, config.marker.size_m)
        pixels = project(to_camera.apply(corners), intrinsics)
        out.append(Observation(q, pixels + rng.normal(0.0, noise_px, pixels.shape)))
    return out
