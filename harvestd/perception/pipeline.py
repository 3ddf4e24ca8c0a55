"""A frame to located apples: detect, localise in the camera frame, carry to the base frame.

``locate`` is a module-level function of plain data (arrays, intrinsics, config models), so it
can be sent to a worker process as it is.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from harvestd.config.camera import ExtrinsicsConfig
from harvestd.config.perception import PerceptionConfig
from harvestd.drivers.interfaces import Intrinsics
from harvestd.perception.colour import ColourDetector
from harvestd.perception.detection import Detection, Detector
from harvestd.perception.geometry import camera_to_base
from harvestd.perception.localize import localize

XYZ = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class Located:
    """One detected apple and its centre in the optical and base frames (metres)."""

    detection: Detection
    centre_camera_m: XYZ
    centre_base_m: XYZ

    @property
    def score(self) -> float:
        return self.detection.score


def make_detector(config: PerceptionConfig) -> Detector:
    """The detector the configuration names."""
    if config.detector == "colour":
        return ColourDetector(config.colour, config.min_score)
    raise ValueError(f"perception.detector: unknown detector {config.detector!r}")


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
        centre = localize(
            depth_m,
            intrinsics,
            detection,
            config.localization,
            config.apple_radius_m,
            config.silhouette,
        )
        if centre is None:
            continue
        base = to_base.apply(centre)
        out.append(
            Located(
                detection,
                (float(centre[0]), float(centre[1]), float(centre[2])),
                (float(base[0]), float(base[1]), float(base[2])),
            )
        )
    return out
