"""The default detector: red blobs that are round enough to be apples.

Per pixel, redness ``(R - G) / (R + G + 8)`` (ripe skin is well above foliage, bark and sky);
blobs grow by hysteresis from strongly red seeds over moderately red pixels, an opening strips
twigs and thin edges, holes (highlights, stems) are filled, touching apples are split at the
peaks of the distance transform (a watershed), and each piece is scored from its colour and
its roundness. Sizes scale with the image's short side.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from scipy import ndimage

from harvestd.config.perception import ColourDetectorConfig
from harvestd.perception.detection import BoolArray, Detection, Detector

F32 = npt.NDArray[np.float32]
Labels = npt.NDArray[np.int32]


class ColourDetector(Detector):
    """Colour and shape, no learning: works on any RGB image of red apples."""

    def __init__(self, config: ColourDetectorConfig | None = None, min_score: float = 0.3) -> None:
        self.config = config if config is not None else ColourDetectorConfig()
        self.min_score = min_score

    def detect(self, rgb: npt.NDArray[np.uint8]) -> list[Detection]:
        return detect_apples(rgb, self.config, self.min_score)


def redness(rgb: npt.NDArray[np.uint8]) -> F32:
    """(R - G) / (R + G + 8) per pixel, -1..1."""
    r = rgb[..., 0].astype(np.float32)
    g = rgb[..., 1].astype(np.float32)
    out: F32 = (r - g) / (r + g + np.float32(8.0))
    return out


def hue_deg(rgb: npt.NDArray[np.uint8]) -> F32:
    """Signed hue of pixels whose red is the largest channel, degrees: 0 is pure red, > 0
    towards orange and yellow, < 0 towards pink and magenta; 180 where red is not largest."""
    f = rgb.astype(np.float32)
    r, g, b = f[..., 0], f[..., 1], f[..., 2]
    chroma = r - np.minimum(g, b)
    out: F32 = np.full(r.shape, 180.0, dtype=np.float32)
    reddest = (r >= g) & (r >= b) & (chroma > 0)
    out[reddest] = 60.0 * (g[reddest] - b[reddest]) / chroma[reddest]
    return out


def apple_mask(rgb: npt.NDArray[np.uint8], config: ColourDetectorConfig) -> tuple[BoolArray, F32]:
    """Pixels that belong to red blobs, and the (smoothed) redness map."""
    short = min(rgb.shape[0], rgb.shape[1])
    red = redness(rgb)
    hue = hue_deg(rgb)
    sigma = config.smooth_frac * short
    if sigma >= 0.3:
        red = ndimage.gaussian_filter(red, sigma)
        hue = ndimage.gaussian_filter(hue, sigma)
    bright = rgb.max(axis=2) >= config.min_brightness
    grow = (red > config.grow_redness) & bright
    grow &= (hue >= config.hue_min_deg) & (hue <= config.grow_hue_max_deg)
    seed = (red > config.seed_redness) & (hue >= config.hue_min_deg)
    seed &= hue <= config.seed_hue_max_deg
    radius = round(config.open_frac * short)
    if radius >= 1:
        grow = ndimage.binary_opening(grow, structure=_disc(radius))
    labels, count = ndimage.label(grow)
    if count == 0:
        return grow, red
    seeded = np.zeros(count + 1, dtype=np.bool_)
    seeded[labels[seed & grow]] = True
    seeded[0] = False
    mask: BoolArray = ndimage.binary_fill_holes(seeded[labels])
    return mask, red


def detect_apples(
    rgb: npt.NDArray[np.uint8], config: ColourDetectorConfig, min_score: float = 0.3
) -> list[Detection]:
    """Apples in ``rgb`` (H, W, 3) uint8, best score first. A module-level function of plain
    data, so it can run in a worker process."""
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"expected an (H, W, 3) uint8 image, got {rgb.shape} {rgb.dtype}")
    short = min(rgb.shape[0], rgb.shape[1])
    min_side = max(config.min_size_frac * short, 3.0)
    max_side = config.max_size_frac * short
    mask, red = apple_mask(rgb, config)
    labels, _count = ndimage.label(mask)
    found: list[Detection] = []
    for index, window in enumerate(ndimage.find_objects(labels), start=1):
        if window is None:
            continue
        ys, xs = window
        if max(ys.stop - ys.start, xs.stop - xs.start) < min_side:
            continue
        blob = labels[window] == index
        for piece, (py, px) in _split(blob, config.split_ratio, min_side):
            detection = _score(piece, ys.start + py, xs.start + px, red, config, min_side, max_side)
            if detection is not None and detection.score >= min_score:
                found.append(detection)
    found.sort(key=lambda d: d.score, reverse=True)
    return found


def _split(
    blob: BoolArray, split_ratio: float, min_side: float
) -> list[tuple[BoolArray, tuple[int, int]]]:
    """The blob as one piece per apple, each cropped to its own box with its offset (row,
    column) in the blob's box."""
    edt = ndimage.distance_transform_edt(np.pad(blob, 1))[1:-1, 1:-1]
    peak = float(edt.max())
    if peak < min_side / 2.0:  # too small to hold two apples
        return [(blob, (0, 0))]
    size = 2 * max(round(0.6 * peak), 1) + 1
    peaks = (edt == ndimage.maximum_filter(edt, size=size)) & (edt >= split_ratio * peak)
    markers, count = ndimage.label(peaks)
    if count < 2:
        return [(blob, (0, 0))]
    depth = np.clip(peak - edt, 0, None) / peak * 1000.0
    basins = ndimage.watershed_ift(depth.astype(np.uint16), markers.astype(np.int32))
    pieces = []
    for label in range(1, count + 1):
        part = (basins == label) & blob
        rows = np.flatnonzero(part.any(axis=1))
        cols = np.flatnonzero(part.any(axis=0))
        if rows.size == 0:
            continue
        r0, r1, c0, c1 = int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1
        pieces.append((part[r0:r1, c0:c1], (r0, c0)))
    return pieces


def _score(
    piece: BoolArray,
    y0: int,
    x0: int,
    red: F32,
    config: ColourDetectorConfig,
    min_side: float,
    max_side: float,
) -> Detection | None:
    h, w = piece.shape
    if max(h, w) < min_side or max(h, w) > max_side:
        return None
    area = int(np.count_nonzero(piece))
    fill = area / float(h * w)
    aspect = min(h, w) / max(h, w)
    mean_red = float(red[y0 : y0 + h, x0 : x0 + w][piece].mean())
    colour = min(max((mean_red - config.grow_redness) / 0.3, 0.0), 1.0)
    roundness = min(max(1.0 - abs(fill - math.pi / 4.0) / 0.35, 0.0), 1.0)
    score = 0.45 * colour + 0.3 * roundness + 0.25 * aspect
    return Detection(x0, y0, x0 + w, y0 + h, round(score, 4), piece)


def _disc(radius: int) -> BoolArray:
    r = np.arange(-radius, radius + 1)
    out: BoolArray = (r[:, None] ** 2 + r[None, :] ** 2) <= radius * radius
    return out
