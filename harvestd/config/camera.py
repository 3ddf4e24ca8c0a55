"""The RGB-D camera: its kind, colour geometry and where it sits in the base frame."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from harvestd.config.base import Section


class IntrinsicsConfig(Section):
    """Pinhole model of the colour stream (depth is aligned to it). D435i colour at 1280x720."""

    width_px: int = Field(1280, ge=16, le=4096)
    height_px: int = Field(720, ge=16, le=4096)
    fx_px: float = Field(910.0, gt=0.0, le=10000.0)
    fy_px: float = Field(910.0, gt=0.0, le=10000.0)
    cx_px: float = Field(640.0, ge=0.0, le=4096.0)
    cy_px: float = Field(360.0, ge=0.0, le=4096.0)


class ExtrinsicsConfig(Section):
    """The camera body's pose in the base frame (x forward, y left, z up; metres, degrees).

    Roll, pitch, yaw rotate the body about its x, y, z axes (pitch > 0 looks down). The optical
    frame (z forward, x right, y down) is fixed to the body.
    """

    x_m: float = Field(-0.30, ge=-5.0, le=5.0)
    y_m: float = Field(0.09, ge=-5.0, le=5.0)
    z_m: float = Field(0.55, ge=-5.0, le=5.0)
    roll_deg: float = Field(0.0, ge=-180.0, le=180.0)
    pitch_deg: float = Field(18.0, ge=-90.0, le=90.0)
    yaw_deg: float = Field(0.0, ge=-180.0, le=180.0)


class CameraConfig(Section):
    """Which camera backend, its geometry and its depth range."""

    kind: Literal["sim", "realsense"] = "sim"
    fps: float = Field(30.0, gt=0.0, le=120.0)
    intrinsics: IntrinsicsConfig = IntrinsicsConfig()
    extrinsics: ExtrinsicsConfig = ExtrinsicsConfig()
    min_depth_m: float = Field(0.2, gt=0.0, le=10.0)
    max_depth_m: float = Field(3.0, gt=0.0, le=20.0)
    capture_timeout_s: float = Field(1.0, gt=0.0, le=30.0)
