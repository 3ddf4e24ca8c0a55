"""The marker finder against frames the simulated camera renders (``perception.marker``): the
tube mouth it measures against the plant's true mouth, over many poses of the workspace."""

from __future__ import annotations

import math

import numpy as np
import pytest

from harvestd.config import HarvestdConfig
from harvestd.drivers.sim.geometry import ArmChain, marker_on_tube
from harvestd.drivers.sim.render import Renderer, Rendering
from harvestd.drivers.sim.scene import Scene
from harvestd.drivers.sim.world import World
from harvestd.perception.marker import MarkerNotSeen, MarkerSeen, find_marker

BARE = {"camera": {"render": {"leaves": 0, "leaves_per_apple": 0, "branches": 0}}}


class Shot:
    """Renders the plate where the plant's chain puts it at given joints."""

    def __init__(self, config: HarvestdConfig) -> None:
        self.config = config
        world = World(config)
        self.scene: Scene = world.scene
        self.arm = ArmChain.from_config(config.arm)
        self.renderer = Renderer(config.camera, world.rng_for("camera"), config.marker)
        self.on_tube = marker_on_tube(config.marker)

    def at(self, pan_deg: float, tilt_deg: float, d_m: float) -> tuple[Rendering, np.ndarray]:
        q = (math.radians(pan_deg), math.radians(tilt_deg), d_m)
        pose = self.arm.mouth_frame(*q) @ self.on_tube
        return self.renderer.render(self.scene, pose), np.array(self.arm.mouth(*q))

    def find(self, r: Rendering, *, depth: bool = True) -> MarkerSeen | MarkerNotSeen:
        c = self.config
        return find_marker(
            r.rgb,
            r.depth_m if depth else None,
            self.renderer.intrinsics,
            c.marker,
            c.camera.extrinsics,
        )


def _poses(n: int, seed: int) -> list[tuple[float, float, float]]:
    rng = np.random.default_rng(seed)
    return [
        (float(rng.uniform(-25, 25)), float(rng.uniform(-25, 25)), float(rng.uniform(0, 0.61)))
        for _ in range(n)
    ]


def test_the_mouth_by_the_marker_is_within_2_5_mm_of_the_true_mouth_over_the_workspace() -> None:
    shot = Shot(HarvestdConfig.model_validate(BARE))
    errors, corner_errors = [], []
    for pose in _poses(30, 5):
        rendering, true_mouth = shot.at(*pose)
        found = shot.find(rendering)
        if isinstance(found, MarkerNotSeen):
            continue  # behind an apple: the apples stay
        assert rendering.marker is not None
        corner_errors.append(float(np.abs(found.corners_px - rendering.marker.corners_px).max()))
        errors.append(float(np.linalg.norm(np.array(found.mouth_base_m) - true_mouth)))
        assert found.depth_points > 1000
    assert len(errors) >= 20
    assert max(corner_errors) < 1.0
    assert float(np.mean(errors)) < 0.0015
    assert max(errors) < 0.0025


def test_the_depth_refinement_is_what_makes_it_millimetres() -> None:
    shot = Shot(HarvestdConfig.model_validate(BARE))
    with_depth, without = [], []
    for pose in _poses(12, 6):
        rendering, true_mouth = shot.at(*pose)
        a, b = shot.find(rendering), shot.find(rendering, depth=False)
        if isinstance(a, MarkerSeen) and isinstance(b, MarkerSeen):
            assert b.depth_points == 0
            with_depth.append(float(np.linalg.norm(np.array(a.mouth_base_m) - true_mouth)))
            without.append(float(np.linalg.norm(np.array(b.mouth_base_m) - true_mouth)))
    assert len(with_depth) >= 8
    assert np.mean(with_depth) < 0.5 * np.mean(without)


def test_among_leaves_what_is_seen_is_still_accurate_and_a_hidden_marker_says_why() -> None:
    shot = Shot(HarvestdConfig())
    errors, reasons = [], []
    for pose in _poses(30, 7):
        rendering, true_mouth = shot.at(*pose)
        found = shot.find(rendering)
        if isinstance(found, MarkerNotSeen):
            reasons.append(found.reason)
        else:
            errors.append(float(np.linalg.norm(np.array(found.mouth_base_m) - true_mouth)))
    assert errors  # the canopy hides the plate at some poses, not at all
    assert reasons
    assert max(errors) < 0.003
    assert all("marker" in r for r in reasons)


def test_a_plate_in_front_of_the_scene_is_in_the_z_buffer_and_the_depth_map() -> None:
    shot = Shot(HarvestdConfig.model_validate(BARE))
    rendering, _ = shot.at(0.0, 0.0, 0.0)
    assert rendering.marker is not None
    assert rendering.marker.visible_px > 5000
    u, v = rendering.marker.corners_px.mean(axis=0)
    z_centre = float(rendering.marker.pose_cam[2, 3])
    assert rendering.clean_depth_m[round(v), round(u)] == pytest.approx(z_centre, abs=0.01)
    bare = shot.renderer.render(shot.scene)  # no plate: the cached scene is untouched by it
    assert bare.marker is None
    assert bare.clean_depth_m[round(v), round(u)] > z_centre + 0.1


def test_the_wrong_id_is_not_seen_and_names_what_was() -> None:
    config = HarvestdConfig.model_validate(BARE)
    shot = Shot(config)
    rendering, _ = shot.at(0.0, 0.0, 0.0)
    other = config.marker.model_copy(update={"id": 8})
    found = find_marker(
        rendering.rgb, rendering.depth_m, shot.renderer.intrinsics, other, config.camera.extrinsics
    )
    assert isinstance(found, MarkerNotSeen)
    assert "id 8 not in view (ids seen: 7)" in found.reason


def test_an_unfitted_marker_is_neither_drawn_nor_found() -> None:
    config = HarvestdConfig.model_validate({**BARE, "marker": {"fitted": False}})
    shot = Shot(config)
    rendering, _ = shot.at(0.0, 0.0, 0.0)
    assert rendering.marker is None
    found = shot.find(rendering)
    assert isinstance(found, MarkerNotSeen)
    assert "fitted" in found.reason


def test_a_frame_that_does_not_match_the_intrinsics_is_a_clear_error() -> None:
    config = HarvestdConfig()
    shot = Shot(config)
    k = shot.renderer.intrinsics
    small = np.zeros((10, 10, 3), dtype=np.uint8)
    with pytest.raises(ValueError, match="rgb is \\(10, 10\\)"):
        find_marker(small, None, k, config.marker, config.camera.extrinsics)
    grey = np.zeros((k.height_px, k.width_px), dtype=np.uint8)
    with pytest.raises(ValueError, match="must be \\(H, W, 3\\) uint8"):
        find_marker(grey, None, k, config.marker, config.camera.extrinsics)  # type: ignore[arg-type]


def test_an_id_outside_its_dictionary_is_a_config_error() -> None:
    with pytest.raises(ValueError, match="id 50 is not in DICT_4X4_50"):
        HarvestdConfig.model_validate({"marker": {"id": 50}})
