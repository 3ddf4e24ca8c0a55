"""Apple detection and localisation."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from harvestd.config.base import Section


class ColourDetectorConfig(Section):
    """The colour/shape detector: red, round blobs; defaults tuned on real orchard images.

    Redness is (R - G) / (R + G + 8) per pixel (-1..1); hue is signed degrees from red; sizes
    are fractions of the image's short side, so one setting serves 640x640 and 1280x720."""

    seed_redness: float = Field(
        0.22, ge=-1.0, le=1.0, description="a blob must hold pixels at least this red"
    )
    grow_redness: float = Field(
        0.08, ge=-1.0, le=1.0, description="it grows over connected pixels at least this red"
    )
    hue_min_deg: float = Field(
        -35.0, ge=-180.0, le=0.0, description="pinkest hue of apple skin (0 = red, < 0 pink)"
    )
    seed_hue_max_deg: float = Field(
        12.0, ge=0.0, le=90.0, description="seeds are no more orange than this"
    )
    grow_hue_max_deg: float = Field(
        28.0, ge=0.0, le=90.0, description="blobs grow over pixels no more orange than this"
    )
    min_brightness: int = Field(35, ge=0, le=255, description="darker pixels are shadow, not fruit")
    smooth_frac: float = Field(
        0.0025, ge=0.0, le=0.05, description="Gaussian smoothing of the redness map"
    )
    open_frac: float = Field(
        0.004, ge=0.0, le=0.05, description="opening radius: strips twigs and thin red edges"
    )
    min_size_frac: float = Field(
        0.04, ge=0.0, le=1.0, description="smallest apple box side (smaller blobs are dropped)"
    )
    max_size_frac: float = Field(0.5, gt=0.0, le=1.0, description="largest apple box side")
    split_ratio: float = Field(
        0.55,
        ge=0.0,
        le=1.0,
        description="touching apples: distance-transform peaks at least this fraction of the "
        "largest are separate apples",
    )


class PerceptionConfig(Section):
    """The detector and the localisation method (pixels + depth -> camera-frame point)."""

    detector: Literal["colour"] = "colour"
    localization: Literal["surface", "paper"] = Field(
        "surface",
        description="surface: robust depth over the apple's pixels, corrected to its centre; "
        "paper: mean depth over the box, back-projected from the box centre",
    )
    min_score: float = Field(0.4, ge=0.0, le=1.0, description="detections scoring less are dropped")
    colour: ColourDetectorConfig = ColourDetectorConfig()
    apple_radius_m: float = Field(
        0.04, gt=0.0, le=0.2, description="assumed apple radius: the surface-to-centre correction"
    )
