"""The colour detector against the renderer's truth."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from harvestd.config import HarvestdConfig
from harvestd.config.camera import RenderConfig
from harvestd.drivers.sim.render import Renderer
from harvestd.drivers.sim.scene import Apple, AppleState, Scene, generate_scene
from harvestd.perception.colour import ColourDetector, detect_apples
from harvestd.perception.evaluate import match
from harvestd.perception.pipeline import make_detector
from tests.perception.conftest import Shot, score_on_shots


def test_finds_the_visible_apples_of_rendered_scenes(
    shots: list[Shot], config: HarvestdConfig
) -> None:
    detector = make_detector(config.perception)
    visible, hits, detections, wrong = score_on_shots(detector, shots)
    assert visible >= 40
    # Measured: recall 0.75 (38 of 51), no false positive in 42 detections.
    assert hits / visible >= 0.6
    assert wrong / detections <= 0.1
    assert all(0.0 <= d.score <= 1.0 for d in detector.detect(shots[0].rendering.rgb))


def test_foliage_branches_and_background_alone_give_nothing(config: HarvestdConfig) -> None:
    # A tree whose apples are all picked: the leaves and limbs stay, no apple is drawn.
    scene = generate_scene(config.sim.scene, np.random.default_rng(5))
    for apple in scene.apples:
        apple.state = AppleState.HARVESTED
    rendering = Renderer(config.camera, np.random.default_rng(3)).render(scene)
    assert rendering.truth == ()
    assert make_detector(config.perception).detect(rendering.rgb) == []


def test_touching_apples_are_split(config: HarvestdConfig) -> None:
    bare = config.camera.model_copy(
        update={"render": RenderConfig(leaves=0, leaves_per_apple=0, branches=0)}
    )
    # Side by side, 1.7 radii apart, on the same depth: one red blob with a neck.
    centre = np.array([1.0, 0.09, 0.2])
    pair = Scene(
        [
            Apple(0, centre, 0.04, (180, 30, 30)),
            Apple(1, centre + np.array([0.0, 0.068, 0.0]), 0.04, (180, 30, 30)),
        ]
    )
    rendering = Renderer(bare, np.random.default_rng(3)).render(pair)
    found = make_detector(config.perception).detect(rendering.rgb)
    boxes = [t.bbox for t in rendering.truth if t.bbox]
    assert len(found) == 2
    assert len(match([d.box() for d in found], boxes, 0.6)) == 2


def test_masks_cover_their_boxes_and_mark_red_pixels(shots: list[Shot]) -> None:
    rgb = shots[0].rendering.rgb
    for d in ColourDetector().detect(rgb):
        assert d.mask is not None
        assert d.mask.shape == (d.height_px, d.width_px)
        pixels = rgb[d.y0 : d.y1, d.x0 : d.x1][d.mask].astype(int)
        assert np.median(pixels[:, 0] - pixels[:, 1]) > 40


def test_detection_is_picklable_and_rejects_bad_images(shots: list[Shot]) -> None:
    config = HarvestdConfig().perception.colour
    found = detect_apples(shots[0].rendering.rgb, config)
    again = pickle.loads(pickle.dumps((detect_apples, found)))[1]
    assert [d.box() for d in again] == [d.box() for d in found]
    with pytest.raises(ValueError, match="uint8"):
        detect_apples(np.zeros((10, 10, 3), dtype=np.float32), config)
