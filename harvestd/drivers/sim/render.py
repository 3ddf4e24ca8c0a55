"""The synthetic RGB-D picture: a pinhole camera looking at a tree section (pure numpy, no I/O).

Layers, nearest wins per pixel (a z-buffer in optical-frame depth, metres, 0 = nothing):
background (sky, the ground plane, the next tree row as a textured wall), branches (tapered
capsules), leaves (pointed ellipses at depths in front of and among the apples), and the
apples (ray-traced spheres: Lambert shading, a specular highlight, a ground-colour patch and
blush stripes).
The first three are static: they are built once per scene and cached (the background, which
depends on the camera alone, once per renderer). Apples are traced only inside their bounding
boxes, and the whole clean picture is reused while no apple moved. The end-effector's marker
plate moves with the arm: it is drawn per frame over copies of the clean picture
(``marker_plate.py``), so the cache stays the scene's alone.

The depth map then gets the D435's errors: Gaussian noise with sigma growing as z^2, a band of
missing pixels around each depth discontinuity, random dropouts, and nothing outside the
camera's range. Noise is drawn from banks made once, at a random offset per frame.

Every rendering carries the truth per apple (``AppleTruth``) so tests can score perception.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import numpy.typing as npt

from harvestd.config.camera import CameraConfig, RenderConfig
from harvestd.config.marker import MarkerConfig
from harvestd.drivers.interfaces import Intrinsics
from harvestd.drivers.sim.foliage import (
    Leaf,
    branch_segments,
    canopy_box,
    edge_band,
    leaves,
    smooth_noise,
)
from harvestd.drivers.sim.geometry import CameraGeometry
from harvestd.drivers.sim.marker_plate import PlateView, draw_plate, marker_pattern, plate_corners
from harvestd.drivers.sim.scene import Apple, AppleState, Scene

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]
U8 = npt.NDArray[np.uint8]
Bool = npt.NDArray[np.bool_]

DRAWN_STATES = frozenset({AppleState.ON_TREE, AppleState.HELD})

# Towards the sun, optical frame (x right, y down, z forward): above, left, behind the camera.
_SUN = np.array([-0.35, -0.75, -0.55]) / np.linalg.norm([-0.35, -0.75, -0.55])
_NOISE_PAD = 97  # noise banks are this much larger than the frame; windows start at random
_APPLE_GROUND_RGB = np.array([205.0, 185.0, 85.0])  # the yellow-green under the blush
_APPLE_BLUSH_RGB = np.array([165.0, 28.0, 36.0])  # the red of the stripes


@dataclass(frozen=True, slots=True)
class AppleTruth:
    """What the renderer knows about one drawn apple.

    ``mask`` covers the apple's silhouette box, whose top-left pixel is ``mask_origin``
    (column, row); it marks the pixels where this apple is the nearest surface. ``bbox`` is the
    tight box of those pixels as (x0, y0, x1, y1) with exclusive ends (slice convention), or
    None if none is visible. ``projected_px`` counts the silhouette's pixels inside the image
    as if nothing occluded it.
    """

    apple_id: int
    centre_cam_m: F64  # (3,) optical frame
    radius_m: float
    centre_px: tuple[float, float]  # (u, v) where the centre projects
    projected_px: int
    visible_px: int
    mask_origin: tuple[int, int]
    mask: Bool
    bbox: tuple[int, int, int, int] | None

    @property
    def visible_fraction(self) -> float:
        return self.visible_px / self.projected_px if self.projected_px else 0.0

    def full_mask(self, height_px: int, width_px: int) -> Bool:
        out = np.zeros((height_px, width_px), dtype=np.bool_)
        x0, y0 = self.mask_origin
        h, w = self.mask.shape
        out[y0 : y0 + h, x0 : x0 + w] = self.mask
        return out


@dataclass(frozen=True, slots=True)
class MarkerTruth:
    """The drawn marker: its frame in the optical frame (4, 4: origin at the plate's centre, x
    to the pattern's right, y up it, z out of its face), where the black square's corners
    project (4, 2: (u, v) pixels, OpenCV's order: top-left, top-right, bottom-right,
    bottom-left) and how many pixels of its plate are the nearest surface (0: hidden)."""

    pose_cam: F64
    corners_px: F64
    visible_px: int


@dataclass(frozen=True, slots=True)
class Rendering:
    """One picture. ``rgb`` (H, W, 3) uint8 and ``clean_depth_m`` (H, W) float32 (the true
    optical-frame z, 0 where nothing is hit) are read-only and may be shared between frames;
    ``depth_m`` is the measured depth (noise, holes = 0) and belongs to the caller. ``marker``:
    the end-effector's marker, when one was drawn (in front of the camera)."""

    rgb: U8
    depth_m: F32
    clean_depth_m: F32
    truth: tuple[AppleTruth, ...]
    marker: MarkerTruth | None = None


@dataclass(slots=True)
class _Layer:
    """A picture being composed: colour, z-buffer (0 = nothing) and missing-depth mask."""

    rgb: U8
    depth: F32
    holes: Bool


@dataclass(slots=True)
class _Look:
    """An apple's fixed appearance, drawn from its id."""

    ground_dir: F64  # unit vector: where the yellow-green patch faces
    ground_amount: float
    blush_amount: float
    streak_hz: float
    streak_phase: float


@dataclass(slots=True)
class _Clean:
    """The noise-free picture of one apple layout, reused while nothing moves."""

    signature: tuple[tuple[int, str, bytes], ...]
    rgb: U8
    depth: F32
    holes: Bool
    truth: tuple[AppleTruth, ...]
    sigma: F32  # depth noise sigma per metre of depth: k * z


class Renderer:
    """Renders a ``Scene`` as the configured camera sees it, with the ``marker`` (when one is
    fitted) wherever ``render`` is told it is. Deterministic for a given ``rng`` and sequence
    of calls."""

    def __init__(
        self, camera: CameraConfig, rng: np.random.Generator, marker: MarkerConfig | None = None
    ) -> None:
        self._camera = camera
        self._marker = marker if marker is not None and marker.fitted else None
        self._pattern: U8 | None = marker_pattern(self._marker) if self._marker else None
        self._cfg: RenderConfig = camera.render
        self.geometry = CameraGeometry(camera)  # the plant's own camera model (geometry.py)
        self.intrinsics: Intrinsics = self.geometry.intrinsics
        self._xs, self._ys = self.geometry.ray_slopes()
        self._rng = rng
        self._seed = int(rng.integers(2**32))
        h, w = self.intrinsics.height_px, self.intrinsics.width_px
        bank_rng = np.random.default_rng([self._seed, 1])
        self._depth_bank: F32 = bank_rng.standard_normal(
            (h + _NOISE_PAD, w + _NOISE_PAD), dtype=np.float32
        )
        self._dropout_bank: Bool = bank_rng.random((h + _NOISE_PAD, w + _NOISE_PAD)) < (
            self._cfg.depth_dropout
        )
        self._grain: F32 = bank_rng.uniform(-1.0, 1.0, (h, w)).astype(np.float32)
        self._static: _Layer | None = None
        self._static_scene: Scene | None = None
        # The background depends on the camera alone: drawn for the first tree, then copied,
        # with the static layers' generator as it was left (``_build_static``).
        self._backdrop: tuple[_Layer, Mapping[str, Any]] | None = None
        self._clean: _Clean | None = None
        self._looks: dict[int, _Look] = {}
        self._marker_noise = np.random.default_rng([self._seed, 4])

    # -- public ------------------------------------------------------------------------------

    def render(self, scene: Scene, marker_base: F64 | None = None) -> Rendering:
        """The picture of ``scene`` now: apples on the tree or held by the tube, and the marker
        plate (if one is fitted) with its frame at ``marker_base`` (4, 4, base frame)."""
        if scene is not self._static_scene or self._static is None:
            self._static = self._build_static(scene)
            self._static_scene = scene
            self._clean = None
            self._looks.clear()  # a new tree: its apples have new ids (looks are re-derivable)
        drawn = [a for a in scene.apples if a.state in DRAWN_STATES]
        signature = tuple(
            (a.apple_id, a.state.value, np.round(a.centre_m, 5).tobytes()) for a in drawn
        )
        if self._clean is None or self._clean.signature != signature:
            self._clean = self._compose(signature, drawn, self._static)
        if self._marker is not None and marker_base is not None:
            return self._with_marker(self._clean, marker_base)
        return Rendering(
            rgb=self._clean.rgb,
            depth_m=self._measure(self._clean),
            clean_depth_m=self._clean.depth,
            truth=self._clean.truth,
        )

    # -- the marker (per frame) --------------------------------------------------------------

    def _with_marker(self, clean: _Clean, marker_base: F64) -> Rendering:
        """The clean picture with the marker plate drawn over copies of its layers."""
        assert self._marker is not None
        assert self._pattern is not None
        size = self._marker.size_m
        pose = self.geometry.base_to_optical @ marker_base
        rgb, depth = clean.rgb.copy(), clean.depth.copy()
        view = draw_plate(
            pose,
            size,
            self._marker.border_m,
            self._pattern,
            self.intrinsics,
            rgb,
            depth,
            (self._cfg.ambient, _SUN),
            self._grain,
            self._marker_noise,
            self._cfg.marker_noise_std,
        )
        if view is None:
            return Rendering(clean.rgb, self._measure(clean), clean.depth, clean.truth)
        holes = clean.holes.copy()
        pad = self._cfg.edge_hole_px + 1
        h, w = depth.shape
        u0, v0, u1, v1 = view.box
        eu0, ev0, eu1, ev1 = max(u0 - pad, 0), max(v0 - pad, 0), min(u1 + pad, w), min(v1 + pad, h)
        holes[ev0:ev1, eu0:eu1] |= edge_band(depth[ev0:ev1, eu0:eu1], self._cfg.edge_hole_px)
        k = np.float32(self._cfg.depth_noise_m_per_m2)
        rgb.flags.writeable = False
        depth.flags.writeable = False
        drawn = _Clean(clean.signature, rgb, depth, holes, clean.truth, k * depth)
        corners = plate_corners(pose, size / 2.0)
        truth = MarkerTruth(
            pose_cam=pose,
            corners_px=np.array([self.geometry.pixel(c) for c in corners]),
            visible_px=int(np.count_nonzero(view.wins)),
        )
        return Rendering(
            rgb=rgb,
            depth_m=self._measure(drawn),
            clean_depth_m=depth,
            truth=tuple(_hidden_by(a, view) for a in clean.truth),
            marker=truth,
        )

    # -- the apples (per layout) -------------------------------------------------------------

    def _compose(
        self, signature: tuple[tuple[int, str, bytes], ...], apples: Sequence[Apple], base: _Layer
    ) -> _Clean:
        layer = _Layer(base.rgb.copy(), base.depth.copy(), base.holes.copy())
        ids = np.full(layer.depth.shape, -1, dtype=np.int32)
        drawn: list[tuple[int, Apple, F64, tuple[int, int, int, int], int]] = []
        for index, apple in enumerate(apples):
            centre = self.geometry.to_optical(apple.centre_m)
            box = self._sphere_box(centre, apple.radius_m)
            if box is None:
                continue
            projected = self._draw_apple(apple, centre, box, layer, ids, index)
            drawn.append((index, apple, centre, box, projected))
        truth = []
        pad = self._cfg.edge_hole_px + 1
        h, w = layer.depth.shape
        for index, apple, centre, (u0, v0, u1, v1), projected in drawn:
            mask = ids[v0:v1, u0:u1] == index
            truth.append(self._truth(apple, centre, (u0, v0), mask, projected))
            # Depth edges around this apple, now that every apple is in place.
            eu0, ev0, eu1, ev1 = (
                max(u0 - pad, 0),
                max(v0 - pad, 0),
                min(u1 + pad, w),
                min(v1 + pad, h),
            )
            band = edge_band(layer.depth[ev0:ev1, eu0:eu1], self._cfg.edge_hole_px)
            layer.holes[v0:v1, u0:u1] = band[v0 - ev0 : v1 - ev0, u0 - eu0 : u1 - eu0]
        layer.rgb.flags.writeable = False
        layer.depth.flags.writeable = False
        k = np.float32(self._cfg.depth_noise_m_per_m2)
        return _Clean(signature, layer.rgb, layer.depth, layer.holes, tuple(truth), k * layer.depth)

    def _sphere_box(self, centre: F64, radius_m: float) -> tuple[int, int, int, int] | None:
        """The silhouette's pixel box (u0, v0, u1, v1), exclusive ends, clipped to the image;
        None if the sphere is behind the camera, touches its centre or falls outside."""
        cx, cy, cz = (float(c) for c in centre)
        if (
            cz <= radius_m * 1.05
            or math.hypot(cx, cz) <= radius_m
            or math.hypot(cy, cz) <= radius_m
        ):
            return None
        k = self.intrinsics

        def extent(c: float, f: float, pc: float) -> tuple[float, float]:
            alpha = math.atan2(c, cz)
            beta = math.asin(radius_m / math.hypot(c, cz))
            if abs(alpha) + beta >= math.pi / 2:
                return -math.inf, math.inf
            return f * math.tan(alpha - beta) + pc, f * math.tan(alpha + beta) + pc

        ulo, uhi = extent(cx, k.fx_px, k.cx_px)
        vlo, vhi = extent(cy, k.fy_px, k.cy_px)
        u0, u1 = max(math.floor(ulo), 0), min(math.ceil(uhi) + 1, k.width_px)
        v0, v1 = max(math.floor(vlo), 0), min(math.ceil(vhi) + 1, k.height_px)
        if u0 >= u1 or v0 >= v1:
            return None
        return u0, v0, u1, v1

    def _draw_apple(
        self,
        apple: Apple,
        c: F64,
        box: tuple[int, int, int, int],
        layer: _Layer,
        ids: npt.NDArray[np.int32],
        index: int,
    ) -> int:
        """Ray-trace one sphere into ``layer`` inside ``box``; returns its silhouette pixels."""
        u0, v0, u1, v1 = box
        r = apple.radius_m
        xs = self._xs[u0:u1][None, :]
        ys = self._ys[v0:v1][:, None]
        a = xs * xs + ys * ys + 1.0
        b = xs * c[0] + ys * c[1] + c[2]
        disc = b * b - a * (float(c @ c) - r * r)
        inside = disc > 0.0
        t = (b - np.sqrt(np.maximum(disc, 0.0))) / a  # optical z of the near surface
        zbuf = layer.depth[v0:v1, u0:u1]
        wins = inside & ((t < zbuf) | (zbuf == 0.0))
        nx = (t * xs - c[0]) / r
        ny = (t * ys - c[1]) / r
        nz = (t - c[2]) / r
        colour = self._apple_colour(apple, c, nx, ny, nz, self._grain[v0:v1, u0:u1])
        zbuf[wins] = t[wins]
        layer.rgb[v0:v1, u0:u1][wins] = colour[wins]
        ids[v0:v1, u0:u1][wins] = index
        return int(np.count_nonzero(inside))

    def _apple_colour(self, apple: Apple, c: F64, nx: F64, ny: F64, nz: F64, grain: F32) -> U8:
        look = self._look(apple.apple_id)
        lambert = np.maximum(nx * _SUN[0] + ny * _SUN[1] + nz * _SUN[2], 0.0)
        view = -c / np.linalg.norm(c)
        half = _SUN + view
        half /= np.linalg.norm(half)
        spec = np.maximum(nx * half[0] + ny * half[1] + nz * half[2], 0.0) ** 40
        g = look.ground_dir
        ground = np.clip((nx * g[0] + ny * g[1] + nz * g[2] - 0.1) * 1.6, 0.0, 1.0)
        ground *= look.ground_amount
        # Blush stripes running from stalk to calyx, darker and redder than the base colour.
        stripes = np.sin(look.streak_hz * np.arctan2(nx, ny) + look.streak_phase)
        blush = look.blush_amount * np.clip(0.5 + 0.8 * stripes, 0.0, 1.0) * (1.0 - ground)
        base = np.asarray(apple.colour_rgb, dtype=np.float64)
        skin = base * (1.0 - ground[..., None]) + _APPLE_GROUND_RGB * ground[..., None]
        skin = skin * (1.0 - blush[..., None]) + _APPLE_BLUSH_RGB * blush[..., None]
        ambient = self._cfg.ambient
        light = (ambient + (1.0 - ambient) * lambert) * (1.0 + 0.05 * grain)
        rgb = skin * light[..., None] + 150.0 * spec[..., None]
        out: U8 = np.clip(rgb, 0.0, 255.0).astype(np.uint8)
        return out

    def _look(self, apple_id: int) -> _Look:
        look = self._looks.get(apple_id)
        if look is None:
            rng = np.random.default_rng([self._seed, 2, apple_id])
            d = rng.standard_normal(3)
            look = _Look(
                ground_dir=d / np.linalg.norm(d),
                ground_amount=float(rng.uniform(0.1, 0.45)),
                blush_amount=float(rng.uniform(0.2, 0.6)),
                streak_hz=float(rng.integers(5, 11)),
                streak_phase=float(rng.uniform(0.0, 2.0 * math.pi)),
            )
            self._looks[apple_id] = look
        return look

    def _truth(
        self,
        apple: Apple,
        centre: F64,
        origin: tuple[int, int],
        mask: Bool,
        projected: int,
    ) -> AppleTruth:
        u, v = self.geometry.pixel(centre)
        rows = np.flatnonzero(mask.any(axis=1))
        cols = np.flatnonzero(mask.any(axis=0))
        bbox = None
        if rows.size:
            x0, y0 = origin
            bbox = (
                x0 + int(cols[0]),
                y0 + int(rows[0]),
                x0 + int(cols[-1]) + 1,
                y0 + int(rows[-1]) + 1,
            )
        return AppleTruth(
            apple_id=apple.apple_id,
            centre_cam_m=centre,
            radius_m=apple.radius_m,
            centre_px=(u, v),
            projected_px=projected,
            visible_px=int(np.count_nonzero(mask)),
            mask_origin=origin,
            mask=mask,
            bbox=bbox,
        )

    # -- the depth sensor (per frame) --------------------------------------------------------

    def _measure(self, clean: _Clean) -> F32:
        oy, ox = (int(o) for o in self._rng.integers(_NOISE_PAD, size=2))
        h, w = clean.depth.shape
        noise = self._depth_bank[oy : oy + h, ox : ox + w]
        depth: F32 = clean.depth + clean.sigma * clean.depth * noise
        missing = clean.holes | self._dropout_bank[oy : oy + h, ox : ox + w]
        missing |= depth < self._camera.min_depth_m
        missing |= depth > self._camera.max_depth_m
        depth[missing] = 0.0
        return depth

    # -- the static layers (per scene) -------------------------------------------------------

    def _build_static(self, scene: Scene) -> _Layer:
        rng = np.random.default_rng([self._seed, 3])
        if self._backdrop is None:
            backdrop = self._background(rng)
            self._backdrop = (backdrop, rng.bit_generator.state)
        else:
            backdrop, rng.bit_generator.state = self._backdrop
        layer = _Layer(backdrop.rgb.copy(), backdrop.depth.copy(), backdrop.holes.copy())
        lo, hi = canopy_box(scene)
        for segment in branch_segments(rng, lo, hi, self._cfg):
            self._draw_capsule(layer, *segment)
        for leaf in leaves(rng, scene, lo, hi, self._cfg):
            self._draw_leaf(layer, leaf)
        layer.holes = edge_band(layer.depth, self._cfg.edge_hole_px)
        return layer

    def _background(self, rng: np.random.Generator) -> _Layer:
        """Sky, ground plane and the next row's canopy wall."""
        cfg = self._cfg
        h, w = self.intrinsics.height_px, self.intrinsics.width_px
        to_base = self.geometry.optical_to_base
        rot, origin = to_base[:3, :3], to_base[:3, 3]
        # Base-frame direction of each pixel's ray, scaled so its optical z is 1.
        dx = rot[0, 0] * self._xs[None, :] + rot[0, 1] * self._ys[:, None] + rot[0, 2]
        dz = rot[2, 0] * self._xs[None, :] + rot[2, 1] * self._ys[:, None] + rot[2, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            t_ground = np.where(dz < -1e-6, (cfg.ground_z_m - origin[2]) / dz, np.inf)
            t_wall = np.where(dx > 1e-6, (cfg.far_canopy_x_m - origin[0]) / dx, np.inf)
        wall_z = origin[2] + t_wall * dz
        t_wall = np.where(wall_z <= cfg.far_canopy_top_z_m, t_wall, np.inf)
        relief = smooth_noise(rng, (h, w), 40.0)
        t_wall = t_wall + 0.15 * relief
        wall = t_wall < t_ground
        depth = np.where(wall, t_wall, t_ground)
        depth = np.where(np.isfinite(depth) & (depth > 0), depth, 0.0).astype(np.float32)

        rgb = np.empty((h, w, 3), dtype=np.float64)
        rows = np.linspace(0.0, 1.0, h)[:, None, None]
        rgb[:] = (
            np.array([120.0, 170.0, 230.0]) * (1 - rows) + np.array([210.0, 225.0, 240.0]) * rows
        )
        n1, n2, n3 = (smooth_noise(rng, (h, w), s) for s in (24.0, 6.0, 2.0))
        foliage = (
            np.array([55.0, 85.0, 35.0])[None, None, :]
            * (0.75 + 0.18 * n1 + 0.12 * n2 + 0.06 * n3)[..., None]
        )
        sunlit = np.clip(n2 - 0.9, 0.0, 1.0)[..., None]
        foliage = foliage * (1 - sunlit) + np.array([130.0, 160.0, 70.0]) * sunlit
        gap = np.clip(-n1 - 1.2, 0.0, 1.0)[..., None]
        foliage = foliage * (1 - gap) + np.array([25.0, 32.0, 18.0]) * gap
        grass = (
            np.array([95.0, 115.0, 55.0])[None, None, :] * (0.85 + 0.1 * n2 + 0.08 * n3)[..., None]
        )
        ground = ~wall & np.isfinite(t_ground)
        rgb[wall] = foliage[wall]
        rgb[ground] = grass[ground]
        rgb_u8 = np.clip(rgb, 0.0, 255.0).astype(np.uint8)
        return _Layer(rgb_u8, depth, np.zeros((h, w), dtype=np.bool_))

    def _draw_capsule(
        self, layer: _Layer, p0: F64, p1: F64, r0: float, r1: float, colour: F64
    ) -> None:
        """A tapered cylinder from ``p0`` to ``p1`` (base frame), radii ``r0``..``r1``."""
        k = self.intrinsics
        a, b = self.geometry.to_optical(p0), self.geometry.to_optical(p1)
        if a[2] < 0.1 or b[2] < 0.1:
            return
        ua = np.array(self.geometry.pixel(a))
        ub = np.array(self.geometry.pixel(b))
        wa, wb = k.fx_px * r0 / a[2], k.fx_px * r1 / b[2]
        margin = max(wa, wb) + 1.0
        u0 = max(math.floor(min(ua[0], ub[0]) - margin), 0)
        u1 = min(math.ceil(max(ua[0], ub[0]) + margin) + 1, k.width_px)
        v0 = max(math.floor(min(ua[1], ub[1]) - margin), 0)
        v1 = min(math.ceil(max(ua[1], ub[1]) + margin) + 1, k.height_px)
        if u0 >= u1 or v0 >= v1:
            return
        uu = np.arange(u0, u1, dtype=np.float64)[None, :]
        vv = np.arange(v0, v1, dtype=np.float64)[:, None]
        seg = ub - ua
        length2 = float(seg @ seg) or 1e-9
        s = np.clip(((uu - ua[0]) * seg[0] + (vv - ua[1]) * seg[1]) / length2, 0.0, 1.0)
        du = uu - (ua[0] + s * seg[0])
        dv = vv - (ua[1] + s * seg[1])
        half = wa + (wb - wa) * s
        across = np.sqrt(du * du + dv * dv) / np.maximum(half, 0.5)
        inside = across < 1.0
        bulge = np.sqrt(np.clip(1.0 - across * across, 0.0, 1.0))
        z = a[2] + (b[2] - a[2]) * s - (r0 + (r1 - r0) * s) * bulge
        zbuf = layer.depth[v0:v1, u0:u1]
        wins = inside & ((z < zbuf) | (zbuf == 0.0))
        # Lit from the upper left: brighter on the side facing it.
        side = np.clip(0.5 - 0.5 * (du * _SUN[0] + dv * _SUN[1]) / np.maximum(half, 0.5), 0, 1)
        shade = self._cfg.ambient + (1 - self._cfg.ambient) * (0.3 + 0.7 * side) * bulge
        grain = 1.0 + 0.12 * self._grain[v0:v1, u0:u1]
        rgb = np.clip(colour * (shade * grain)[..., None], 0, 255).astype(np.uint8)
        zbuf[wins] = z[wins]
        layer.rgb[v0:v1, u0:u1][wins] = rgb[wins]

    def _draw_leaf(self, layer: _Layer, leaf: Leaf) -> None:
        k = self.intrinsics
        c = self.geometry.to_optical(leaf.centre_m)
        if c[2] < 0.1:
            return
        u_c, v_c = self.geometry.pixel(c)
        half_len = k.fx_px * leaf.length_m / 2.0 / c[2]
        half_wid = half_len * leaf.width_ratio
        u0 = max(math.floor(u_c - half_len) - 1, 0)
        u1 = min(math.ceil(u_c + half_len) + 2, k.width_px)
        v0 = max(math.floor(v_c - half_len) - 1, 0)
        v1 = min(math.ceil(v_c + half_len) + 2, k.height_px)
        if u0 >= u1 or v0 >= v1:
            return
        ca, sa = math.cos(leaf.angle_rad), math.sin(leaf.angle_rad)
        du = np.arange(u0, u1, dtype=np.float64)[None, :] - u_c
        dv = np.arange(v0, v1, dtype=np.float64)[:, None] - v_c
        s = (du * ca + dv * sa) / half_len  # along the midrib, -1 (stalk) .. 1 (tip)
        q = (-du * sa + dv * ca) / max(half_wid, 0.5)  # across, -1 .. 1 at the widest
        profile = np.clip(1.0 - s * s, 0.0, None) ** 0.6 * (1.0 + 0.25 * s * (s < 0))
        inside = (np.abs(s) < 1.0) & (np.abs(q) < profile)
        z = c[2] + leaf.tilt * s * leaf.length_m / 2.0
        zbuf = layer.depth[v0:v1, u0:u1]
        wins = inside & ((z < zbuf) | (zbuf == 0.0))
        rib = np.abs(q) < 0.08
        shade = leaf.shade * (1.0 + 0.12 * rib) * (1.0 - 0.15 * np.abs(q))
        shade = shade * (1.0 + 0.06 * self._grain[v0:v1, u0:u1])
        rgb = np.clip(leaf.colour * shade[..., None], 0, 255).astype(np.uint8)
        zbuf[wins] = z[wins]
        layer.rgb[v0:v1, u0:u1][wins] = rgb[wins]


def _hidden_by(apple: AppleTruth, plate: PlateView) -> AppleTruth:
    """``apple``'s truth with the pixels the marker plate won taken out of its mask."""
    x0, y0 = apple.mask_origin
    mh, mw = apple.mask.shape
    u0, v0, u1, v1 = plate.box
    cu0, cv0, cu1, cv1 = max(u0, x0), max(v0, y0), min(u1, x0 + mw), min(v1, y0 + mh)
    if cu0 >= cu1 or cv0 >= cv1:
        return apple
    lost = plate.wins[cv0 - v0 : cv1 - v0, cu0 - u0 : cu1 - u0]
    if not lost.any():
        return apple
    mask = apple.mask.copy()
    mask[cv0 - y0 : cv1 - y0, cu0 - x0 : cu1 - x0] &= ~lost
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    bbox = None
    if rows.size:
        bbox = (
            x0 + int(cols[0]),
            y0 + int(rows[0]),
            x0 + int(cols[-1]) + 1,
            y0 + int(rows[-1]) + 1,
        )
    return replace(apple, mask=mask, visible_px=int(np.count_nonzero(mask)), bbox=bbox)
