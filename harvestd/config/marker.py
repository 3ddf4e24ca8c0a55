"""The fiducial marker on the end-effector: which ArUco marker, its size, and where it sits.

The marker is a flat square plate fixed to the tube. Its pose is given in the tube frame: the
origin at the tube mouth, x along the tube's axis toward the apple, y and z the pan frame's (at
zero pan and tilt, the tube frame's axes are the base frame's: x forward, y left, z up). The
plate faces back along the tube, toward the camera, upright: its normal is the tube frame's -x,
its "up" edge (OpenCV's marker y) the tube frame's +z, its "right" edge as the camera sees it
(OpenCV's marker x) the tube frame's -y. Metres.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from harvestd.config.base import Section

MarkerDictionary = Literal["DICT_4X4_50", "DICT_5X5_50", "DICT_6X6_50", "DICT_APRILTAG_36h11"]


class MarkerConfig(Section):
    """The end-effector's fiducial marker (paper, Section IV: a code on the end-effector seen
    by the RGB-D camera measured the tube's true position)."""

    fitted: bool = Field(True, description="a marker is fixed on the end-effector")
    dictionary: MarkerDictionary = Field(
        "DICT_4X4_50", description="OpenCV ArUco dictionary the marker is from"
    )
    id: int = Field(7, ge=0, le=586, description="the marker's id in its dictionary")
    size_m: float = Field(
        0.08, gt=0.005, le=0.5, description="side of the black square (the marker's outer edge)"
    )
    x_m: float = Field(
        -0.12, ge=-1.0, le=1.0, description="plate centre along the tube axis from the mouth"
    )
    y_m: float = Field(0.0, ge=-1.0, le=1.0, description="plate centre, tube frame y")
    z_m: float = Field(0.08, ge=-1.0, le=1.0, description="plate centre above the tube axis")
