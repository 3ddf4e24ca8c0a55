"""Where the calibration finds the marker in a frame: the perception's marker finder
(``harvestd/perception/marker.py``, OpenCV's ArUco), behind one function so that the sweep
needs nothing else of it."""

from __future__ import annotations

import importlib

import numpy as np

from harvestd.calibration.sweep import FloatArray, MarkerFinder
from harvestd.config import HarvestdConfig
from harvestd.drivers import Frame
from harvestd.errors import ConfigError


def marker_finder(config: HarvestdConfig) -> MarkerFinder:
    """The configured marker's finder; ``ConfigError`` (before anything moves) if no marker is
    fitted or the finder cannot be loaded."""
    if not config.marker.fitted:
        raise ConfigError(["marker.fitted: false: calibration needs the end-effector's marker"])
    try:
        module = importlib.import_module("harvestd.perception.marker")
        find = module.find_marker
    except (ImportError, AttributeError) as exc:
        raise ConfigError(
            [f"marker: the marker finder (harvestd.perception.marker) is not available: {exc}"]
        ) from None
    marker = config.marker

    def corners(frame: Frame) -> FloatArray | None:
        found = find(frame, marker)
        if found is None:
            return None
        out: FloatArray = np.asarray(found.corners_px, dtype=np.float64)
        return out

    return corners
