"""Both localisation methods against the renderer's truth centres."""

from __future__ import annotations

import numpy as np
import pytest

from harvestd.config import HarvestdConfig
from harvestd.drivers.sim.scene import AppleState
from harvestd.perception.detection import Detection
from harvestd.perception.evaluate import match
from harvestd.perception.geometry import intrinsics_from_config
from harvestd.perception.localize import Method, localize
from harvestd.perception.pipeline import locate, make_detector
from tests.perception.conftest import Shot

K = intrinsics_from_config(HarvestdConfig().camera.intrinsics)


def _errors_mm(shots: list[Shot], config: HarvestdConfig) -> dict[str, np.ndarray]:
    detector = make_detector(config.perception)
    methods: tuple[Method, ...] = ("paper", "surface")
    errors: dict[str, list[float]] = {m: [] for m in methods}
    for shot in shots:
        found = detector.detect(shot.rendering.rgb)
        truth = [t for t in shot.rendering.truth if t.bbox and t.visible_fraction >= 0.5]
        for i, j in match([d.box() for d in found], [t.bbox for t in truth], 0.5):
            for method in methods:
                centre = localize(shot.rendering.depth_m, K, found[i], method, 0.04)
                assert centre is not None
                error = np.linalg.norm(centre - truth[j].centre_cam_m)
                errors[method].append(1000.0 * float(error))
    return {m: np.array(e) for m, e in errors.items()}


def test_surface_is_clearly_more_accurate_than_the_papers_method(
    shots: list[Shot], config: HarvestdConfig
) -> None:
    errors = _errors_mm(shots, config)
    surface, paper = errors["surface"], errors["paper"]
    assert surface.size >= 30
    # Measured on these scenes: surface median 6.0 mm, p90 17 mm; paper median 31 mm, p90 82 mm.
    assert np.median(surface) < 12.0
    assert np.percentile(surface, 90) < 30.0
    assert np.median(paper) > 20.0
    assert np.median(paper) > 2.5 * np.median(surface)


def _sphere_frame(background_m: float) -> tuple[np.ndarray, Detection, np.ndarray]:
    """A noise-free depth map of one 4 cm sphere at 1.2 m (off-axis) on a flat background
    (0 = no depth), and the detection of its exact silhouette."""
    centre = np.array([0.15, -0.08, 1.2])
    r = 0.04
    xs = (np.arange(1280) - K.cx_px) / K.fx_px
    ys = (np.arange(720) - K.cy_px) / K.fy_px
    a = xs[None, :] ** 2 + ys[:, None] ** 2 + 1.0
    b = xs[None, :] * centre[0] + ys[:, None] * centre[1] + centre[2]
    disc = b * b - a * (centre @ centre - r * r)
    inside = disc > 0
    depth = np.full((720, 1280), background_m, dtype=np.float32)
    depth[inside] = ((b - np.sqrt(np.where(inside, disc, 0.0))) / a)[inside]
    rows, cols = np.nonzero(inside)
    y0, y1, x0, x1 = rows.min(), rows.max() + 1, cols.min(), cols.max() + 1
    det = Detection(int(x0), int(y0), int(x1), int(y1), 1.0, inside[y0:y1, x0:x1])
    return depth, det, centre


def test_surface_recovers_a_clean_spheres_centre() -> None:
    depth, det, centre = _sphere_frame(0.0)
    got = localize(depth, K, det, "surface", 0.04)
    assert got is not None
    assert np.linalg.norm(got - centre) < 0.0015


def test_paper_method_carries_its_biases() -> None:
    depth, det, centre = _sphere_frame(0.0)
    got = localize(depth, K, det, "paper", 0.04)
    assert got is not None
    # The visible surface's mean depth: short of the centre by about two thirds of the radius.
    assert 0.015 < np.linalg.norm(centre) - np.linalg.norm(got) < 0.04
    # With the row behind in range, the box's corners pull the depth far beyond the apple.
    depth, det, centre = _sphere_frame(2.5)
    got = localize(depth, K, det, "paper", 0.04)
    assert got is not None
    assert got[2] - centre[2] > 0.15
    assert localize(depth, K, det, "surface", 0.04) == pytest.approx(centre, abs=0.0015)


def test_no_depth_in_the_box_gives_no_point() -> None:
    depth, det, _ = _sphere_frame(0.0)
    depth[:] = 0.0
    assert localize(depth, K, det, "paper") is None
    assert localize(depth, K, det, "surface") is None


def test_a_box_without_mask_uses_the_inscribed_disc() -> None:
    depth, det, centre = _sphere_frame(2.5)
    bare = Detection(det.x0, det.y0, det.x1, det.y1, 1.0)
    got = localize(depth, K, bare, "surface", 0.04)
    assert got is not None
    assert np.linalg.norm(got - centre) < 0.005


def test_locate_puts_apples_where_they_hang_in_the_base_frame(
    shots: list[Shot], config: HarvestdConfig
) -> None:
    shot = shots[0]
    located = locate(
        shot.rendering.rgb,
        shot.rendering.depth_m,
        K,
        config.perception,
        config.camera.extrinsics,
    )
    assert len(located) >= 6
    centres = np.array([a.centre_m for a in shot.scene.apples if a.state is AppleState.ON_TREE])
    nearest = [
        float(np.min(np.linalg.norm(centres - np.array(p.centre_base_m), axis=1))) for p in located
    ]
    # Most within the tube's 2 cm tolerance of a real apple's centre.
    assert np.median(nearest) < 0.012
    assert sum(d < 0.02 for d in nearest) >= 0.75 * len(nearest)
    assert [p.score for p in located] == sorted((p.score for p in located), reverse=True)
