"""The static parts of a rendered tree section, made once per scene (where the canopy is, its
leaves and branches, the smooth noise that textures them) and the depth edges the camera loses
(pure numpy). Base frame, metres; image arrays (rows, columns)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy import ndimage

from harvestd.config.camera import RenderConfig
from harvestd.drivers.sim.scene import Scene

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]
Bool = npt.NDArray[np.bool_]

_EDGE_REL = 0.04  # a depth step larger than this fraction of the nearer depth is an edge


@dataclass(frozen=True, slots=True)
class Leaf:
    centre_m: F64  # base frame
    length_m: float
    width_ratio: float
    angle_rad: float  # of the midrib in the image
    tilt: float  # depth change along the midrib, per half-length
    shade: float
    colour: F64


LEAF_GREENS = np.array(
    [[70.0, 120.0, 40.0], [90.0, 140.0, 50.0], [60.0, 100.0, 35.0], [110.0, 150.0, 60.0]]
)


def canopy_box(scene: Scene) -> tuple[F64, F64]:
    """Where foliage goes: around the apples' rest positions (base frame, metres)."""
    if scene.apples:
        rest = np.array([a.rest_m for a in scene.apples])
        lo, hi = rest.min(axis=0), rest.max(axis=0)
    else:
        lo, hi = np.array([0.9, -0.3, -0.3]), np.array([1.3, 0.45, 0.4])
    return lo + np.array([-0.12, -0.3, -0.3]), hi + np.array([0.12, 0.3, 0.3])


def leaves(
    rng: np.random.Generator, scene: Scene, lo: F64, hi: F64, cfg: RenderConfig
) -> list[Leaf]:
    centres = [lo + (hi - lo) * rng.random(3) for _ in range(cfg.leaves)]
    for apple in scene.apples:
        for _ in range(cfg.leaves_per_apple):
            angle = rng.uniform(0.0, 2.0 * math.pi)
            reach = apple.radius_m * rng.uniform(1.1, 2.4)
            offset = np.array(
                [
                    rng.uniform(-1.6, 0.5) * apple.radius_m,
                    reach * math.cos(angle),
                    reach * math.sin(angle),
                ]
            )
            centres.append(apple.rest_m + offset)
    leaves = []
    for centre in centres:
        yellow = rng.random() < 0.08
        colour = np.array([150.0, 155.0, 60.0]) if yellow else LEAF_GREENS[rng.integers(4)]
        leaves.append(
            Leaf(
                centre_m=np.asarray(centre, dtype=np.float64),
                length_m=float(rng.uniform(cfg.leaf_length_min_m, cfg.leaf_length_max_m)),
                width_ratio=float(rng.uniform(0.2, 0.45)),
                angle_rad=float(rng.uniform(0.0, 2.0 * math.pi)),
                tilt=float(rng.uniform(-0.6, 0.6)),
                shade=float(rng.uniform(0.55, 1.15)),
                colour=colour * rng.uniform(0.9, 1.1, 3),
            )
        )
    return leaves


def branch_segments(
    rng: np.random.Generator, lo: F64, hi: F64, cfg: RenderConfig
) -> list[tuple[F64, F64, float, float, F64]]:
    """Capsules (p0, p1, r0, r1, colour) of a trunk behind the apples and limbs off it."""
    bark = np.array([105.0, 85.0, 62.0])
    segments: list[tuple[F64, F64, float, float, F64]] = []
    trunk_x = hi[0] + 0.05
    trunk_y = float(rng.uniform(lo[1] + 0.3, hi[1] - 0.3))
    if cfg.branches:
        foot = np.array([trunk_x, trunk_y, cfg.ground_z_m])
        top = np.array([trunk_x, trunk_y + rng.uniform(-0.1, 0.1), hi[2] + 0.4])
        segments.append((foot, top, 0.045, 0.03, bark))
    for _ in range(cfg.branches):
        z = float(rng.uniform(lo[2], hi[2]))
        side = 1.0 if rng.random() < 0.5 else -1.0
        point = np.array([trunk_x, trunk_y, z])
        radius = float(rng.uniform(0.012, 0.02))
        heading = np.array([rng.uniform(-0.5, 0.1), side, rng.uniform(-0.1, 0.35)])
        for _ in range(6):
            heading = heading + rng.normal(0.0, 0.15, 3)
            heading[2] -= 0.05  # droop
            step = heading / np.linalg.norm(heading) * rng.uniform(0.08, 0.14)
            nxt = point + step
            nxt[0] = min(nxt[0], trunk_x)
            segments.append((point, nxt, radius, radius * 0.85, bark * rng.uniform(0.85, 1.1)))
            point, radius = nxt, radius * 0.85
    return segments


def smooth_noise(rng: np.random.Generator, shape: tuple[int, int], scale_px: float) -> F64:
    """Unit-variance noise with features about ``scale_px`` wide."""
    h, w = shape
    small = rng.standard_normal((math.ceil(h / scale_px) + 2, math.ceil(w / scale_px) + 2))
    big = ndimage.zoom(small, scale_px, order=1)[:h, :w]
    out: F64 = (big - big.mean()) / (big.std() + 1e-9)
    return out


def edge_band(depth: F32, band_px: int) -> Bool:
    """Pixels within ``band_px`` of a depth discontinuity (0 counts as far)."""
    out = np.zeros(depth.shape, dtype=np.bool_)
    if band_px == 0:
        return out
    z = np.where(depth > 0.0, depth, np.float32(1e4))
    step_x = np.abs(np.diff(z, axis=1)) > _EDGE_REL * np.minimum(z[:, 1:], z[:, :-1])
    step_y = np.abs(np.diff(z, axis=0)) > _EDGE_REL * np.minimum(z[1:, :], z[:-1, :])
    out[:, 1:] |= step_x
    out[:, :-1] |= step_x
    out[1:, :] |= step_y
    out[:-1, :] |= step_y
    if band_px > 1:
        out = ndimage.binary_dilation(out, iterations=band_px - 1)
    return out
