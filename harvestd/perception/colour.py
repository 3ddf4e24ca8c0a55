"""The default detector: red blobs that are round enough to be apples.

Per pixel, redness ``(R - G) / (R + G + 8)`` and a signed hue (ripe skin is red to pink;
foliage, bark and autumn leaves are greener or more orange); blobs grow by hysteresis from
strongly red seeds over moderately red pixels, an opening strips twigs and thin edges, holes
(highlights, stems) are filled, touching apples are split between the peaks of the distance
transform where the blob narrows, and each piece is scored from its colour and its
roundness. Sizes scale with the image's short side.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from scipy import ndimage

from harvestd.config.perception import ColourDetectorConfig
from harvestd.perception.detection import BoolArray, Detection, Detector

F32 = npt.NDArray[np.float32]

# Two lobes are two apples when the cut between them is shorter than this many radii of the
# smaller lobe (touching discs at 1.6 radii apart meet along a chord of 1.2 radii).
_NECK = 1.3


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
    r = rgb[..., 0].astype(np.float32)
    g = rgb[..., 1].astype(np.float32)
    b = rgb[..., 2].astype(np.float32)
    chroma = r - np.minimum(g, b)
    reddest = (r >= g) & (r >= b) & (chroma > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        out: F32 = np.where(reddest, np.float32(60.0) * (g - b) / chroma, np.float32(180.0))
    return out


def apple_mask(rgb: npt.NDArray[np.uint8], config: ColourDetectorConfig) -> tuple[BoolArray, F32]:
    """Pixels that belong to red blobs (holes filled), and the smoothed redness map."""
    short = min(rgb.shape[0], rgb.shape[1])
    red = redness(rgb)
    hue = hue_deg(rgb)
    sigma = config.smooth_frac * short
    if sigma >= 0.3:
        red = ndimage.gaussian_filter(red, sigma, truncate=2.5)
        hue = ndimage.gaussian_filter(hue, sigma, truncate=2.5)
    top = np.maximum(np.maximum(rgb[..., 0], rgb[..., 1]), rgb[..., 2])
    bright = top >= config.min_brightness
    grow = (red > config.grow_redness) & bright
    grow &= (hue >= config.hue_min_deg) & (hue <= config.grow_hue_max_deg)
    seed = (red > config.seed_redness) & (hue >= config.hue_min_deg)
    seed &= hue <= config.seed_hue_max_deg
    radius = round(config.open_frac * short)
    if radius >= 1:
        # A square opening (separable, so fast): strips twigs and edges thinner than it.
        size = 2 * radius + 1
        grow = ndimage.maximum_filter(ndimage.minimum_filter(grow, size=size), size=size)
    labels, count = ndimage.label(grow)
    if count == 0:
        return grow, red
    seeded = np.zeros(count + 1, dtype=np.bool_)
    seeded[labels[seed & grow]] = True
    seeded[0] = False
    return _fill_holes(seeded[labels]), red


def _fill_holes(mask: BoolArray) -> BoolArray:
    """``mask`` with every background region that does not touch the border filled in."""
    outside, _count = ndimage.label(~mask)
    edge = np.concatenate([outside[0], outside[-1], outside[:, 0], outside[:, -1]])
    open_to_border = np.zeros(int(outside.max()) + 1, dtype=np.bool_)
    open_to_border[edge] = True
    filled: BoolArray = mask | ~open_to_border[outside]
    return filled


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
    column) in the blob's box. Each apple is a peak of the distance transform (the centre of
    the largest disc that fits). A blob whose largest disc is narrower than a quarter of the
    smallest apple (a twig, a red leaf edge) yields nothing."""
    edt = ndimage.distance_transform_edt(np.pad(blob, 1))[1:-1, 1:-1]
    peak = float(edt.max())
    if peak < min_side / 8.0:
        return []
    size = 2 * max(round(0.6 * peak), 1) + 1
    peaks = (edt == ndimage.maximum_filter(edt, size=size)) & (
        edt >= max(split_ratio * peak, min_side / 8.0)
    )
    markers, count = ndimage.label(peaks)
    if count < 2:
        return [(blob, (0, 0))]
    # Each pixel goes to the disc it lies deepest in (the power diagram of the discs: for two
    # touching apples the cut runs through the points where their outlines cross).
    centres = np.array(ndimage.center_of_mass(peaks, markers, range(1, count + 1)))
    radii = np.array(ndimage.maximum(edt, markers, range(1, count + 1)), dtype=np.float64)
    rows, cols = np.nonzero(blob)
    power = (
        (rows[:, None] - centres[None, :, 0]) ** 2
        + (cols[:, None] - centres[None, :, 1]) ** 2
        - radii[None, :] ** 2
    )
    owner = np.argmin(power, axis=1)
    # Keep a cut only where the blob narrows: two apples touch along a short chord, while the
    # lobes of one partly hidden apple meet across a long one.
    own = np.full(blob.shape, -1, dtype=np.int64)
    own[rows, cols] = owner
    group = list(range(count))
    for a_side, b_side in ((own[:, :-1], own[:, 1:]), (own[:-1, :], own[1:, :])):
        pair = (a_side >= 0) & (b_side >= 0) & (a_side != b_side)
        ka, kb = a_side[pair], b_side[pair]
        lo, hi = np.minimum(ka, kb), np.maximum(ka, kb)
        keys, cuts = np.unique(lo * count + hi, return_counts=True)
        for key, cut in zip(keys.tolist(), cuts.tolist(), strict=True):
            k, m = divmod(key, count)
            if cut >= _NECK * min(radii[k], radii[m]):
                _join(group, k, m)
    roots = np.array([_root(group, k) for k in range(count)])
    owner = roots[owner]
    pieces = []
    for k in np.unique(owner).tolist():
        mine = owner == k
        r, c = rows[mine], cols[mine]
        r0, c0 = int(r.min()), int(c.min())
        part = np.zeros((int(r.max()) - r0 + 1, int(c.max()) - c0 + 1), dtype=np.bool_)
        part[r - r0, c - c0] = True
        pieces.append((part, (r0, c0)))
    return pieces


def _root(group: list[int], k: int) -> int:
    while group[k] != k:
        group[k] = group[group[k]]
        k = group[k]
    return k


def _join(group: list[int], a: int, b: int) -> None:
    ra, rb = _root(group, a), _root(group, b)
    if ra != rb:
        group[max(ra, rb)] = min(ra, rb)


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
