"""The localisation methods against the renderer's truth centres and on exact synthetic frames."""

from __future__ import annotations

import math

import numpy as np
import pytest

from harvestd.config import HarvestdConfig
from harvestd.config.perception import SilhouetteConfig
from harvestd.drivers.sim.scene import AppleState
from harvestd.perception.detection import Detection
from harvestd.perception.evaluate import mask_owner, match
from harvestd.perception.geometry import intrinsics_from_config
from harvestd.perception.localize import Method, localize, localize_sphere, localize_surface
from harvestd.perception.pipeline import locate, make_detector
from harvestd.perception.silhouette import fit_cone
from tests.perception.conftest import Shot

K = intrinsics_from_config(HarvestdConfig().camera.intrinsics)
# Synthetic frames below are exact: the mask is exactly the apple's pixels (its edge half a
# pixel inside the outline) and the depth has no holes along its edges.
EXACT = SilhouetteConfig(edge_inset_px=0.5, depth_edge_holes_px=0.0)


def _lateral_mm(point: np.ndarray, centre: np.ndarray) -> float:
    """Error across the line of sight to the true centre, mm."""
    ray = centre / np.linalg.norm(centre)
    e = point - centre
    return 1000.0 * float(np.linalg.norm(e - (e @ ray) * ray))


# -- rendered scenes -----------------------------------------------------------------------------


def _errors(shots: list[Shot], config: HarvestdConfig) -> dict[str, np.ndarray]:
    """Per detected apple: the truth's visible fraction and each method's lateral and 3-D
    errors (mm)."""
    detector = make_detector(config.perception)
    rows = []
    for shot in shots:
        for found in detector.detect(shot.rendering.rgb):
            index = mask_owner(found, [(t.mask_origin, t.mask) for t in shot.rendering.truth])
            if index is None:
                continue
            truth = shot.rendering.truth[index]
            row = [truth.visible_fraction]
            for method in ("surface", "centroid"):
                point = localize(
                    shot.rendering.depth_m, K, found, method, 0.04, config.perception.silhouette
                )
                assert point is not None
                row += [_lateral_mm(point, truth.centre_cam_m)]
                row += [1000.0 * float(np.linalg.norm(point - truth.centre_cam_m))]
            rows.append(row)
    a = np.array(rows)
    return {
        "visible": a[:, 0],
        "surface_lateral": a[:, 1],
        "surface_3d": a[:, 2],
        "centroid_lateral": a[:, 3],
        "centroid_3d": a[:, 4],
    }


def test_surface_locates_hidden_apples_far_better_than_the_centroid(
    shots: list[Shot], leafy_shots: list[Shot], config: HarvestdConfig
) -> None:
    e = _errors(shots + leafy_shots, config)
    hidden = e["visible"] < 0.9
    assert np.count_nonzero(hidden) >= 25
    surface, centroid = e["surface_lateral"][hidden], e["centroid_lateral"][hidden]
    # Measured on these 41 partly hidden apples (of 90), lateral mm: surface median 1.1,
    # p90 2.9, max 6.4; centroid median 8.0, p90 18, max 22.
    assert np.median(surface) < 2.5
    assert np.percentile(surface, 90) < 6.0
    assert np.median(centroid) > 3.0 * np.median(surface)
    assert np.percentile(centroid, 90) > 2.0 * np.percentile(surface, 90)
    # Every apple, hidden or not, well within the tube's 2 cm: measured max 7.5 mm in 3-D
    # (centroid: 32 mm, where the detector merged two apples into one blob).
    assert e["surface_3d"].max() < 15.0
    assert e["surface_3d"].max() < e["centroid_3d"].max()


def test_surface_is_clearly_more_accurate_than_the_papers_method(
    shots: list[Shot], config: HarvestdConfig
) -> None:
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
    surface, paper = np.array(errors["surface"]), np.array(errors["paper"])
    assert surface.size >= 30
    # Measured on these scenes: surface median 1.0 mm, p90 5.1 mm; paper median 31 mm, p90 82 mm.
    assert np.median(surface) < 3.0
    assert np.percentile(surface, 90) < 10.0
    assert np.median(paper) > 20.0
    assert np.median(paper) > 5.0 * np.median(surface)


def test_surface_fits_each_apples_own_radius(
    shots: list[Shot], leafy_shots: list[Shot], config: HarvestdConfig
) -> None:
    """The planner stands the tube off by the radius localisation returns: the fitted one is
    far nearer each clear apple's true radius (35-45 mm) than the assumed 40 mm."""
    detector = make_detector(config.perception)
    fitted, assumed = [], []
    for shot in shots + leafy_shots:
        found = detector.detect(shot.rendering.rgb)
        truth = [t for t in shot.rendering.truth if t.bbox and t.visible_fraction >= 0.9]
        for i, j in match([d.box() for d in found], [t.bbox for t in truth], 0.5):
            sphere = localize_sphere(
                shot.rendering.depth_m, K, found[i], "surface", 0.04, config.perception.silhouette
            )
            assert sphere is not None
            fitted.append(1000.0 * abs(sphere[1] - truth[j].radius_m))
            assumed.append(1000.0 * abs(0.04 - truth[j].radius_m))
    assert len(fitted) >= 30
    # Measured on these 48 clear apples, mm off the true radius: fitted median 0.33, p90 2.1;
    # the assumed 40 mm median 2.9, p90 4.4.
    assert np.median(fitted) < 1.0
    assert np.median(fitted) < 0.3 * np.median(assumed)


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
    # All within the tube's 2 cm tolerance of a real apple's centre, most within 5 mm.
    assert max(nearest) < 0.02
    assert np.median(nearest) < 0.005
    assert [p.score for p in located] == sorted((p.score for p in located), reverse=True)


# -- exact synthetic frames ----------------------------------------------------------------------

Sphere = tuple[tuple[float, float, float], float]  # centre (optical frame, m), radius (m)
Leaf = tuple[int, int, int, int, float]  # u0, v0, u1, v1 (pixels, exclusive ends), depth (m)


def _frame(
    spheres: list[Sphere], leaves: list[Leaf] = (), background_m: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """A noise-free 1280x720 depth map (0 = no depth) of spheres and flat leaves before a flat
    background, and the index of what each pixel sees (-1 background, -2 a leaf)."""
    xs = (np.arange(1280) - K.cx_px) / K.fx_px
    ys = (np.arange(720) - K.cy_px) / K.fy_px
    depth = np.full((720, 1280), background_m)
    owner = np.full((720, 1280), -1)
    for u0, v0, u1, v1, z in leaves:
        near = depth[v0:v1, u0:u1] == 0.0
        near |= depth[v0:v1, u0:u1] > z
        depth[v0:v1, u0:u1][near] = z
        owner[v0:v1, u0:u1][near] = -2
    for index, (centre, r) in enumerate(spheres):
        c = np.array(centre)
        a = xs[None, :] ** 2 + ys[:, None] ** 2 + 1.0
        b = xs[None, :] * c[0] + ys[:, None] * c[1] + c[2]
        disc = b * b - a * (c @ c - r * r)
        z = (b - np.sqrt(np.maximum(disc, 0.0))) / a
        wins = (disc > 0.0) & ((depth == 0.0) | (z < depth))
        depth[wins] = z[wins]
        owner[wins] = index
    return depth.astype(np.float32), owner


def _detection(pixels: np.ndarray) -> Detection:
    rows, cols = np.nonzero(pixels)
    y0, y1, x0, x1 = rows.min(), rows.max() + 1, cols.min(), cols.max() + 1
    return Detection(int(x0), int(y0), int(x1), int(y1), 1.0, pixels[y0:y1, x0:x1])


APPLE: Sphere = ((0.15, -0.08, 1.2), 0.04)


def _sphere_frame(background_m: float) -> tuple[np.ndarray, Detection, np.ndarray]:
    depth, owner = _frame([APPLE], background_m=background_m)
    return depth, _detection(owner == 0), np.array(APPLE[0])


def test_surface_recovers_a_clean_spheres_centre() -> None:
    depth, det, centre = _sphere_frame(0.0)
    fix = localize_surface(depth, K, det, 0.04, EXACT)
    assert fix is not None
    assert fix.source == "mask"
    assert fix.silhouette_arc_deg == 360.0
    assert np.linalg.norm(fix.centre_m - centre) < 0.001
    assert fix.radius_m == pytest.approx(0.04, abs=0.001)
    assert fix.visible_fraction == pytest.approx(1.0, abs=0.05)
    # With the colour detector's inset assumed on an exact mask the radius comes out larger,
    # and the centre lies a little farther: a few millimetres, never more than the inset.
    default = localize(depth, K, det, "surface", 0.04)
    assert default is not None
    assert 0.0 < np.linalg.norm(default) - np.linalg.norm(centre) < 0.005


@pytest.mark.parametrize("side", ["right", "top", "left-bottom"])
def test_a_leaf_over_half_the_apple_does_not_move_its_centre(side: str) -> None:
    (cx, cy, cz), _r = APPLE
    u = K.fx_px * cx / cz + K.cx_px
    v = K.fy_px * cy / cz + K.cy_px
    reach = 50
    cover = {
        "right": (round(u), round(v) - reach, round(u) + reach, round(v) + reach),
        "top": (round(u) - reach, round(v) - reach, round(u) + reach, round(v) - 5),
        "left-bottom": (round(u) - reach, round(v) + 8, round(u) + 12, round(v) + reach),
    }[side]
    depth, owner = _frame([APPLE], [(*cover, 1.0)], background_m=2.4)
    det = _detection(owner == 0)
    assert det.mask is not None
    fix = localize_surface(depth, K, det, 0.04, EXACT)
    centroid = localize(depth, K, det, "centroid", 0.04)
    assert fix is not None
    assert centroid is not None
    centre = np.array(APPLE[0])
    assert fix.source == "mask"
    assert _lateral_mm(fix.centre_m, centre) < 1.0
    assert np.linalg.norm(fix.centre_m - centre) < 0.002
    clear = _frame([APPLE])[1] == 0
    assert fix.visible_fraction == pytest.approx(det.mask.sum() / clear.sum(), abs=0.05)
    # The visible half's centroid lies well off the centre, beyond the tube's tolerance for a
    # whole half.
    assert _lateral_mm(centroid, centre) > 8.0


def test_a_touching_apple_behind_merged_into_the_mask_is_cut_off_by_depth() -> None:
    front: Sphere = ((0.0, 0.02, 1.0), 0.04)
    behind: Sphere = ((0.065, 0.0, 1.12), 0.04)
    depth, owner = _frame([front, behind], background_m=2.4)
    det = _detection(owner >= 0)  # the detector saw one red blob
    got = localize(depth, K, det, "surface", 0.04, EXACT)
    centroid = localize(depth, K, det, "centroid", 0.04)
    assert got is not None
    assert centroid is not None
    assert np.linalg.norm(got - np.array(front[0])) < 0.002
    assert _lateral_mm(centroid, np.array(front[0])) > 10.0


def test_an_apple_cut_by_the_image_border_keeps_its_centre() -> None:
    z = 1.1
    apple: Sphere = (((12 - K.cx_px) / K.fx_px * z, 0.05, z), 0.04)  # its centre 12 px in
    depth, owner = _frame([apple], background_m=2.4)
    det = _detection(owner == 0)
    assert det.x0 == 0
    fix = localize_surface(depth, K, det, 0.04, EXACT)
    centroid = localize(depth, K, det, "centroid", 0.04)
    assert fix is not None
    assert centroid is not None
    assert fix.source == "mask"
    assert np.linalg.norm(fix.centre_m - np.array(apple[0])) < 0.002
    assert _lateral_mm(centroid, np.array(apple[0])) > 10.0


def test_a_mask_of_part_of_a_clear_apple_takes_the_outline_from_the_depth() -> None:
    # The colour caught only a patch inside the apple (its blush, not its yellow-green side).
    depth, owner = _frame([APPLE], background_m=2.4)
    (cx, cy, cz), _r = APPLE
    u = K.fx_px * cx / cz + K.cx_px
    v = K.fy_px * cy / cz + K.cy_px
    vv, uu = np.mgrid[0:720, 0:1280]
    patch = (owner == 0) & ((uu - u + 8) ** 2 + (vv - v + 6) ** 2 < 14**2)
    fix = localize_surface(depth, K, _detection(patch), 0.04, EXACT)
    assert fix is not None
    assert fix.source == "depth"
    assert np.linalg.norm(fix.centre_m - np.array(APPLE[0])) < 0.002


def test_without_any_silhouette_the_centroid_is_the_estimate() -> None:
    # The apple pressed into a wall: nowhere does its outline show depth beyond it.
    (_cx, _cy, cz), r = APPLE
    depth, owner = _frame([APPLE], background_m=cz - 0.25 * r)
    det = _detection(owner == 0)
    fix = localize_surface(depth, K, det, 0.04, EXACT)
    centroid = localize(depth, K, det, "centroid", 0.04)
    assert fix is not None
    assert centroid is not None
    assert fix.source == "centroid"
    assert fix.silhouette_arc_deg == 0.0
    assert np.linalg.norm(fix.centre_m - centroid) < 0.002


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
    assert localize(depth, K, det, "surface", 0.04, EXACT) == pytest.approx(centre, abs=0.001)


def test_no_depth_in_the_box_gives_no_point() -> None:
    depth, det, _ = _sphere_frame(0.0)
    depth[:] = 0.0
    for method in ("paper", "surface", "centroid"):
        assert localize(depth, K, det, method) is None  # type: ignore[arg-type]


def test_a_box_without_mask_uses_the_inscribed_disc() -> None:
    depth, det, centre = _sphere_frame(2.5)
    bare = Detection(det.x0, det.y0, det.x1, det.y1, 1.0)
    for method in ("surface", "centroid"):
        got = localize(depth, K, bare, method, 0.04, EXACT)  # type: ignore[arg-type]
        assert got is not None
        assert np.linalg.norm(got - centre) < 0.005


# -- the cone fit --------------------------------------------------------------------------------


def _cone_rays(axis: np.ndarray, angle: float, phis: np.ndarray) -> np.ndarray:
    """Unit rays at ``angle`` from ``axis`` (unit) around it, at azimuths ``phis``."""
    e1 = np.cross([0.0, 1.0, 0.0], axis)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    return math.cos(angle) * axis[None, :] + math.sin(angle) * (
        np.cos(phis)[:, None] * e1 + np.sin(phis)[:, None] * e2
    )


def test_fit_cone_finds_an_off_axis_cone_from_a_quarter_of_its_edge() -> None:
    axis = np.array([0.45, -0.25, 1.0])
    axis /= np.linalg.norm(axis)
    beta = math.asin(0.04 / 1.3)
    edge = _cone_rays(axis, beta, np.linspace(0.0, math.pi / 2, 60))
    # Cut pixels well inside the cone on the hidden side: they must not pull the fit.
    cuts = _cone_rays(axis, 0.6 * beta, np.linspace(2.5, 4.5, 40))
    start = _cone_rays(axis, 0.5 * beta, np.array([3.5]))[0]
    fit = fit_cone(edge, cuts, start, math.tan(beta), 0.0, 910.0)
    assert math.acos(min(float(fit.axis @ axis), 1.0)) < 1e-3 * beta
    assert fit.tan_radius == math.tan(beta)
    assert 90.0 <= fit.arc_deg <= 110.0
    # A whole edge measures the radius, whatever the prior's start.
    ring = _cone_rays(axis, beta, np.linspace(0.0, 2 * math.pi, 120, endpoint=False))
    fit = fit_cone(ring, cuts, start, 1.1 * math.tan(beta), 0.08, 910.0)
    assert fit.tan_radius == pytest.approx(math.tan(beta), rel=0.01)
    assert math.acos(min(float(fit.axis @ axis), 1.0)) < 1e-3 * beta
    assert fit.arc_deg == 360.0


def test_fit_cone_keeps_the_visible_pixels_inside_the_circle() -> None:
    # A short arc and a too-small start radius: the cut pixels, on the far side of the fitted
    # circle, push the centre back to cover them.
    axis = np.array([0.0, 0.0, 1.0])
    beta = 0.03
    edge = _cone_rays(axis, beta, np.linspace(-0.3, 0.3, 20))
    cuts = _cone_rays(axis, 0.95 * beta, np.linspace(2.8, 3.5, 20))
    fit = fit_cone(edge, cuts, axis, 0.9 * math.tan(beta), 0.2, 910.0)
    g = _cone_rays(axis, 0.95 * beta, np.array([3.14]))[0]
    assert math.acos(float(fit.axis @ g)) <= math.atan(fit.tan_radius) + 1e-4
