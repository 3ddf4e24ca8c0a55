"""``harvestd detect``: boxes for image files, JSON, and clear errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from harvestd.cli import main
from harvestd.config import HarvestdConfig
from harvestd.perception.evaluate import iou, yolo_boxes
from harvestd.perception.pipeline import make_detector


def _tile(real_images: Path) -> Path:
    return sorted((real_images / "images").glob("*.jpg"))[0]


def test_detect_json_on_a_real_image(real_images: Path, capsys: pytest.CaptureFixture[str]) -> None:
    image = _tile(real_images)
    assert main(["detect", str(image), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert [entry["file"] for entry in out] == [str(image)]
    boxes = out[0]["boxes"]
    assert boxes
    for x0, y0, x1, y1, score in boxes:
        assert all(isinstance(v, int) for v in (x0, y0, x1, y1))
        assert 0 <= x0 < x1 <= 640
        assert 0 <= y0 < y1 <= 640
        assert 0.0 <= score <= 1.0
    assert [b[4] for b in boxes] == sorted((b[4] for b in boxes), reverse=True)
    # Exactly what the configured detector finds, and boxes on the labelled apples.
    rgb = np.asarray(Image.open(image).convert("RGB"))
    expected = make_detector(HarvestdConfig().perception).detect(rgb)
    assert boxes == [[d.x0, d.y0, d.x1, d.y1, d.score] for d in expected]
    labels = yolo_boxes((real_images / "labels" / f"{image.stem}.txt").read_text(), 640, 640)
    assert any(iou(tuple(b[:4]), t) >= 0.3 for b in boxes for t in labels)


def test_detect_prints_a_table_for_several_files(
    real_images: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    first, second = sorted((real_images / "images").glob("*.jpg"))[:2]
    assert main(["detect", str(first), str(second)]) == 0
    out = capsys.readouterr().out
    assert f"{first}: " in out
    assert f"{second}: " in out


def test_missing_or_unreadable_files_are_named_and_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    missing = tmp_path / "nope.jpg"
    assert main(["detect", str(missing)]) == 2
    assert f"{missing}: no such file" in capsys.readouterr().err
    junk = tmp_path / "junk.png"
    junk.write_text("not an image")
    assert main(["detect", "--json", str(junk)]) == 2
    captured = capsys.readouterr()
    assert str(junk) in captured.err
    assert captured.out == ""
