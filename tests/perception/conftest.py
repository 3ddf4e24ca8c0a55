"""Rendered scenes with their truth, shared by the perception tests (rendering is the slow part)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from harvestd.config import HarvestdConfig
from harvestd.drivers.sim.render import Renderer, Rendering
from harvestd.drivers.sim.scene import Scene, generate_scene
from harvestd.perception.detection import Detector
from harvestd.perception.evaluate import iou, match

SHARED = Path(__file__).resolve().parents[2].parent / "shared"
# The validation tiles of AppleBBCH81 (val.txt: photos the learned detector never saw).
REAL = SHARED / "data" / "applebbch81"
SEEDS = (11, 12, 13, 14)
LEAFY_SEEDS = (21, 22, 23, 24)


@dataclass(frozen=True)
class Shot:
    scene: Scene
    rendering: Rendering


@pytest.fixture(scope="session")
def config() -> HarvestdConfig:
    """The defaults, on the colour detector (the tests of masks and of the mask-based
    localisation are about it; tests/perception/test_learned.py covers the learned one)."""
    default = HarvestdConfig()
    perception = default.perception.model_copy(update={"detector": "colour"})
    return default.model_copy(update={"perception": perception})


@pytest.fixture(scope="session")
def shots(config: HarvestdConfig) -> list[Shot]:
    out = []
    for seed in SEEDS:
        scene = generate_scene(config.sim.scene, np.random.default_rng(seed))
        out.append(Shot(scene, Renderer(config.camera, np.random.default_rng(seed)).render(scene)))
    return out


@pytest.fixture(scope="session")
def leafy_shots(config: HarvestdConfig) -> list[Shot]:
    """Scenes with more leaves hung around each apple (five, not two): many apples partly
    hidden, by leaves and by one another."""
    render = config.camera.render.model_copy(update={"leaves_per_apple": 5})
    camera = config.camera.model_copy(update={"render": render})
    out = []
    for seed in LEAFY_SEEDS:
        scene = generate_scene(config.sim.scene, np.random.default_rng(seed))
        out.append(Shot(scene, Renderer(camera, np.random.default_rng(seed)).render(scene)))
    return out


@pytest.fixture(scope="session")
def real_images() -> Path:
    if not (REAL / "val.txt").is_file():
        pytest.skip(f"real orchard images not found at {REAL}")
    return REAL


def score_on_shots(detector: Detector, shots: list[Shot]) -> tuple[int, int, int, int]:
    """Apples at least half visible, those found (IoU >= 0.5), detections, and detections on
    no apple at all (leaf, branch, background: IoU < 0.3 with every drawn apple)."""
    visible = hits = detections = wrong = 0
    for shot in shots:
        found = detector.detect(shot.rendering.rgb)
        truth = [t.bbox for t in shot.rendering.truth if t.bbox and t.visible_fraction >= 0.5]
        hits += len(match([d.box() for d in found], truth, 0.5))
        visible += len(truth)
        detections += len(found)
        every = [t.bbox for t in shot.rendering.truth if t.bbox]
        wrong += sum(1 for d in found if not any(iou(d.box(), b) >= 0.3 for b in every))
    return visible, hits, detections, wrong


def val_tiles(real: Path) -> list[Path]:
    """The images of val.txt, in its order."""
    return [real / "images" / f"{name}.jpg" for name in (real / "val.txt").read_text().split()]
