"""Scoring detections against labelled ones: IoU, one-to-one matching, YOLO label files, and
which labelled mask a detection's pixels lie on."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from harvestd.perception.detection import BoolArray, Detection

Box = tuple[float, float, float, float]


def yolo_boxes(text: str, width_px: int, height_px: int) -> list[Box]:
    """The boxes of a YOLO label file (``class cx cy w h`` a line, normalised to 0..1) as
    pixel boxes (x0, y0, x1, y1)."""
    boxes = []
    for line in text.splitlines():
        if not line.strip():
            continue
        _cls, cx, cy, w, h = (float(v) for v in line.split())
        boxes.append(
            (
                (cx - w / 2) * width_px,
                (cy - h / 2) * height_px,
                (cx + w / 2) * width_px,
                (cy + h / 2) * height_px,
            )
        )
    return boxes


def iou(a: Box, b: Box) -> float:
    """Intersection over union of two (x0, y0, x1, y1) boxes."""
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def match(
    predicted: list[Box],
    truth: list[Box],
    threshold: float = 0.5,
) -> list[tuple[int, int]]:
    """Greedy one-to-one matching, predictions in the given order (best first): pairs
    (prediction index, truth index) with IoU >= ``threshold``."""
    taken: set[int] = set()
    pairs = []
    for i, p in enumerate(predicted):
        best, best_j = threshold, -1
        for j, t in enumerate(truth):
            if j in taken:
                continue
            overlap = iou(p, t)
            if overlap >= best:
                best, best_j = overlap, j
        if best_j >= 0:
            taken.add(best_j)
            pairs.append((i, best_j))
    return pairs


def mask_owner(
    detection: Detection, masks: Sequence[tuple[tuple[int, int], BoolArray]]
) -> int | None:
    """The index of the mask, each given as ((column, row) of its top-left pixel, mask), that
    holds most of the detection's pixels, if it holds at least half of them."""
    if detection.mask is None:
        raise ValueError("mask_owner needs a detection with a mask")
    best, most = None, 0
    for index, ((x0, y0), mask) in enumerate(masks):
        # The overlap of the two boxes, in image pixels.
        u0, v0 = max(x0, detection.x0), max(y0, detection.y0)
        u1 = min(x0 + mask.shape[1], detection.x1)
        v1 = min(y0 + mask.shape[0], detection.y1)
        if u0 >= u1 or v0 >= v1:
            continue
        mine = mask[v0 - y0 : v1 - y0, u0 - x0 : u1 - x0]
        theirs = detection.mask[
            v0 - detection.y0 : v1 - detection.y0, u0 - detection.x0 : u1 - detection.x0
        ]
        overlap = int(np.count_nonzero(mine & theirs))
        if overlap > most:
            best, most = index, overlap
    return best if 2 * most >= np.count_nonzero(detection.mask) else None


def counted_matches(
    predicted: list[Box],
    truth: list[Box],
    min_side_px: float,
    threshold: float = 0.5,
    counted: list[bool] | None = None,
) -> tuple[list[bool | None], int]:
    """Each prediction (best first) as a hit (True), a false alarm (False) or not counted (None),
    for apples at least ``min_side_px`` on their short side (and, if given, ``counted``), and
    the number of such labelled apples. A prediction matching a smaller (or not counted)
    labelled apple, or a small prediction matching nothing, is not counted: the label set is
    incomplete below that size."""
    pairs = dict(match(predicted, truth, threshold))
    big = [min(t[2] - t[0], t[3] - t[1]) >= min_side_px for t in truth]
    if counted is not None:
        big = [b and c for b, c in zip(big, counted, strict=True)]
    out: list[bool | None] = []
    for i, p in enumerate(predicted):
        if i in pairs:
            out.append(True if big[pairs[i]] else None)
        else:
            out.append(False if min(p[2] - p[0], p[3] - p[1]) >= min_side_px else None)
    return out, sum(big)


def pr_curve(
    scored: list[tuple[float, bool]], n_truth: int
) -> tuple[list[float], list[float], list[float]]:
    """Precision, recall and the score threshold at every cut of ``scored`` (score, hit) pairs
    from all images, best score first."""
    ordered = sorted(scored, key=lambda s: -s[0])
    precision, recall, thresholds = [], [], []
    hits = 0
    for k, (score, hit) in enumerate(ordered, start=1):
        hits += hit
        precision.append(hits / k)
        recall.append(hits / n_truth if n_truth else 0.0)
        thresholds.append(score)
    return precision, recall, thresholds


def average_precision(precision: list[float], recall: list[float]) -> float:
    """The area under the precision-recall curve, precision made monotone (all-point, as in
    PASCAL VOC 2010+)."""
    if not precision:
        return 0.0
    p = np.concatenate([[0.0], np.asarray(precision), [0.0]])
    r = np.concatenate([[0.0], np.asarray(recall), [recall[-1]]])
    p = np.maximum.accumulate(p[::-1])[::-1]
    return float(np.sum((r[1:] - r[:-1]) * p[1:]))


def box_owner(
    detection: Detection, boxes: Sequence[tuple[int, int, int, int] | None], threshold: float = 0.5
) -> int | None:
    """The index of the box (None: nothing visible) overlapping the detection's box most, if
    their IoU is at least ``threshold``: the owner of a detection without a mask."""
    best, most = None, threshold
    for index, box in enumerate(boxes):
        if box is None:
            continue
        overlap = iou(detection.box(), box)
        if overlap >= most:
            best, most = index, overlap
    return best
