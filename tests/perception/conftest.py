"""Rendered scenes with their truth, shared by the perception tests (rendering is the slow part)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from harvestd.config import HarvestdConfig
from harvestd.drivers.sim.render import Renderer, Rendering
from harvestd.drivers.sim.scene import Scene, generate_scene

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


def val_tiles(real: Path) -> list[Path]:
    """The images of val.txt, in its order."""
    return [real / "images" / f"{name}.jpg" for name in (real / "val.txt").read_text().split()]
