"""The end-effector's marker plate in the synthetic picture: an overlay on the cached scene.

The plate is a flat square: the ArUco pattern (``cv2.aruco.generateImageMarker``: its black
outer square has side ``marker.size_m``) inside a white border ``marker.border_m`` wide on every
side. It moves with the arm, so it is not part of the cached static picture: each
frame it is ray-traced (``SUPERSAMPLE`` x ``SUPERSAMPLE`` rays a pixel, for anti-aliased edges)
inside its own pixel box into copies of the clean colour, depth and hole layers. The z-buffer
decides per pixel: a leaf in front of the plate hides it, the plate hides what is behind it.
It is lit like the rest of the scene (Lambert from the sun, ambient), gets the fixed grain and
a per-frame colour noise (``render.marker_noise_std``), and its depth edges get the camera's
band of holes; the depth noise is the frame's, added after (``render.Renderer``).

Frames: the plate's pose is the marker frame (origin at the plate's centre, x to the pattern's
right, y up it, z out of its face: OpenCV's marker frame) in the camera's optical frame (x
right, y down, z forward), metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from harvestd.config.marker import MarkerConfig
from harvestd.drivers.interfaces import Intrinsics

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]
U8 = npt.NDArray[np.uint8]
Bool = npt.NDArray[np.bool_]

SUPERSAMPLE = 3  # rays per pixel along each axis
_WHITE = 225.0  # the plate's white and black under full light, 0-255
_BLACK = 22.0
_BACK = 120.0  # the plate's unprinted back


def marker_pattern(marker: MarkerConfig) -> U8:
    """The marker's cells, (n, n) uint8, 0 black and 255 white, one pixel a cell, its black
    border included; row 0 is the pattern's top (marker +y), column 0 its left (marker -x)."""
    dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, marker.dictionary))
    cells = int(dictionary.markerSize) + 2
    out: U8 = np.asarray(cv2.aruco.generateImageMarker(dictionary, marker.id, cells), np.uint8)
    return out


@dataclass(frozen=True, slots=True)
class PlateView:
    """Where the plate is drawn: its pixel box (u0, v0, u1, v1), exclusive ends, and the pixels
    of the box it won (the nearest surface, with at least half of it covered)."""

    box: tuple[int, int, int, int]
    wins: Bool


def plate_corners(pose_cam: F64, half_m: float) -> F64:
    """The four corners (4, 3), optical frame, of a square of half-side ``half_m`` centred on
    the marker frame ``pose_cam`` (4, 4), in OpenCV's order: top-left, top-right,
    bottom-right, bottom-left as the pattern reads."""
    c, ex, ey = pose_cam[:3, 3], pose_cam[:3, 0], pose_cam[:3, 1]
    signs = ((-1.0, 1.0), (1.0, 1.0), (1.0, -1.0), (-1.0, -1.0))
    return np.array([c + half_m * (sx * ex + sy * ey) for sx, sy in signs])


def draw_plate(
    pose_cam: F64,
    size_m: float,
    border_m: float,
    pattern: U8,
    intrinsics: Intrinsics,
    rgb: U8,
    depth: F32,
    light: tuple[float, F64],
    grain: F32,
    noise: np.random.Generator,
    noise_std: float,
) -> PlateView | None:
    """Draw the plate (its black square ``size_m`` wide in a border ``border_m`` wide) at
    ``pose_cam`` into ``rgb`` and ``depth`` (written in place); ``light``
    is (ambient, unit vector toward the sun in the optical frame). None if no part of it is in
    front of the camera and inside the picture."""
    half = size_m / 2.0 + border_m
    corners = plate_corners(pose_cam, half)
    if float(corners[:, 2].min()) < 0.05:
        return None  # at or behind the camera's plane
    k = intrinsics
    u = k.fx_px * corners[:, 0] / corners[:, 2] + k.cx_px
    v = k.fy_px * corners[:, 1] / corners[:, 2] + k.cy_px
    u0, u1 = max(math.floor(u.min()) - 1, 0), min(math.ceil(u.max()) + 2, k.width_px)
    v0, v1 = max(math.floor(v.min()) - 1, 0), min(math.ceil(v.max()) + 2, k.height_px)
    if u0 >= u1 or v0 >= v1:
        return None
    c, ex, ey, n = pose_cam[:3, 3], pose_cam[:3, 0], pose_cam[:3, 1], pose_cam[:3, 2]
    front = float(n @ c) < 0.0  # the camera is on the printed side
    s = SUPERSAMPLE
    offsets = (np.arange(s) + 0.5) / s - 0.5
    # Sample rays (rows, s, cols, s): pixel centres are at integer (u, v).
    su = (np.arange(u0, u1)[:, None] + offsets[None, :]).reshape(-1)
    sv = (np.arange(v0, v1)[:, None] + offsets[None, :]).reshape(-1)
    xs = (su - k.cx_px) / k.fx_px
    ys = (sv - k.cy_px) / k.fy_px
    denom = n[0] * xs[None, :] + n[1] * ys[:, None] + n[2]  # n . (x, y, 1)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = float(n @ c) / denom  # optical z of the plane along each ray
    px = t * xs[None, :] - c[0]
    py = t * ys[:, None] - c[1]
    pz = t - c[2]
    a = px * ex[0] + py * ex[1] + pz * ex[2]  # along the pattern's x
    b = px * ey[0] + py * ey[1] + pz * ey[2]  # up the pattern
    inside = np.isfinite(t) & (t > 0.0) & (np.abs(a) < half) & (np.abs(b) < half)
    if front:
        cells = pattern.shape[0]
        col = np.clip(np.floor((a / size_m + 0.5) * cells), -1, cells).astype(np.intp)
        row = np.clip(np.floor((0.5 - b / size_m) * cells), -1, cells).astype(np.intp)
        printed = (col >= 0) & (col < cells) & (row >= 0) & (row < cells)
        albedo = np.where(
            printed,
            pattern[np.clip(row, 0, cells - 1), np.clip(col, 0, cells - 1)] / 255.0,
            1.0,
        )
        tone = _BLACK + (_WHITE - _BLACK) * albedo
    else:
        tone = np.full(inside.shape, _BACK)
    h, w = v1 - v0, u1 - u0
    covered = inside.reshape(h, s, w, s)
    cover = covered.mean(axis=(1, 3))
    count = np.maximum(covered.sum(axis=(1, 3)), 1)
    mean_tone = np.where(covered, tone.reshape(h, s, w, s), 0.0).sum(axis=(1, 3)) / count
    mean_z = np.where(covered, t.reshape(h, s, w, s), 0.0).sum(axis=(1, 3)) / count
    zbuf = depth[v0:v1, u0:u1]
    nearer = (cover > 0.0) & ((mean_z < zbuf) | (zbuf == 0.0))
    ambient, sun = light
    lambert = max(float(n @ sun) if front else float(-n @ sun), 0.0)
    lit = ambient + (1.0 - ambient) * lambert
    grey = mean_tone * lit * (1.0 + 0.03 * grain[v0:v1, u0:u1])
    grey = grey + noise_std * noise.standard_normal(grey.shape)
    old = rgb[v0:v1, u0:u1].astype(np.float64)
    blend = cover[..., None] * grey[..., None] + (1.0 - cover[..., None]) * old
    patch = np.clip(blend, 0.0, 255.0).astype(np.uint8)
    rgb[v0:v1, u0:u1][nearer] = patch[nearer]
    wins = nearer & (cover >= 0.5)
    zbuf[wins] = mean_z[wins].astype(np.float32)
    return PlateView((u0, v0, u1, v1), wins)
