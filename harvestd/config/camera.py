"""The RGB-D camera: its kind, colour geometry and where it sits in the base frame."""

from __future__ import annotations

from typing import Literal, Self

from pydantic import Field, model_validator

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


class RenderConfig(Section):
    """The simulated camera's picture (kind: sim only): foliage, background, light, depth errors.

    Distances in metres, base frame. The depth errors follow a D435 (noise, holes)."""

    leaves: int = Field(
        180, ge=0, le=5000, description="free leaves scattered through the canopy volume"
    )
    leaves_per_apple: int = Field(
        2, ge=0, le=20, description="extra leaves hung around each apple, some in front of it"
    )
    leaf_length_min_m: float = Field(0.05, gt=0.0, le=0.5, description="shortest leaf blade")
    leaf_length_max_m: float = Field(0.09, gt=0.0, le=0.5, description="longest leaf blade")
    branches: int = Field(5, ge=0, le=100, description="limbs across the canopy, plus a trunk")
    far_canopy_x_m: float = Field(
        2.4, ge=0.0, le=50.0, description="the next tree row, a textured wall at this x"
    )
    far_canopy_top_z_m: float = Field(1.4, ge=-10.0, le=50.0, description="its top; sky above")
    ground_z_m: float = Field(-1.0, ge=-10.0, le=10.0, description="the ground plane's height")
    ambient: float = Field(0.35, ge=0.0, le=1.0, description="light not from the sun, 0..1")
    depth_noise_m_per_m2: float = Field(
        0.003,
        ge=0.0,
        le=0.1,
        description="depth noise sigma = this * z^2 (stereo: error grows with the square of "
        "the distance; 3 mm at 1 m is a D435 at 1280x720 in good light)",
    )
    depth_dropout: float = Field(
        0.02, ge=0.0, le=1.0, description="fraction of pixels with no depth (0), at random"
    )
    edge_hole_px: int = Field(
        2, ge=0, le=20, description="band of missing depth around each depth discontinuity"
    )
    marker_noise_std: float = Field(
        3.0,
        ge=0.0,
        le=50.0,
        description="colour noise on the end-effector's marker plate, drawn afresh each frame: "
        "standard deviation in 0-255 levels",
    )


class CameraConfig(Section):
    """Which camera backend, its geometry and its depth range."""

    kind: Literal["sim", "realsense"] = "sim"
    fps: float = Field(30.0, gt=0.0, le=120.0)
    intrinsics: IntrinsicsConfig = IntrinsicsConfig()
    extrinsics: ExtrinsicsConfig = ExtrinsicsConfig()
    min_depth_m: float = Field(0.2, gt=0.0, le=10.0)
    max_depth_m: float = Field(3.0, gt=0.0, le=20.0)
    capture_timeout_s: float = Field(1.0, gt=0.0, le=30.0)
    render: RenderConfig = RenderConfig()

    @model_validator(mode="after")
    def _ordered(self) -> Self:
        if self.min_depth_m >= self.max_depth_m:
            raise ValueError(
                f"min_depth_m ({self.min_depth_m}) must be below max_depth_m ({self.max_depth_m})"
            )
        if self.render.leaf_length_min_m > self.render.leaf_length_max_m:
            raise ValueError("render.leaf_length_min_m must not exceed render.leaf_length_max_m")
        return self
