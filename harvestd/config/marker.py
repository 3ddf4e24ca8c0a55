"""The fiducial marker on the end-effector: which ArUco marker, its size, and where it sits.

The marker is a flat square plate fixed to the tube. Its pose is given in the tube frame: the
origin at the tube mouth, x along the tube's axis toward the apple, y and z the pan frame's (at
zero pan and tilt, the tube frame's axes are the base frame's: x forward, y left, z up). The
plate faces back along the tube, toward the camera, upright: its normal is the tube frame's -x,
its "up" edge (OpenCV's marker y) the tube frame's +z, its "right" edge as the camera sees it
(OpenCV's marker x) the tube frame's -y. Metres.

The default pose (8 cm behind the mouth, 13 cm above the axis) keeps the whole plate in the
camera's view over the workspace (pan and tilt +-25 deg, carriage 0..0.61 m: 19 px from the
picture's edge at the worst, tilt 25 deg down with the carriage in) and the camera's sight lines
to it 45 mm clear of the tube (``tests/perception/test_marker_view.py``).
"""

from __future__ import annotations

from typing import Literal, Self

from pydantic import Field, model_validator

from harvestd.config.base import Section

MarkerDictionary = Literal["DICT_4X4_50", "DICT_5X5_50", "DICT_6X6_50", "DICT_APRILTAG_36h11"]
# How many markers each dictionary holds (ids 0 .. n-1).
DICTIONARY_SIZES: dict[str, int] = {
    "DICT_4X4_50": 50,
    "DICT_5X5_50": 50,
    "DICT_6X6_50": 50,
    "DICT_APRILTAG_36h11": 587,
}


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
    border_m: float = Field(
        0.02,
        ge=0.0,
        le=0.2,
        description="white border of the plate around the black square, each side (the "
        "detector needs a light margin; the depth of the whole plate fixes its facing)",
    )
    x_m: float = Field(
        -0.08, ge=-1.0, le=1.0, description="plate centre along the tube axis from the mouth"
    )
    y_m: float = Field(0.0, ge=-1.0, le=1.0, description="plate centre, tube frame y")
    z_m: float = Field(0.13, ge=-1.0, le=1.0, description="plate centre above the tube axis")

    @model_validator(mode="after")
    def _id_in_dictionary(self) -> Self:
        size = DICTIONARY_SIZES[self.dictionary]
        if self.id >= size:
            raise ValueError(f"id {self.id} is not in {self.dictionary} (ids 0..{size - 1})")
        return self
