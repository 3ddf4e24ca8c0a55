"""A frame to located apples: detect, localise in the camera frame, carry to the base frame.

``locate`` is a module-level function of plain data (arrays, intrinsics, config models), so it
can be sent to a worker process as it is.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
import numpy.typing as npt

from harvestd.config.camera import ExtrinsicsConfig
from harvestd.config.perception import LearnedDetectorConfig, PerceptionConfig
from harvestd.drivers.interfaces import Intrinsics
from harvestd.errors import ConfigError
from harvestd.perception.colour import ColourDetector
from harvestd.perception.detection import Detection, Detector
from harvestd.perception.geometry import camera_to_base
from harvestd.perception.learned import LearnedDetector, ModelError, shipped_model
from harvestd.perception.localize import localize_sphere

XYZ = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class Located:
    """One detected apple, its centre in the optical and base frames and its radius (metres)."""

    detection: Detection
    centre_camera_m: XYZ
    centre_base_m: XYZ
    radius_m: float

    @property
    def score(self) -> float:
        return self.detection.score


def make_detector(config: PerceptionConfig) -> Detector:
    """The detector the configuration names. The learned one is loaded once per process and
    setting (a worker sights every frame with the same session); a missing or unusable model
    file is a ConfigError naming ``perception.learned.model_path``."""
    if config.detector == "colour":
        return ColourDetector(config.colour, config.min_score)
    if config.detector == "learned":
        return _learned(config.learned)
    raise ValueError(f"perception.detector: unknown detector {config.detector!r}")


@lru_cache(maxsize=4)
def _learned(config: LearnedDetectorConfig) -> LearnedDetector:
    path = Path(config.model_path) if config.model_path is not None else shipped_model()
    try:
        return LearnedDetector(
            path,
            config.input_scale,
            config.score_threshold,
            config.nms_iou,
            config.threads,
            config.nms_contained,
        )
    except ModelError as exc:
        raise ConfigError([f"perception.learned.model_path: {exc}"]) from exc


def locate(
    rgb: npt.NDArray[np.uint8],
    depth_m: npt.NDArray[np.float32],
    intrinsics: Intrinsics,
    config: PerceptionConfig,
    extrinsics: ExtrinsicsConfig,
) -> list[Located]:
    """Every apple found in the frame that has depth, best score first."""
    to_base = camera_to_base(extrinsics)
    out = []
    for detection in make_detector(config).detect(rgb):
        found = localize_sphere(
            depth_m,
            intrinsics,
            detection,
            config.localization,
            config.apple_radius_m,
            config.silhouette,
        )
        if found is None:
            continue
        centre, radius = found
        base = to_base.apply(centre)
        out.append(
            Located(
                detection,
                (float(centre[0]), float(centre[1]), float(centre[2])),
                (float(base[0]), float(base[1]), float(base[2])),
                radius,
            )
        )
    return out
