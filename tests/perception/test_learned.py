"""The learned detector: the shipped model on real tiles it never saw and on rendered frames,
its pre- and post-processing, and a missing or corrupt model at bring-up."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from harvestd.config import HarvestdConfig
from harvestd.errors import ConfigError
from harvestd.perception.colour import ColourDetector
from harvestd.perception.detection import Detection
from harvestd.perception.evaluate import Box, counted_matches, match, yolo_boxes
from harvestd.perception.geometry import intrinsics_from_config
from harvestd.perception.learned import LearnedDetector, decode, nms, prepare, shipped_model
from harvestd.perception.localize import localize
from harvestd.perception.pipeline import make_detector
from harvestd.vision import PerceptionRunner
from tests.perception.conftest import Shot, score_on_shots, val_tiles

# Recall at IoU 0.5 of the labelled apples at least 30 px on their short side, on a fixed
# handful of val.txt tiles: the learned detector must reach it, the colour detector does not.
# Measured on these 8 tiles (65 apples): learned 0.82 (precision 0.93), colour 0.29 (0.56).
RECALL_FLOOR = 0.7


def _learned(config: HarvestdConfig) -> LearnedDetector:
    perception = config.perception.model_copy(update={"detector": "learned"})
    detector = make_detector(perception)
    assert isinstance(detector, LearnedDetector)
    return detector


def _recall_and_precision(
    detect: object, files: list[Path], real: Path
) -> tuple[float, float, int]:
    hits = false = apples = 0
    for path in files:
        rgb = np.asarray(Image.open(path).convert("RGB"))
        truth = yolo_boxes((real / "labels" / f"{path.stem}.txt").read_text(), 640, 640)
        boxes: list[Box] = [d.box() for d in detect(rgb)]  # type: ignore[operator]
        flags, n = counted_matches(boxes, truth, 30.0)
        apples += n
        hits += sum(1 for f in flags if f is True)
        false += sum(1 for f in flags if f is False)
    return hits / apples, hits / max(hits + false, 1), apples


def test_shipped_model_is_the_default_and_small() -> None:
    assert HarvestdConfig().perception.learned.model_path is None
    assert shipped_model().is_file()
    assert shipped_model().stat().st_size <= 10_000_000
    card = shipped_model().parent / "MODEL_CARD.md"
    assert "CC BY 4.0" in card.read_text()


def test_finds_the_apples_of_unseen_real_tiles_the_colour_detector_misses(
    real_images: Path, config: HarvestdConfig
) -> None:
    files = val_tiles(real_images)[::24]  # 8 tiles of 8 photos
    learned = _learned(config)
    recall, precision, apples = _recall_and_precision(learned.detect, files, real_images)
    colour = ColourDetector(config.perception.colour, config.perception.min_score)
    colour_recall, _, _ = _recall_and_precision(colour.detect, files, real_images)
    assert apples >= 50
    assert recall >= RECALL_FLOOR
    assert precision >= 0.8
    assert colour_recall < RECALL_FLOOR


def test_finds_the_apples_of_rendered_frames(shots: list[Shot], config: HarvestdConfig) -> None:
    detector = _learned(config)
    visible, hits, detections, wrong = score_on_shots(detector, shots)
    assert visible >= 40
    assert hits / visible >= 0.9
    assert wrong <= 0.1 * detections
    for d in detector.detect(shots[0].rendering.rgb):
        assert 0 <= d.x0 < d.x1 <= 1280
        assert 0 <= d.y0 < d.y1 <= 720
        assert d.mask is None
        assert 0.0 <= d.score <= 1.0


def test_images_are_scaled_and_padded_to_multiples_of_32() -> None:
    image, sx, sy = prepare(np.zeros((720, 1280, 3), dtype=np.uint8), 0.75)
    assert image.shape == (1, 3, 544, 960)
    assert (sx, sy) == (0.75, 0.75)
    assert image[0, :, 540:, :].min() == image[0, :, 540:, :].max() == 114  # the padding
    image, sx, sy = prepare(np.zeros((640, 640, 3), dtype=np.uint8), 0.75)
    assert image.shape == (1, 3, 480, 480)


def test_peaks_become_boxes_and_overlaps_are_suppressed() -> None:
    heat = np.zeros((1, 1, 20, 20), dtype=np.float32)
    boxes = np.zeros((1, 4, 20, 20), dtype=np.float32)
    heat[0, 0, 5, 5], boxes[0, :, 5, 5] = 0.9, (10, 10, 30, 30)
    heat[0, 0, 5, 6] = 0.5  # beside a higher peak: not a peak
    heat[0, 0, 5, 9], boxes[0, :, 5, 9] = 0.8, (12, 11, 31, 30)  # the same apple again
    heat[0, 0, 15, 15], boxes[0, :, 15, 15] = 0.6, (50, 50, 70, 70)
    heat[0, 0, 2, 18], boxes[0, :, 2, 18] = 0.2, (60, 0, 70, 10)  # under the threshold
    found, scores = decode(heat, boxes, 0.3, 0.5)
    assert found.tolist() == [[10, 10, 30, 30], [50, 50, 70, 70]]
    assert scores.tolist() == pytest.approx([0.9, 0.6])
    kept = nms(
        np.array([[0, 0, 10, 10], [0, 0, 10, 9], [0, 0, 10, 4]], np.float32),
        np.array([0.5, 0.9, 0.1], np.float32),
        0.5,
    )
    assert kept == [1, 2]


def test_a_box_inside_a_better_one_is_the_same_apple() -> None:
    whole = [0, 0, 40, 40]
    fragment = [28, 2, 40, 38]  # the strip of the apple beyond a stem: IoU 0.27 with it
    neighbour = [30, 0, 70, 40]  # the next apple, half over it: a quarter inside
    boxes = np.array([whole, fragment, neighbour], np.float32)
    assert nms(boxes, np.array([0.8, 0.4, 0.7], np.float32), 0.5) == [0, 2, 1]
    assert nms(boxes, np.array([0.8, 0.4, 0.7], np.float32), 0.5, 0.9) == [0, 2]
    # The rule holds whichever of the two scores better: the weaker goes.
    assert nms(boxes, np.array([0.4, 0.8, 0.7], np.float32), 0.5, 0.9) == [1, 2]


def test_an_apple_a_stem_crosses_is_one_box_on_a_real_tile(
    real_images: Path, config: HarvestdConfig
) -> None:
    """DSC_1357_17kv36r22k_2: the apple at (192, 389)-(249, 452) has a stem across its right
    side; without the containment rule a second box covers the strip beyond the stem."""
    rgb = np.asarray(Image.open(real_images / "images" / "DSC_1357_17kv36r22k_2.jpg"))
    apple = (192, 389, 249, 452)
    learned = config.perception.learned

    def on_the_apple(contained: float | None) -> list[Detection]:
        detector = LearnedDetector(
            shipped_model(),
            learned.input_scale,
            learned.score_threshold,
            learned.nms_iou,
            1,
            contained,
        )
        centred = []  # boxes whose centre is on the labelled apple
        for d in detector.detect(rgb):
            u, v = d.centre_px
            if apple[0] <= u < apple[2] and apple[1] <= v < apple[3]:
                centred.append(d)
        return centred

    assert len(on_the_apple(None)) == 2
    assert len(on_the_apple(learned.nms_contained)) == 1


def test_boxes_are_in_the_images_pixels(config: HarvestdConfig, shots: list[Shot]) -> None:
    """The same frame at half size gives the same apples at half the coordinates when the
    scale is doubled (the network sees the same picture)."""
    rgb = shots[0].rendering.rgb
    small = np.asarray(Image.fromarray(rgb).resize((640, 360), Image.Resampling.BILINEAR))
    base = config.perception.learned
    full = _learned(config)
    half = LearnedDetector(
        shipped_model(), 2 * base.input_scale, base.score_threshold, base.nms_iou, 1
    )
    a = [d.box() for d in full.detect(rgb)]
    b = [tuple(2 * v for v in d.box()) for d in half.detect(small)]
    assert len(a) >= 5
    assert len(match(b, a, 0.7)) >= 0.8 * len(a)


@pytest.mark.parametrize("content", [None, b"", b"not an onnx model" * 100])
async def test_a_missing_or_corrupt_model_is_a_config_error_at_bring_up(
    tmp_path: Path, content: bytes | None
) -> None:
    path = tmp_path / "model.onnx"
    if content is not None:
        path.write_bytes(content)
    default = HarvestdConfig()
    learned = default.perception.learned.model_copy(update={"model_path": str(path)})
    perception = default.perception.model_copy(update={"detector": "learned", "learned": learned})
    config = default.model_copy(update={"perception": perception})
    with pytest.raises(ConfigError, match=r"perception\.learned\.model_path: model file .*model"):
        async with PerceptionRunner(config):
            pass


def test_the_colour_detector_stays_selectable() -> None:
    perception = HarvestdConfig().perception.model_copy(update={"detector": "colour"})
    assert isinstance(make_detector(perception), ColourDetector)


def test_boxes_alone_localise_clear_apples_to_a_few_millimetres(
    shots: list[Shot], config: HarvestdConfig
) -> None:
    """A detection without a mask (the learned detector's) stands for the ellipse inscribed in
    its box: on the truth boxes of clear apples the surface method finds their centres."""
    k = intrinsics_from_config(config.camera.intrinsics)
    perception = config.perception
    errors = []
    for shot in shots:
        for truth in shot.rendering.truth:
            if truth.bbox is None or truth.visible_fraction < 0.95:
                continue
            box = Detection(*truth.bbox, score=1.0)
            centre = localize(
                shot.rendering.depth_m,
                k,
                box,
                "surface",
                perception.apple_radius_m,
                perception.silhouette,
            )
            assert centre is not None
            errors.append(1000.0 * float(np.linalg.norm(centre - truth.centre_cam_m)))
    assert len(errors) >= 15
    # Measured on 22 apples: median 0.5 mm, max 1.2 mm (with the colour mask's 2.5 px of edge
    # inset instead: median 4.1 mm, max 5.3 mm).
    assert float(np.median(errors)) <= 2.0
    assert max(errors) <= 4.0
