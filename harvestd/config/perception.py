"""Apple detection and localisation."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from harvestd.config.base import Section


class PerceptionConfig(Section):
    """The detector and the localisation method (pixels + depth -> camera-frame point)."""

    detector: Literal["colour"] = "colour"
    localization: Literal["surface", "paper"] = Field(
        "surface",
        description="surface: robust depth over the apple's pixels, corrected to its centre; "
        "paper: mean depth over the box, back-projected from the box centre",
    )
    min_score: float = Field(0.3, ge=0.0, le=1.0)
    apple_radius_m: float = Field(0.04, gt=0.0, le=0.2, description="assumed for the correction")
