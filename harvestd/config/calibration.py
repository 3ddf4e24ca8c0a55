"""Camera calibration (``harvestd calibrate``): the poses the arm visits, how long it rests at
each, the limits a solution must meet to be kept, and where it is written.

The poses spread over the joint ranges less a margin; the carriage stays within
``carriage_min_m``..``carriage_max_m`` (clear of the canopy). A solution is refused if fewer
than ``min_poses_seen`` poses saw the marker, if its corner residual RMS exceeds
``max_rms_px``, if one pose's exceeds ``max_pose_rms_px`` (an outlier), or if the poses do not
pin the extrinsics down (a 1-sigma uncertainty above ``max_sigma_mm`` or ``max_sigma_deg``).
"""

from __future__ import annotations

from typing import Self

from pydantic import Field, model_validator

from harvestd.config.base import Section


class CalibrationConfig(Section):
    """The camera-to-base calibration from the end-effector's marker (docs/operations.md,
    "Calibrating the camera")."""

    poses: int = Field(12, ge=3, le=100, description="poses the arm visits")
    pan_margin_deg: float = Field(
        3.0, ge=0.0, le=45.0, description="the poses keep this far inside the pan limits"
    )
    tilt_margin_deg: float = Field(
        3.0, ge=0.0, le=45.0, description="the poses keep this far inside the tilt limits"
    )
    carriage_min_m: float = Field(
        0.05, ge=0.0, le=2.0, description="nearest carriage position of a pose"
    )
    carriage_max_m: float = Field(
        0.30,
        ge=0.0,
        le=2.0,
        description="farthest carriage position of a pose (keep the tube clear of the canopy)",
    )
    max_view_angle_deg: float = Field(
        60.0,
        gt=0.0,
        lt=90.0,
        description="a pose is used only if the marker's normal is within this of the camera",
    )
    image_margin_px: float = Field(
        20.0, ge=0.0, le=500.0, description="the marker's corners keep this far inside the image"
    )
    settle_s: float = Field(
        0.5, ge=0.0, le=30.0, description="rest at each pose before the frame is taken, seconds"
    )
    frames_per_pose: int = Field(
        4,
        ge=1,
        le=30,
        description="frames taken at each pose; the marker's corners are averaged over them",
    )
    solve_marker: bool = Field(
        False,
        description="also solve the marker's position on the tube (marker.x_m/y_m/z_m); its x "
        "along the tube trades with the camera's position (docs/operations.md)",
    )
    loss_scale_px: float = Field(
        1.0,
        gt=0.0,
        le=100.0,
        description="corner residual past which the robust (soft L1) loss grows linearly, px",
    )
    min_poses_seen: int = Field(
        6, ge=3, le=100, description="fewer poses with the marker found is no solution"
    )
    max_rms_px: float = Field(
        1.0, gt=0.0, le=100.0, description="corner residual RMS above this is refused, px"
    )
    max_pose_rms_px: float = Field(
        3.0, gt=0.0, le=100.0, description="one pose's corner RMS above this is an outlier, px"
    )
    max_sigma_mm: float = Field(
        1.0,
        gt=0.0,
        le=100.0,
        description="refused if the camera position's 1-sigma uncertainty exceeds this, mm",
    )
    max_sigma_deg: float = Field(
        0.1,
        gt=0.0,
        le=10.0,
        description="refused if the camera angles' 1-sigma uncertainty exceeds this, degrees",
    )
    output: str = Field(
        "calibration.yaml",
        min_length=1,
        max_length=4096,
        description="the file the result is written to, relative to the configuration "
        "file's directory (the working directory without one)",
    )

    @model_validator(mode="after")
    def _ordered(self) -> Self:
        if self.carriage_min_m > self.carriage_max_m:
            raise ValueError(
                f"carriage_min_m ({self.carriage_min_m}) must not exceed carriage_max_m "
                f"({self.carriage_max_m})"
            )
        if self.min_poses_seen > self.poses:
            raise ValueError(
                f"min_poses_seen ({self.min_poses_seen}) must not exceed poses ({self.poses})"
            )
        return self
