"""The default apple detector on real orchard images: precision and recall at IoU 0.5, and the
time per frame.

Data: ``../shared/data/applebbch81-val`` (184 tiles of 640x640, YOLO labels; only apples on the
near tree are boxed, so precision is also given for boxes at least 30 px wide, where unlabelled
apples of the rows behind are rare). The detector's thresholds were tuned on this split, so the
figures are validation figures, not a held-out test.

Usage: .venv/bin/python bench/detect_real.py [--data DIR] [--config F] [--limit N]
Writes bench/results/detect_real.json.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from _common import save, table
from PIL import Image

from harvestd.config import load_config
from harvestd.perception.detection import Detection
from harvestd.perception.evaluate import Box, match, yolo_boxes
from harvestd.perception.pipeline import make_detector

REPO = Path(__file__).resolve().parents[1]
DATA = REPO.parent / "shared" / "data" / "applebbch81-val"
MIN_WIDTH_PX = 30.0


def quantile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, max(math.ceil(q * len(ordered)) - 1, 0))]


def evaluate(images: list[Path], detect: Any) -> dict[str, Any]:
    """Counts and latencies of ``detect(rgb) -> list[Detection]`` over ``images``."""
    n_truth = n_truth_wide = n_pred = n_pred_wide = hits = hits_wide_pred = hits_wide_truth = 0
    hits_loose = 0
    latencies_ms: list[float] = []
    for image in images:
        rgb = np.asarray(Image.open(image).convert("RGB"))
        labels = image.parent.parent / "labels" / (image.stem + ".txt")
        truth = yolo_boxes(labels.read_text(), rgb.shape[1], rgb.shape[0])
        start = time.perf_counter()
        found: list[Detection] = detect(rgb)
        latencies_ms.append((time.perf_counter() - start) * 1000.0)
        boxes: list[Box] = [(d.x0, d.y0, d.x1, d.y1) for d in found]
        pairs = match(boxes, truth, 0.5)
        hits_loose += len(match(boxes, truth, 0.3))
        wide_pred = [b[2] - b[0] >= MIN_WIDTH_PX for b in boxes]
        wide_truth = [t[2] - t[0] >= MIN_WIDTH_PX for t in truth]
        n_truth += len(truth)
        n_truth_wide += sum(wide_truth)
        n_pred += len(boxes)
        n_pred_wide += sum(wide_pred)
        hits += len(pairs)
        hits_wide_pred += sum(1 for i, _ in pairs if wide_pred[i])
        hits_wide_truth += sum(1 for _, j in pairs if wide_truth[j])
    precision = hits / n_pred if n_pred else 0.0
    recall = hits / n_truth if n_truth else 0.0
    return {
        "images": len(images),
        "labelled_apples": n_truth,
        "detections": n_pred,
        "matched": hits,
        "precision": precision,
        "recall": recall,
        "f1": 2 * precision * recall / (precision + recall) if precision + recall else 0.0,
        "precision_ge30px": hits_wide_pred / n_pred_wide if n_pred_wide else 0.0,
        "recall_iou03": hits_loose / n_truth if n_truth else 0.0,
        "recall_ge30px": hits_wide_truth / n_truth_wide if n_truth_wide else 0.0,
        "latency_ms": {
            "median": statistics.median(latencies_ms),
            "p95": quantile(latencies_ms, 0.95),
            "max": max(latencies_ms),
        },
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=DATA)
    parser.add_argument("--config", help="YAML configuration (default: built-in)")
    parser.add_argument("--limit", type=int, default=0, help="only the first N images")
    args = parser.parse_args(argv)
    images = sorted((args.data / "images").glob("*.jpg"))
    if not images:
        print(f"no images under {args.data / 'images'}", file=sys.stderr)
        return 2
    if args.limit:
        images = images[: args.limit]
    config = load_config(args.config)
    result = evaluate(images, make_detector(config.perception).detect)
    result["detector"] = config.perception.detector

    lat = result["latency_ms"]
    rows = [
        ("images", f"{result['images']}"),
        ("labelled apples", f"{result['labelled_apples']}"),
        ("detections", f"{result['detections']}"),
        ("precision @IoU0.5", f"{result['precision']:.3f}"),
        ("precision, boxes >= 30 px", f"{result['precision_ge30px']:.3f}"),
        ("recall @IoU0.5", f"{result['recall']:.3f}"),
        ("recall, apples >= 30 px", f"{result['recall_ge30px']:.3f}"),
        ("recall @IoU0.3", f"{result['recall_iou03']:.3f}"),
        ("F1", f"{result['f1']:.3f}"),
        ("latency median / p95 ms", f"{lat['median']:.1f} / {lat['p95']:.1f}"),
    ]
    print(table(["detect_real", "value"], [list(row) for row in rows]))
    print(f"wrote {save('detect_real', result)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
