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


class LearnedDetectorConfig(Section):
    """The learned detector: a small anchor-free network trained on real orchard tiles
    (AppleBBCH81) and the simulator's frames, run by ONNX Runtime in the perception worker
    (harvestd/perception/models/MODEL_CARD.md holds its data, recipe and measured figures)."""

    model_path: str | None = Field(
        None,
        min_length=1,
        description="ONNX model file; null: the model shipped inside the package",
    )
    input_scale: float = Field(
        0.75,
        gt=0.05,
        le=4.0,
        description="network pixels per image pixel: the image is scaled by this, padded to a "
        "multiple of 32 and run whole (the shipped model was trained at 0.75: apples must look "
        "as large as in training, 20-100 px after scaling)",
    )
    score_threshold: float = Field(
        0.255,
        ge=0.0,
        le=1.0,
        description="a heatmap peak scoring less is no apple (0..1; lower: more apples found "
        "and more false ones)",
    )
    nms_iou: float = Field(
        0.5,
        gt=0.0,
        le=1.0,
        description="non-maximum suppression: of two boxes overlapping more than this "
        "(intersection over union, 0..1) the lower-scoring one is dropped",
    )
    nms_contained: float = Field(
        0.9,
        gt=0.0,
        le=1.0,
        description="non-maximum suppression: of two boxes one of which lies inside the other "
        "by this share of the smaller's area (0..1) the lower-scoring one is dropped too: the "
        "fragment of an apple a branch or a stem crosses (1: only a box wholly inside)",
    )
    threads: int = Field(
        2, ge=1, le=64, description="ONNX Runtime's intra-op threads in the perception worker"
    )


class SilhouetteConfig(Section):
    """The occlusion-robust centre (``surface`` localisation): a circle of the apple's apparent
    radius fitted to the part of the mask's outline that is the apple's own silhouette (the
    depth beyond it is farther than the apple), not the edge of a leaf or fruit in front."""

    search_px: int = Field(
        6,
        ge=1,
        le=50,
        description="how far outside the mask's edge to look for something nearer than the "
        "apple (beyond the band of missing depth along depth edges)",
    )
    depth_sigma_m_per_m2: float = Field(
        0.003,
        ge=0.0,
        le=0.1,
        description="the depth sensor's noise, sigma = this * z^2 (a D435 at 1280x720: 3 mm at "
        "1 m); depths within 3 sigma of the apple's own range are the apple",
    )
    radius_spread: float = Field(
        0.08,
        ge=0.0,
        le=1.0,
        description="prior spread of the apple's true radius around apple_radius_m, as a "
        "fraction (0 = the radius is fixed); a long silhouette arc measures it",
    )
    edge_inset_px: float = Field(
        2.5,
        ge=0.0,
        le=20.0,
        description="how far inside the apple's true outline the detector's mask edge lies, "
        "pixels (the colour detector's smoothed, opened mask: 2.5 px, measured on rendered "
        "apples; 0.5 for a mask of exactly the apple's pixels)",
    )
    box_edge_inset_px: float = Field(
        0.5,
        ge=0.0,
        le=20.0,
        description="the same for a detection without a mask (the learned detector), whose "
        "pixels are the ellipse inscribed in its box: the box's edge is the apple's outline "
        "(0.5 px: on the boxes of rendered clear apples the 3-D error is 0.5 mm median, "
        "4.1 mm at 2.5)",
    )
    depth_edge_holes_px: float = Field(
        2.0,
        ge=0.0,
        le=20.0,
        description="the band of missing depth inside an object's outline along a depth edge, "
        "pixels: where the colour mask missed part of an apple, its outline is taken from the "
        "depth, which ends this far inside it",
    )
    min_silhouette_px: int = Field(
        10,
        ge=3,
        le=10000,
        description="fewer silhouette pixels than this: the outline in depth is tried, then "
        "the centroid of the apple's visible pixels",
    )
    min_arc_deg: float = Field(
        30.0,
        ge=0.0,
        le=360.0,
        description="the silhouette must span at least this much of the outline, degrees, "
        "or the outline in depth is tried, then the centroid",
    )


class PerceptionConfig(Section):
    """The detector and the localisation method (pixels + depth -> camera-frame point)."""

    detector: Literal["colour", "learned"] = Field(
        "learned",
        description="learned: the trained network (perception.learned); colour: red, round "
        "blobs (perception.colour, with masks)",
    )
    localization: Literal["surface", "centroid", "paper"] = Field(
        "surface",
        description="surface: robust depth over the apple's pixels, the centre from a circle "
        "fitted to its silhouette (robust to occlusion), corrected from the surface to the "
        "centre; centroid: the same from the visible pixels' centroid; paper: mean depth over "
        "the box, back-projected from the box centre",
    )
    min_score: float = Field(
        0.4, ge=0.0, le=1.0, description="colour detections scoring less are dropped"
    )
    colour: ColourDetectorConfig = ColourDetectorConfig()
    learned: LearnedDetectorConfig = LearnedDetectorConfig()
    apple_radius_m: float = Field(
        0.04, gt=0.0, le=0.2, description="assumed apple radius: the surface-to-centre correction"
    )
    silhouette: SilhouetteConfig = SilhouetteConfig()
