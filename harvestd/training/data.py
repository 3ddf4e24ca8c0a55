"""Training data for the learned detector, in numpy and Pillow (no torch here).

- Real tiles: AppleBBCH81 (640x640 JPEG, YOLO labels), decoded once into one uint8 array.
- Synthetic frames: the simulator's camera (harvestd.drivers.sim.render), labelled with the
  renderer's own truth boxes, so the simulated robot sees with the same detector.
- Samples: a square crop at a random scale around the inference scale, flipped, colour-jittered,
  sometimes a 2x2 mosaic of four such crops; and the CenterNet/TTFNet targets of a sample.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
from PIL import Image

from harvestd.perception.evaluate import yolo_boxes

U8 = npt.NDArray[np.uint8]
F32 = npt.NDArray[np.float32]

STRIDE = 4
# Synthetic apples count as labelled when at least this share of their silhouette shows.
SYNTH_MIN_VISIBLE = 0.25


@dataclass(frozen=True, slots=True)
class Images:
    """Images of one size and their boxes (x0, y0, x1, y1) in pixels, continuous coordinates."""

    pixels: U8  # (N, H, W, 3)
    boxes: list[F32]  # N arrays of shape (k, 4)
    names: list[str]


def read_split(root: Path, split: str, limit: int = 0) -> Images:
    """The tiles named in ``root/split`` (``train.txt`` or ``val.txt``)."""
    names = (root / split).read_text().split()
    if limit:
        names = names[:limit]
    first = np.asarray(Image.open(root / "images" / f"{names[0]}.jpg").convert("RGB"))
    pixels = np.empty((len(names), *first.shape), dtype=np.uint8)
    boxes = []
    for i, name in enumerate(names):
        rgb = np.asarray(Image.open(root / "images" / f"{name}.jpg").convert("RGB"))
        if rgb.shape != first.shape:
            raise ValueError(f"{name}: {rgb.shape}, expected {first.shape}")
        pixels[i] = rgb
        text = (root / "labels" / f"{name}.txt").read_text()
        found = yolo_boxes(text, rgb.shape[1], rgb.shape[0])
        boxes.append(np.asarray(found, dtype=np.float32).reshape(-1, 4))
    return Images(pixels, boxes, names)


def render_synthetic(count: int, seed: int) -> Images:
    """``count`` frames of the simulated camera on seeded scenes, with the renderer's truth boxes
    (apples at least ``SYNTH_MIN_VISIBLE`` visible). Scenes vary in apple count and foliage."""
    from harvestd.config import HarvestdConfig
    from harvestd.drivers.sim.render import Renderer
    from harvestd.drivers.sim.scene import generate_scene

    base = HarvestdConfig()
    rng = np.random.default_rng(seed)
    frames: U8 | None = None
    boxes = []
    names = []
    for i in range(count):
        scene_cfg = base.sim.scene.model_copy(update={"apples": int(rng.integers(3, 40))})
        render_cfg = base.camera.render.model_copy(
            update={
                "leaves_per_apple": int(rng.integers(1, 7)),
                "ambient": float(rng.uniform(0.25, 0.5)),
            }
        )
        camera = base.camera.model_copy(update={"render": render_cfg})
        scene_seed = int(rng.integers(1 << 31))
        scene = generate_scene(scene_cfg, np.random.default_rng(scene_seed))
        shot = Renderer(camera, np.random.default_rng(scene_seed)).render(scene)
        if frames is None:
            frames = np.empty((count, *shot.rgb.shape), dtype=np.uint8)
        frames[i] = shot.rgb
        kept = [
            t.bbox
            for t in shot.truth
            if t.bbox is not None and t.visible_fraction >= SYNTH_MIN_VISIBLE
        ]
        boxes.append(np.asarray(kept, dtype=np.float32).reshape(-1, 4))
        names.append(f"synthetic_{seed}_{i}")
    assert frames is not None
    return Images(frames, boxes, names)


def resize(rgb: U8, width: int, height: int) -> U8:
    return np.asarray(Image.fromarray(rgb).resize((width, height), Image.Resampling.BILINEAR))


def crop_scaled(
    rgb: U8,
    boxes: F32,
    x0: float,
    y0: float,
    scale: float,
    size: int,
) -> tuple[U8, F32]:
    """The ``size`` x ``size`` output whose pixel (0, 0) is source point (x0, y0) and which is
    the source scaled by ``scale``; outside the source is grey. Boxes follow; a box cut to less
    than 45 % of its area, or under 4 px a side, is dropped."""
    inv = 1.0 / scale
    out = np.asarray(
        Image.fromarray(rgb).transform(
            (size, size),
            Image.Transform.AFFINE,
            (inv, 0.0, x0, 0.0, inv, y0),
            resample=Image.Resampling.BILINEAR,
            fillcolor=(114, 114, 114),
        )
    )
    if len(boxes) == 0:
        return out, boxes
    b = (boxes - np.array([x0, y0, x0, y0], dtype=np.float32)) * np.float32(scale)
    clipped = np.clip(b, 0.0, float(size))
    area = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    kept_area = (clipped[:, 2] - clipped[:, 0]) * (clipped[:, 3] - clipped[:, 1])
    side = np.minimum(clipped[:, 2] - clipped[:, 0], clipped[:, 3] - clipped[:, 1])
    keep = (kept_area >= 0.45 * np.maximum(area, 1e-6)) & (side >= 4.0)
    return out, clipped[keep].astype(np.float32)


def colour_jitter(rgb: U8, rng: np.random.Generator) -> U8:
    """Brightness, contrast, saturation and a small hue turn (apples are told by colour)."""
    x = rgb.astype(np.float32)
    grey = x.mean(axis=2, keepdims=True)
    x = grey + (x - grey) * rng.uniform(0.6, 1.4)  # saturation
    x = (x - x.mean()) * rng.uniform(0.7, 1.3) + x.mean()  # contrast
    x = x * rng.uniform(0.65, 1.35)  # brightness
    x = x * rng.uniform(0.92, 1.08, size=3).astype(np.float32)  # white balance
    hue = rng.uniform(-0.12, 0.12)  # radians, about +-7 degrees
    if abs(hue) > 1e-3:
        # A rotation about the grey axis of RGB space.
        c, s = math.cos(hue), math.sin(hue)
        k = 1.0 / 3.0
        q = math.sqrt(k)
        m = np.array(
            [
                [c + (1 - c) * k, k * (1 - c) - q * s, k * (1 - c) + q * s],
                [k * (1 - c) + q * s, c + k * (1 - c), k * (1 - c) - q * s],
                [k * (1 - c) - q * s, k * (1 - c) + q * s, c + k * (1 - c)],
            ],
            dtype=np.float32,
        )
        x = x @ m.T
    out: U8 = np.clip(x, 0, 255).astype(np.uint8)
    return out


@dataclass(frozen=True, slots=True)
class Recipe:
    """How a training sample is cut from the images."""

    size: int = 320  # training crop side, pixels
    scale: float = 0.75  # the inference scale: model pixels per source pixel
    scale_jitter: float = 1.45  # the crop's scale is scale * [1/j, j], log-uniform
    mosaic: float = 0.3  # probability of a 2x2 mosaic
    flip: float = 0.5
    synthetic: float = 0.15  # share of samples from synthetic frames (when there are any)


def random_crop(
    images: Images, rng: np.random.Generator, recipe: Recipe, size: int
) -> tuple[U8, F32]:
    """One crop of a random image at a random scale and place, flipped and jittered."""
    i = int(rng.integers(len(images.pixels)))
    rgb, boxes = images.pixels[i], images.boxes[i]
    scale = recipe.scale * math.exp(rng.uniform(-1.0, 1.0) * math.log(recipe.scale_jitter))
    span = size / scale
    h, w = rgb.shape[:2]
    # Place the window anywhere that keeps at least half of it on the image.
    x0 = rng.uniform(-0.25 * span, max(w - 0.75 * span, -0.25 * span))
    y0 = rng.uniform(-0.25 * span, max(h - 0.75 * span, -0.25 * span))
    out, b = crop_scaled(rgb, boxes, x0, y0, scale, size)
    if rng.random() < recipe.flip:
        out = out[:, ::-1]
        b = b.copy()
        b[:, [0, 2]] = size - b[:, [2, 0]]
    return colour_jitter(np.ascontiguousarray(out), rng), b


def sample(
    real: Images, synthetic: Images | None, rng: np.random.Generator, recipe: Recipe
) -> tuple[U8, F32]:
    """One training sample (image, boxes)."""

    def source() -> Images:
        if synthetic is not None and rng.random() < recipe.synthetic:
            return synthetic
        return real

    if rng.random() >= recipe.mosaic:
        return random_crop(source(), rng, recipe, recipe.size)
    half = recipe.size // 2
    out = np.empty((recipe.size, recipe.size, 3), dtype=np.uint8)
    parts = []
    for k in range(4):
        oy, ox = (k // 2) * half, (k % 2) * half
        piece, b = random_crop(source(), rng, recipe, half)
        out[oy : oy + half, ox : ox + half] = piece
        parts.append(b + np.array([ox, oy, ox, oy], dtype=np.float32))
    return out, np.concatenate(parts).astype(np.float32)


def targets(boxes: F32, size: int, alpha: float = 0.54, beta: float = 0.54) -> tuple[F32, ...]:
    """TTFNet targets on the stride-4 grid of a ``size`` x ``size`` input: the heatmap (1, g, g),
    an elliptical Gaussian per box; the box (4, g, g) each position regresses; and the box
    loss's weight (g, g), a Gaussian over the ``beta`` centre region of each box summing to
    log(area) per box. Smaller boxes are drawn last so they win where boxes overlap."""
    g = size // STRIDE
    heat = np.zeros((1, g, g), dtype=np.float32)
    box_t = np.zeros((4, g, g), dtype=np.float32)
    weight = np.zeros((g, g), dtype=np.float32)
    if len(boxes) == 0:
        return heat, box_t, weight
    centres = (np.arange(g, dtype=np.float32) + 0.5) * STRIDE
    areas = (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])
    for k in np.argsort(-areas):
        x0, y0, x1, y1 = (float(v) for v in boxes[k])
        w, h = x1 - x0, y1 - y0
        if w <= 0 or h <= 0:
            continue
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        # Heatmap: the Gaussian peaks at 1 on the grid cell holding the centre.
        ci = min(g - 1, max(0, int(cx / STRIDE)))
        cj = min(g - 1, max(0, int(cy / STRIDE)))
        sx, sy = max(alpha * w / 6, 0.8), max(alpha * h / 6, 0.8)
        gx = np.exp(-((centres - centres[ci]) ** 2) / (2 * sx * sx))
        gy = np.exp(-((centres - centres[cj]) ** 2) / (2 * sy * sy))
        gauss = gy[:, None] * gx[None, :]
        np.maximum(heat[0], gauss, out=heat[0])
        # Box regression: the positions inside the beta centre region.
        bx, by = max(beta * w / 6, 0.8), max(beta * h / 6, 0.8)
        region = (np.abs(centres - cx) <= beta * w / 2 + STRIDE / 2)[None, :] & (
            np.abs(centres - cy) <= beta * h / 2 + STRIDE / 2
        )[:, None]
        region[cj, ci] = True
        wx = np.exp(-((centres - cx) ** 2) / (2 * bx * bx))
        wy = np.exp(-((centres - cy) ** 2) / (2 * by * by))
        wgt = (wy[:, None] * wx[None, :]) * region
        total = float(wgt.sum())
        if total <= 0:
            continue
        wgt = wgt / total * math.log(max(w * h, 2.0))
        sel = wgt > 0
        weight[sel] = wgt[sel]
        for c, v in enumerate((x0, y0, x1, y1)):
            box_t[c][sel] = v
    return heat, box_t, weight
