"""The colour and the learned apple detectors side by side, on real orchard tiles and on the
simulator's frames: recall, precision and F1 at IoU 0.5 at each detector's shipped threshold,
AP50, a precision-recall plot, and the latency per 640x640 tile and per 1280x720 frame.

Real: ``val.txt`` of ``../shared/data/applebbch81`` (188 tiles of 16 photos; no photo of it is in
``train.txt``, which the learned detector was trained on). Only apples on the near tree are
boxed, so the figures count apples at least 30 px on their short side (about 88 % of the boxes):
a detection matching a smaller box, or a small detection matching nothing, is not counted.
Simulated: frames of the synthetic camera on seeds 300 on (the learned detector's synthetic
training frames come from another seed stream), scored against the renderer's truth (apples at
least a quarter visible count; a detection of a more hidden one is not counted).

Latency: the whole ``detect`` call (scaling, network, peaks and NMS for the learned one), ONNX
Runtime on ``--threads`` threads, p50 and p95.

Usage: .venv/bin/python bench/detect_real.py [--data DIR] [--split val.txt] [--config F]
       [--frames 20] [--threads 2] [--limit N]
Writes bench/results/detect_real.json and bench/results/detect_real_pr.png.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from _common import RESULTS, save, table
from PIL import Image

from harvestd.config import load_config
from harvestd.config.model import HarvestdConfig
from harvestd.drivers.sim.render import Renderer
from harvestd.drivers.sim.scene import generate_scene
from harvestd.perception.colour import ColourDetector
from harvestd.perception.detection import Detection
from harvestd.perception.evaluate import (
    Box,
    average_precision,
    counted_matches,
    pr_curve,
    yolo_boxes,
)
from harvestd.perception.learned import LearnedDetector, shipped_model

REPO = Path(__file__).resolve().parents[1]
DATA = REPO.parent / "shared" / "data" / "applebbch81"
MIN_SIDE_PX = 30.0
SIM_MIN_VISIBLE = 0.25
SIM_SEED = 300

Scored = Callable[[np.ndarray, float], list[Detection]]


def quantile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, max(math.ceil(q * len(ordered)) - 1, 0))]


def latency(values: list[float]) -> dict[str, float]:
    return {"p50": statistics.median(values), "p95": quantile(values, 0.95), "max": max(values)}


def score(
    samples: list[tuple[np.ndarray, list[Box], list[bool]]],
    scored: Scored,
    threshold: float,
    floor: float,
    min_side_px: float,
) -> dict[str, Any]:
    """Figures of one detector over ``samples`` (image, truth boxes, counted flags): at its
    ``threshold``, and the PR curve down to ``floor``."""
    pairs: list[tuple[float, bool]] = []
    n_truth = 0
    for rgb, truth, counted in samples:
        found = scored(rgb, floor)
        boxes: list[Box] = [(d.x0, d.y0, d.x1, d.y1) for d in found]
        flags, n = counted_matches(boxes, truth, min_side_px, 0.5, counted)
        n_truth += n
        pairs += [(d.score, f) for d, f in zip(found, flags, strict=True) if f is not None]
    precision, recall, thresholds = pr_curve(pairs, n_truth)
    k = sum(1 for t in thresholds if t >= threshold)
    p = precision[k - 1] if k else 0.0
    r = recall[k - 1] if k else 0.0
    return {
        "apples": n_truth,
        "threshold": threshold,
        "precision": p,
        "recall": r,
        "f1": 2 * p * r / (p + r) if p + r else 0.0,
        "ap50": average_precision(precision, recall),
        "curve": {"precision": precision, "recall": recall, "threshold": thresholds},
    }


def timed(detect: Callable[[np.ndarray], list[Detection]], images: list[np.ndarray]) -> list[float]:
    detect(images[0])  # warm-up
    out = []
    for rgb in images:
        start = time.perf_counter()
        detect(rgb)
        out.append(1000.0 * (time.perf_counter() - start))
    return out


def real_samples(
    data: Path, split: str, limit: int
) -> list[tuple[np.ndarray, list[Box], list[bool]]]:
    names = (data / split).read_text().split()
    if limit:
        names = names[:limit]
    out = []
    for name in names:
        rgb = np.asarray(Image.open(data / "images" / f"{name}.jpg").convert("RGB"))
        truth = yolo_boxes(
            (data / "labels" / f"{name}.txt").read_text(), rgb.shape[1], rgb.shape[0]
        )
        out.append((rgb, truth, [True] * len(truth)))
    return out


def sim_samples(
    config: HarvestdConfig, frames: int
) -> list[tuple[np.ndarray, list[Box], list[bool]]]:
    out = []
    for seed in range(SIM_SEED, SIM_SEED + frames):
        scene = generate_scene(config.sim.scene, np.random.default_rng(seed))
        shot = Renderer(config.camera, np.random.default_rng(seed)).render(scene)
        seen = [t for t in shot.truth if t.bbox is not None]
        truth: list[Box] = [tuple(float(v) for v in t.bbox) for t in seen]  # type: ignore[misc, union-attr]
        out.append((shot.rgb, truth, [t.visible_fraction >= SIM_MIN_VISIBLE for t in seen]))
    return out


def plot(results: dict[str, Any], path: Path) -> Path | None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5))
    for ax, domain, title in (
        (axes[0], "real", "real tiles (val.txt), apples >= 30 px"),
        (axes[1], "sim", "simulated frames"),
    ):
        for name, style in (("colour", "tab:red"), ("learned", "tab:blue")):
            r = results[domain][name]
            ax.plot(
                r["curve"]["recall"],
                r["curve"]["precision"],
                color=style,
                label=f"{name}: AP50 {r['ap50']:.3f}",
            )
            ax.plot([r["recall"]], [r["precision"]], "o", color=style)
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1.02)
        ax.set_xlabel("recall (IoU 0.5)")
        ax.set_ylabel("precision")
        ax.set_title(title)
        ax.grid(alpha=0.3)
        ax.legend(loc="lower left")
    fig.suptitle("Apple detectors: dots at the shipped thresholds")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=DATA)
    parser.add_argument("--split", default="val.txt")
    parser.add_argument("--config", help="YAML configuration (default: built-in)")
    parser.add_argument("--frames", type=int, default=20, help="simulated 1280x720 frames")
    parser.add_argument("--threads", type=int, default=2, help="ONNX Runtime threads")
    parser.add_argument("--limit", type=int, default=0, help="only the first N tiles")
    args = parser.parse_args(argv)
    if not (args.data / args.split).is_file():
        print(f"no split file {args.data / args.split}", file=sys.stderr)
        return 2
    config = load_config(args.config)
    perception = config.perception
    learned_cfg = perception.learned
    model = Path(learned_cfg.model_path) if learned_cfg.model_path else shipped_model()
    learned = LearnedDetector(
        model,
        learned_cfg.input_scale,
        learned_cfg.score_threshold,
        learned_cfg.nms_iou,
        args.threads,
        learned_cfg.nms_contained,
    )
    colour = ColourDetector(perception.colour, perception.min_score)
    detectors: dict[str, tuple[Scored, Callable[[np.ndarray], list[Detection]], float]] = {
        "colour": (
            lambda rgb, floor: ColourDetector(perception.colour, floor).detect(rgb),
            colour.detect,
            perception.min_score,
        ),
        "learned": (learned.scored, learned.detect, learned_cfg.score_threshold),
    }
    real = real_samples(args.data, args.split, args.limit)
    sim = sim_samples(config, args.frames)
    results: dict[str, Any] = {"real": {}, "sim": {}, "latency_ms": {}}
    for name, (scored, detect, threshold) in detectors.items():
        results["real"][name] = score(real, scored, threshold, 0.05, MIN_SIDE_PX)
        results["sim"][name] = score(sim, scored, threshold, 0.05, 0.0)
        results["latency_ms"][name] = {
            "tile_640x640": latency(timed(detect, [s[0] for s in real])),
            "frame_1280x720": latency(timed(detect, [s[0] for s in sim])),
        }
    results["model"] = {"path": str(model), "bytes": model.stat().st_size}
    results["setting"] = {
        "split": args.split,
        "tiles": len(real),
        "frames": len(sim),
        "threads": args.threads,
        "input_scale": learned_cfg.input_scale,
        "nms_iou": learned_cfg.nms_iou,
        "min_side_px": MIN_SIDE_PX,
    }
    rows = []
    for name in detectors:
        re, si, la = results["real"][name], results["sim"][name], results["latency_ms"][name]
        rows.append(
            [
                name,
                f"{re['threshold']:.2f}",
                f"{re['recall']:.3f}",
                f"{re['precision']:.3f}",
                f"{re['f1']:.3f}",
                f"{re['ap50']:.3f}",
                f"{si['recall']:.3f} / {si['precision']:.3f}",
                f"{la['tile_640x640']['p50']:.1f} / {la['tile_640x640']['p95']:.1f}",
                f"{la['frame_1280x720']['p50']:.1f} / {la['frame_1280x720']['p95']:.1f}",
            ]
        )
    print(
        table(
            [
                "detector",
                "thr",
                "recall",
                "precision",
                "F1",
                "AP50",
                "sim R / P",
                "tile ms p50/p95",
                "frame ms p50/p95",
            ],
            rows,
        )
    )
    print(
        f"real: {len(real)} tiles of {args.split}, apples >= {MIN_SIDE_PX:.0f} px; "
        f"sim: {len(sim)} frames; model {results['model']['bytes'] / 1e6:.2f} MB"
    )
    RESULTS.mkdir(exist_ok=True)
    png = plot(results, RESULTS / "detect_real_pr.png")
    if png is not None:
        print(f"wrote {png}")
    print(f"wrote {save('detect_real', results)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
