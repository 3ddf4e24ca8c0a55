"""The detector's training code (needs the ``train`` extra: skipped where torch is missing)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from harvestd.perception.learned import LearnedDetector, load_session, prepare  # noqa: E402
from harvestd.training import data  # noqa: E402
from harvestd.training import train as trainer  # noqa: E402
from harvestd.training.model import AppleNet  # noqa: E402

DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "applebbch81"


@pytest.fixture(scope="module", autouse=True)
def _fonts_loaded(tmp_path_factory: pytest.TempPathFactory) -> None:
    """matplotlib keeps the font files it has used open for the life of the process: draw the
    training curves once before the leak check of the first test that draws them."""
    log = tmp_path_factory.mktemp("fonts") / "log.jsonl"
    val = {"kind": "val", "step": 1, "ap50": 0.5}
    val |= {f"at_{t}": {"precision": 0.5, "recall": 0.5} for t in (0.3, 0.4)}
    step = {"kind": "step", "step": 1, "loss_heat": 1.0, "loss_box": 1.0}
    log.write_text(json.dumps(step) + "\n" + json.dumps(val) + "\n")
    trainer.plot_curves(log, log.with_suffix(".png"))


@pytest.fixture(scope="module")
def dataset() -> Path:
    if not (DATA / "train.txt").is_file():
        pytest.skip(f"training data not found at {DATA}")
    return DATA


def test_a_few_steps_on_a_few_tiles_write_a_loadable_model(dataset: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    args = ["--data", str(dataset), "--out", str(out), "--limit", "4", "--steps", "3"]
    args += ["--batch", "2", "--size", "128", "--synthetic", "1", "--eval-every", "3"]
    args += ["--threads", "1"]
    assert trainer.main(args) == 0
    rows = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]
    assert rows[0]["kind"] == "start"
    assert rows[0]["train_tiles"] == 4
    assert [r["step"] for r in rows if r["kind"] == "val"] == [3]
    assert rows[-1] == {"kind": "end", "step": 3, "elapsed_s": rows[-1]["elapsed_s"]}
    assert (out / "checkpoint.pt").is_file()
    assert (out / "curves.png").stat().st_size > 1000
    detector = LearnedDetector(out / "apple_detector.onnx", 0.75, 0.3, 0.5, threads=1)
    found = detector.detect(np.zeros((100, 130, 3), dtype=np.uint8))
    assert all(0 <= d.x0 < d.x1 <= 130 and 0 <= d.y0 < d.y1 <= 100 for d in found)


def test_onnx_and_pytorch_agree(tmp_path: Path) -> None:
    torch.manual_seed(3)
    model = AppleNet()
    # A few optimiser steps in training mode, so the batch-norm statistics are not the
    # initial ones; the export must then carry the eval-mode graph.
    opt = torch.optim.SGD(model.parameters(), lr=0.01)
    for _ in range(2):
        logits, ltrb = model.raw(torch.rand(2, 3, 64, 96) * 255)
        (logits.mean() + ltrb.mean()).backward()
        opt.step()
        opt.zero_grad()
    model.eval()
    path = tmp_path / "m.onnx"
    trainer.export(model, path, size=64)
    # Another size than the export's: height and width are dynamic.
    rgb = np.random.default_rng(0).integers(0, 255, (150, 200, 3), dtype=np.uint8)
    image, _, _ = prepare(rgb, 1.0)
    assert image.shape == (1, 3, 160, 224)
    session = load_session(path, threads=1)
    heat, boxes = session.run(["heat", "boxes"], {"image": image})
    with torch.no_grad():
        want_heat, want_boxes = model(torch.from_numpy(image))
    assert heat.shape == (1, 1, 40, 56)
    np.testing.assert_allclose(heat, want_heat.numpy(), atol=1e-4)
    np.testing.assert_allclose(boxes, want_boxes.numpy(), atol=1e-2)


def test_targets_put_a_peak_on_each_box_and_regress_it_around_the_centre() -> None:
    boxes = np.array([[10, 10, 50, 40], [60, 60, 100, 100]], dtype=np.float32)
    heat, box_t, weight = data.targets(boxes, 128)
    assert heat.shape == (1, 32, 32)
    assert np.count_nonzero(heat >= 0.999) == 2
    assert heat[0, 6, 7] == pytest.approx(1.0)  # the cell holding the first centre
    assert 0.4 < heat[0, 6, 8] < 1.0  # and its neighbour
    for box in boxes:
        cx, cy = int((box[0] + box[2]) / 2 / 4), int((box[1] + box[3]) / 2 / 4)
        assert weight[cy, cx] > 0
        assert box_t[:, cy, cx].tolist() == box.tolist()
    assert weight.sum() == pytest.approx(np.log(40 * 30) + np.log(40 * 40), rel=1e-4)


def test_crops_move_and_scale_the_boxes_with_the_picture() -> None:
    rgb = np.zeros((200, 300, 3), dtype=np.uint8)
    rgb[50:90, 100:140] = 255
    boxes = np.array([[100, 50, 140, 90], [0, 0, 10, 10]], dtype=np.float32)
    out, moved = data.crop_scaled(rgb, boxes, 80.0, 40.0, 0.5, 64)
    assert moved.tolist() == [[10, 5, 30, 25]]  # the second box is outside the crop
    assert out[15, 20].min() > 200
    assert out[2, 2].max() < 50
