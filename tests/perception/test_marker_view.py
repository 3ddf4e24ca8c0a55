"""The default marker pose is in view and clear of the tube over the whole workspace (the
plant's own geometry: pan and tilt +-25 deg, carriage 0..0.61 m)."""

from __future__ import annotations

import itertools
import math

import numpy as np

from harvestd.config import HarvestdConfig
from harvestd.drivers.sim.geometry import ArmChain, CameraGeometry, marker_on_tube
from harvestd.drivers.sim.marker_plate import plate_corners

TUBE_RADIUS_M = 0.02  # the 0.04 m vacuum tube


def _segment_gap(p: np.ndarray, q: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """The least distance from the segment p-q (sampled) to the segment a-b, metres."""
    s = np.linspace(0.0, 1.0, 100)[:, None]
    points = p + s * (q - p)
    ab = b - a
    t = np.clip(((points - a) @ ab) / (ab @ ab), 0.0, 1.0)[:, None]
    return float(np.min(np.linalg.norm(points - (a + t * ab), axis=1)))


def test_the_default_plate_is_in_view_and_clear_of_the_tube_over_the_workspace() -> None:
    config = HarvestdConfig()
    arm, camera = ArmChain.from_config(config.arm), CameraGeometry(config.camera)
    k = camera.intrinsics
    eye = camera.optical_to_base[:3, 3]
    marker = config.marker
    on_tube = marker_on_tube(marker)
    margin_px, clearance_m = math.inf, math.inf
    for pan, tilt, d in itertools.product(
        np.linspace(-25, 25, 11), np.linspace(-25, 25, 11), np.linspace(0.0, 0.61, 5)
    ):
        mouth = arm.mouth_frame(math.radians(pan), math.radians(tilt), d)
        plate = plate_corners(mouth @ on_tube, marker.size_m / 2 + marker.border_m)
        optical = camera.to_optical(plate)
        assert np.all(optical[:, 2] > 0.3)
        u = k.fx_px * optical[:, 0] / optical[:, 2] + k.cx_px
        v = k.fy_px * optical[:, 1] / optical[:, 2] + k.cy_px
        margin_px = min(margin_px, u.min(), v.min(), k.width_px - u.max(), k.height_px - v.max())
        centre = np.array([d, config.arm.d2_m, config.arm.d1_m])  # the pan-tilt centre
        for corner in plate:
            gap = _segment_gap(eye, corner, centre, mouth[:3, 3]) - TUBE_RADIUS_M
            clearance_m = min(clearance_m, gap)
        # The printed face looks toward the camera.
        assert float(mouth[:3, :3] @ on_tube[:3, 2] @ (eye - plate.mean(axis=0))) > 0.0
    assert margin_px > 10.0
    assert clearance_m > 0.03
