"""The apple's centre from its silhouette, robust to leaves and fruit in front of it.

A sphere of radius r at distance L from the camera is seen inside a cone of half-angle
beta = asin(r / L) around the ray to its centre. In the plane tangent to the unit sphere of rays
at the centre's ray (a gnomonic view about that ray) the cone's edge, the silhouette, is an
exact circle of radius tan(beta) around the origin, wherever the apple is in the image.

A detector's mask of a partly hidden apple is bounded by two kinds of edge: the apple's own
silhouette, where the depth just outside is farther than the apple (foliage behind, the next row,
nothing in range), and cuts, where something nearer (a leaf, another apple) or the rest of the
apple itself (a cut between two detections, a patch the colour missed) lies just outside. Only
the silhouette says where the centre is: a circle of the apparent radius is fitted to it
(Gauss-Newton, Huber weights, the radius held near the assumed one by a prior), with every cut
pixel kept inside the circle. The fitted angular radius and the pixels' depths then give the
apple's radius and the distance to its centre.

Depth cleans the mask first: pixels whose depth puts them clearly off the apple (a touching fruit
in front or behind that the detector merged in) are dropped, keeping the densest cluster of
depths one apple deep. Where the mask shows too little silhouette (the colour caught only part
of the apple), the apple's outline is taken from the depth instead: the connected pixels at the
apple's depth around the mask. With too little silhouette there either, the estimate is the
centroid of the apple's visible pixels.

Units: metres, pixels; rays and points in the camera's optical frame (x right, y down, z forward).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt
from scipy import ndimage

from harvestd.config.perception import SilhouetteConfig
from harvestd.drivers.interfaces import Intrinsics
from harvestd.perception.detection import BoolArray, Detection

F64 = npt.NDArray[np.float64]
Source = Literal["mask", "depth", "centroid"]

_HUBER_PX = 1.5  # edge residuals beyond this many pixels are down-weighted
_PRIOR_PX = 5.0  # the radius prior weighs as much as this many edge pixels one spread off
_MAX_STEPS = 12
_STEP_TOL_PX = 0.02
_ARC_BINS = 36  # the silhouette's span is counted in 10-degree sectors
_DEPTH_PIXELS = 600  # about this many of the apple's pixels give its distance
_CUT_PIXELS = 120  # about this many cut pixels keep the fitted circle around the apple
# Offsets (rows, columns) of the disc of radius 3 px around a pixel, for the outline's normals.
_ROWS, _COLS = np.mgrid[-3:4, -3:4]
_NORMAL_DY = _ROWS[np.hypot(_ROWS, _COLS) <= 3.0]
_NORMAL_DX = _COLS[np.hypot(_ROWS, _COLS) <= 3.0]
# An outline grown through the depth can take in a leaf at the apple's depth, so it must show
# more silhouette than the mask's own, and it is grown only this far (apparent radii) from the
# mask's centroid.
_DEPTH_MIN_ARC_DEG = 90.0
_DEPTH_REACH = 1.6


@dataclass(frozen=True, slots=True)
class Fix:
    """An apple's centre found from its pixels and depth.

    ``centre_m`` (3,) optical frame, metres; ``radius_m`` the radius the fit settled on.
    ``visible_fraction`` is the apple's own visible pixels over the area of its disc (about 1
    for a clear apple). ``source`` is the outline the centre came from: the detector's mask,
    the depth around it, or neither (the visible pixels' centroid); ``silhouette_arc_deg`` how
    much of that outline was silhouette."""

    centre_m: F64
    radius_m: float
    visible_fraction: float
    source: Source
    silhouette_arc_deg: float


@dataclass(frozen=True, slots=True)
class _View:
    """A window of the depth image: rays through its pixels (x/z per column, y/z per row, and
    the rays' lengths), which pixels have depth, and the range along each ray, metres."""

    y0: int
    x0: int
    xs: F64
    ys: F64
    norm: F64
    valid: BoolArray
    range_m: F64
    image_shape: tuple[int, int]

    @classmethod
    def around(
        cls,
        depth_m: npt.NDArray[np.float32],
        k: Intrinsics,
        detection: Detection,
        pad_px: int,
    ) -> _View:
        height, width = depth_m.shape
        x0, y0 = max(detection.x0 - pad_px, 0), max(detection.y0 - pad_px, 0)
        x1, y1 = min(detection.x1 + pad_px, width), min(detection.y1 + pad_px, height)
        xs = (np.arange(x0, x1, dtype=np.float64) - k.cx_px) / k.fx_px
        ys = (np.arange(y0, y1, dtype=np.float64) - k.cy_px) / k.fy_px
        norm = np.sqrt(xs[None, :] ** 2 + ys[:, None] ** 2 + 1.0)
        depth = depth_m[y0:y1, x0:x1].astype(np.float64)
        return cls(y0, x0, xs, ys, norm, depth > 0.0, depth * norm, (height, width))

    def place(self, pixels: BoolArray, y0: int, x0: int) -> BoolArray:
        """``pixels`` whose top-left pixel is (row ``y0``, column ``x0``) of the image, as a
        mask of this window (it must fit inside)."""
        out = np.zeros(self.valid.shape, dtype=np.bool_)
        h, w = pixels.shape
        out[y0 - self.y0 : y0 - self.y0 + h, x0 - self.x0 : x0 - self.x0 + w] = pixels
        return out

    def rays(self, rows: npt.NDArray[np.intp], cols: npt.NDArray[np.intp]) -> F64:
        """Unit rays (N, 3) through the window's pixels (rows, cols)."""
        out: F64 = (
            np.stack([self.xs[cols], self.ys[rows], np.ones(rows.size)], axis=1)
            / self.norm[rows, cols][:, None]
        )
        return out


@dataclass(frozen=True, slots=True)
class _Apple:
    """What the depth says of one apple: its pixels with depth (unit rays (N, 3) and ranges
    (N,), metres), its front range and the depth tolerance, metres."""

    rays: F64
    range_m: F64
    front_m: float
    tol_m: float

    def centre_distance(self, axis: F64, radius_m: float) -> float:
        """Distance to the centre of a sphere of ``radius_m`` on ``axis`` that the pixels
        measured: per pixel |c| = t cos(a) + sqrt(r^2 - t^2 sin^2(a)), ``a`` the angle to the
        axis, the median over pixels away from the rim (where the root is steep). Without such
        pixels, the front range plus one radius."""
        t = self.range_m
        cos_a = self.rays @ axis
        across2 = t * t * np.maximum(1.0 - cos_a * cos_a, 0.0)
        inner = across2 < (0.8 * radius_m) ** 2
        if np.count_nonzero(inner) < 3:
            return self.front_m + radius_m
        per_pixel = t[inner] * cos_a[inner] + np.sqrt(radius_m * radius_m - across2[inner])
        return float(np.median(per_pixel))


def locate_centre(
    depth_m: npt.NDArray[np.float32],
    intrinsics: Intrinsics,
    detection: Detection,
    mask: BoolArray,
    radius_m: float,
    config: SilhouetteConfig,
) -> Fix | None:
    """The centre of the apple whose pixels (within the detection's box) ``mask`` marks, or None
    if none of them has depth."""
    focal = 0.5 * (intrinsics.fx_px + intrinsics.fy_px)
    view = _View.around(depth_m, intrinsics, detection, config.search_px + 1)
    found = _own_pixels(view.place(mask, detection.y0, detection.x0), view, radius_m, config)
    if found is None:
        return None
    own, apple = found
    rows, cols = np.nonzero(own)
    centroid = view.rays(rows, cols).sum(axis=0)
    centroid /= np.linalg.norm(centroid)
    dist = apple.centre_distance(centroid, radius_m)
    apparent_px = focal * _tan_radius(radius_m, dist)
    fix = _fit_outline(
        view, own, apple, centroid, dist, radius_m, config, config.edge_inset_px, focal
    )
    if fix is not None:
        source: Source = "mask"
    else:
        # The colour missed part of the apple: take its outline from the depth around the mask.
        # Wide enough for the whole reach and the search beyond it.
        pad = math.ceil(_DEPTH_REACH * apparent_px) + config.search_px + 1
        wide = _View.around(depth_m, intrinsics, detection, pad)
        grown = _grow(wide, wide.place(own, view.y0, view.x0), apple, radius_m, apparent_px)
        inset = config.depth_edge_holes_px + 0.5
        fix = _fit_outline(
            wide, grown, apple, centroid, dist, radius_m, config, inset, focal, _DEPTH_MIN_ARC_DEG
        )
        source = "depth"
    if fix is None:
        axis, r, arc, source = centroid, radius_m, 0.0, "centroid"
    else:
        axis, r, dist, arc = fix
        apparent_px = focal * _tan_radius(r, dist)
    visible = rows.size / (math.pi * apparent_px * apparent_px)
    centre: F64 = dist * axis
    return Fix(centre, r, visible, source, arc)


def _fit_outline(
    view: _View,
    own: BoolArray,
    apple: _Apple,
    axis: F64,
    dist_m: float,
    radius_m: float,
    config: SilhouetteConfig,
    inset_px: float,
    focal_px: float,
    min_arc_deg: float | None = None,
) -> tuple[F64, float, float, float] | None:
    """The centre's ray, radius, distance and silhouette arc (degrees) from the outline of
    ``own``, whose edge lies ``inset_px`` inside the apple's; None if it shows too little
    silhouette."""
    sil, cut = _edges(own, view, dist_m + apple.tol_m, config.search_px)
    if np.count_nonzero(sil) < config.min_silhouette_px:
        return None
    # In the tangent plane a pixel shrinks about with the cosine of the angle off the optical
    # axis.
    inset = inset_px * float(axis[2]) / focal_px
    tan_b = _tan_radius(radius_m, dist_m)
    fit = fit_cone(
        view.rays(*np.nonzero(sil)),
        view.rays(*(side[:: max(side.size // _CUT_PIXELS, 1)] for side in np.nonzero(cut))),
        axis,
        tan_b - inset,
        config.radius_spread,
        focal_px,
    )
    if fit.arc_deg < (config.min_arc_deg if min_arc_deg is None else min_arc_deg):
        return None
    # The angular radius and the pixels' depths together give the radius and the distance.
    sin_b = math.sin(math.atan(fit.tan_radius + inset))
    spread = 3.0 * config.radius_spread * radius_m
    r = radius_m
    for _ in range(2):
        r = min(
            max(apple.centre_distance(fit.axis, r) * sin_b, radius_m - spread), radius_m + spread
        )
    return fit.axis, r, apple.centre_distance(fit.axis, r), fit.arc_deg


@dataclass(frozen=True, slots=True)
class ConeFit:
    """The fitted centre ray (unit, optical frame), the tangent of the angular radius of the
    fitted edge, and the span of the silhouette around the centre, degrees."""

    axis: F64
    tan_radius: float
    arc_deg: float


def fit_cone(
    silhouette: F64,
    cuts: F64,
    axis0: F64,
    tan_radius0: float,
    radius_spread: float,
    focal_px: float,
) -> ConeFit:
    """The cone (centre ray, angular radius) whose edge passes through the ``silhouette`` rays
    (N, 3) and which holds the ``cuts`` rays (M, 3) inside, starting from ``axis0``.

    Each step views the rays gnomonically about the current axis, where the cone's edge is a
    circle around the origin, and moves the circle's centre and radius by one Gauss-Newton step
    with Huber weights. The radius is held near ``tan_radius0`` by a prior of relative spread
    ``radius_spread`` (0 holds it fixed) worth ``_PRIOR_PX`` edge pixels. ``focal_px`` gives
    the size of a pixel in the tangent plane."""
    rays = np.concatenate([silhouette, cuts])
    n_sil = len(silhouette)
    axis = axis0 / np.linalg.norm(axis0)
    rho = tan_radius0
    huber = _HUBER_PX / focal_px
    prior = 0.0
    if radius_spread > 0.0:
        prior = _PRIOR_PX / (focal_px * radius_spread * tan_radius0) ** 2
    jac = np.empty((len(rays), 3))
    jac[:, 2] = -1.0
    g = np.zeros((n_sil, 2))
    for _ in range(_MAX_STEPS):
        e1, e2 = _basis(axis)
        g_all = _gnomonic(rays, axis, e1, e2)
        d = np.maximum(np.hypot(g_all[:, 0], g_all[:, 1]), 1e-12)
        res = d - rho
        jac[:, 0] = -g_all[:, 0] / d
        jac[:, 1] = -g_all[:, 1] / d
        w = np.minimum(1.0, huber / np.maximum(np.abs(res), 1e-15))
        w[n_sil:][res[n_sil:] <= 0.0] = 0.0  # a cut only pushes when it is outside
        jw = jac * w[:, None]
        normal = jw.T @ jac
        grad = jw.T @ res
        if prior > 0.0:
            normal[2, 2] += prior
            grad[2] += prior * (rho - tan_radius0)
        else:
            normal[2, :2] = normal[:2, 2] = 0.0
            normal[2, 2], grad[2] = 1.0, 0.0
        normal[0, 0] += 1e-12
        normal[1, 1] += 1e-12
        step = -np.linalg.solve(normal, grad)
        axis = axis + step[0] * e1 + step[1] * e2
        axis /= np.linalg.norm(axis)
        rho = max(rho + float(step[2]), 0.25 * tan_radius0)
        g = g_all[:n_sil]
        if math.hypot(step[0], step[1]) * focal_px < _STEP_TOL_PX:
            break
    angles = np.arctan2(g[:, 1], g[:, 0])
    sectors = np.unique(((angles + math.pi) * (_ARC_BINS / (2.0 * math.pi))).astype(np.intp))
    return ConeFit(axis, rho, 360.0 * len(sectors) / _ARC_BINS)


def _own_pixels(
    mask: BoolArray, view: _View, radius_m: float, config: SilhouetteConfig
) -> tuple[BoolArray, _Apple] | None:
    """The mask's pixels that belong to the apple (those whose depth does not contradict it;
    pixels without depth stay) and what their depth says of it; None without depth."""
    valid, rng = view.valid, view.range_m
    s = np.sort(rng[mask & valid])
    if s.size == 0:
        return None
    # The densest span of depths one radius deep: the apple that fills most of the mask.
    count = np.searchsorted(s, s + radius_m, side="right") - np.arange(s.size)
    best = int(np.argmax(count))
    cluster = s[best : best + int(count[best])]
    front = float(cluster[int(0.05 * cluster.size)])
    tol = max(3.0 * config.depth_sigma_m_per_m2 * front * front, 0.1 * radius_m)
    own = mask & ~(valid & ((rng < front - tol) | (rng > front + radius_m + tol)))
    labels, n = ndimage.label(own)
    if n > 1:
        sizes = np.bincount(labels.ravel())
        sizes[0] = 0
        own = labels == int(np.argmax(sizes))
    rows, cols = np.nonzero(own & valid)
    # The distance is a median: a few hundred pixels fix it to a fraction of a millimetre.
    every = max(rows.size // _DEPTH_PIXELS, 1)
    rows, cols = rows[::every], cols[::every]
    return own, _Apple(view.rays(rows, cols), rng[rows, cols], front, tol)


def _grow(
    view: _View, own: BoolArray, apple: _Apple, radius_m: float, apparent_px: float
) -> BoolArray:
    """``own`` grown over the connected pixels at the apple's depth (front to one radius
    behind, within the tolerance) near it: the apple's outline as the depth sees it."""
    rng = view.range_m
    slab = view.valid & (rng >= apple.front_m - apple.tol_m)
    slab &= rng <= apple.front_m + radius_m + apple.tol_m
    rows, cols = np.nonzero(own)
    vv = np.arange(own.shape[0])[:, None] - rows.mean()
    uu = np.arange(own.shape[1])[None, :] - cols.mean()
    near = vv * vv + uu * uu <= (_DEPTH_REACH * apparent_px) ** 2
    labels, _n = ndimage.label((slab | own) & near)
    touching = np.unique(labels[own])
    grown = np.isin(labels, touching[touching > 0]) | own
    # Bridge the sensor's random dropouts.
    grown = (ndimage.binary_closing(grown, iterations=2) & near) | own
    filled: BoolArray = ndimage.binary_fill_holes(grown)
    return filled


def _edges(
    own: BoolArray, view: _View, behind_m: float, search_px: int
) -> tuple[BoolArray, BoolArray]:
    """The outline of ``own`` split into silhouette (nothing nearer than ``behind_m`` within
    ``search_px`` straight out from it) and cuts (the rest); the image's border is neither."""
    rows, cols = np.nonzero(own & ~_interior(own))
    # Outward normals: away from the mean offset of the apple's pixels around each edge pixel.
    h, w = own.shape
    ny, nx = _NORMAL_DY, _NORMAL_DX
    ry = np.clip(rows[:, None] + ny[None, :], 0, h - 1)
    rx = np.clip(cols[:, None] + nx[None, :], 0, w - 1)
    weight = own[ry, rx].astype(np.float64)
    ny, nx = -(weight @ ny), -(weight @ nx)
    length = np.hypot(nx, ny)
    length[length == 0.0] = 1.0
    steps = np.arange(1, search_px + 1, dtype=np.float64)
    sy = np.rint(rows[:, None] + (ny / length)[:, None] * steps[None, :]).astype(np.intp)
    sx = np.rint(cols[:, None] + (nx / length)[:, None] * steps[None, :]).astype(np.intp)
    inside = (sy >= 0) & (sy < h) & (sx >= 0) & (sx < w)
    sy, sx = np.clip(sy, 0, h - 1), np.clip(sx, 0, w - 1)
    others = np.where(view.valid & ~own, view.range_m, np.inf)
    nearest = np.where(inside, others[sy, sx], np.inf).min(axis=1, initial=np.inf)
    far = nearest > behind_m
    # Pixels on the image's border: the apple goes on beyond them.
    border = (
        ((rows == 0) & (view.y0 == 0))
        | ((cols == 0) & (view.x0 == 0))
        | ((rows == h - 1) & (view.y0 + h == view.image_shape[0]))
        | ((cols == w - 1) & (view.x0 + w == view.image_shape[1]))
    )
    silhouette = np.zeros_like(own)
    cut = np.zeros_like(own)
    silhouette[rows[far & ~border], cols[far & ~border]] = True
    cut[rows[~far & ~border], cols[~far & ~border]] = True
    return silhouette, cut


def _tan_radius(radius_m: float, dist_m: float) -> float:
    """tan(beta) of a sphere of ``radius_m`` whose centre is ``dist_m`` away (beta its angular
    radius); a sphere around the camera counts as seen at 84 degrees."""
    return radius_m / math.sqrt(max(dist_m * dist_m - radius_m * radius_m, 0.01 * radius_m**2))


def _interior(own: BoolArray) -> BoolArray:
    """Pixels of ``own`` whose four neighbours are all in it (outside the window is not)."""
    out = own.copy()
    out[1:, :] &= own[:-1, :]
    out[:-1, :] &= own[1:, :]
    out[:, 1:] &= own[:, :-1]
    out[:, :-1] &= own[:, 1:]
    out[0, :] = out[-1, :] = False
    out[:, 0] = out[:, -1] = False
    return out


def _basis(axis: F64) -> tuple[F64, F64]:
    """Two unit vectors completing ``axis`` (unit) to a right-handed frame: y x axis, and
    axis x that (the image's x and y, about)."""
    ax, ay, az = float(axis[0]), float(axis[1]), float(axis[2])
    n = math.hypot(az, ax)
    e1 = np.array([az / n, 0.0, -ax / n])
    e2 = np.array([ay * e1[2], az * e1[0] - ax * e1[2], -ay * e1[0]])
    return e1, e2


def _gnomonic(rays: F64, axis: F64, e1: F64, e2: F64) -> F64:
    """The rays (N, 3) projected on the plane tangent at ``axis``, (N, 2)."""
    p = rays @ np.stack([e1, e2, axis], axis=1)
    out: F64 = p[:, :2] / p[:, 2:3]
    return out
