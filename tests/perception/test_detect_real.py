"""The colour detector on real orchard images (AppleBBCH81 val.txt tiles, in ../shared)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

from harvestd.config import HarvestdConfig
from harvestd.perception.evaluate import match, yolo_boxes
from harvestd.perception.pipeline import make_detector
from tests.perception.conftest import val_tiles


def test_colour_finds_many_labelled_apples_on_real_images(
    real_images: Path, config: HarvestdConfig
) -> None:
    files = val_tiles(real_images)[::6]  # 32 of the 188 tiles
    detector = make_detector(config.perception)
    labelled = found_loose = found_strict = wide = wide_right = 0
    for path in files:
        rgb = np.asarray(Image.open(path).convert("RGB"))
        truth = yolo_boxes(
            (real_images / "labels" / f"{path.stem}.txt").read_text(), rgb.shape[1], rgb.shape[0]
        )
        boxes = [d.box() for d in detector.detect(rgb)]
        labelled += len(truth)
        found_loose += len(match(boxes, truth, 0.3))
        strict = match(boxes, truth, 0.5)
        found_strict += len(strict)
        is_wide = [b[2] - b[0] >= 30 for b in boxes]
        wide += sum(is_wide)
        wide_right += sum(1 for i, _ in strict if is_wide[i])
    assert labelled > 200
    # Measured on these 32 tiles: 60% of apples found (IoU >= 0.3), 44% with a box of IoU >= 0.5,
    # and 56% of the boxes at least 30 px wide are labelled apples (the rows behind are not).
    assert found_loose / labelled >= 0.55
    assert found_strict / labelled >= 0.38
    assert wide_right / wide >= 0.48


def test_yolo_labels_become_pixel_boxes() -> None:
    boxes = yolo_boxes("0 0.5 0.25 0.2 0.1\n\n0 0.1 0.1 0.2 0.2\n", 640, 640)
    assert boxes == [(256.0, 128.0, 384.0, 192.0), (0.0, 0.0, 128.0, 128.0)]
