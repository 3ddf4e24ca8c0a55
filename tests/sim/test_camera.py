"""The synthetic RGB-D camera: geometry, depth model, occlusion truth, determinism, the device."""

from __future__ import annotations

import asyncio
import math
import re
from dataclasses import dataclass, field, replace

import numpy as np
import pytest

from harvestd.config import HarvestdConfig
from harvestd.config.camera import CameraConfig, ExtrinsicsConfig, RenderConfig
from harvestd.drivers.interfaces import check_frame
from harvestd.drivers.sim.camera import SimCamera
from harvestd.drivers.sim.geometry import ArmChain, JointTruth
from harvestd.drivers.sim.render import AppleTruth, Renderer, Rendering
from harvestd.drivers.sim.scene import Apple, AppleState, Scene, generate_scene
from harvestd.errors import DeviceTimeout, DriverError, SensorFault

CFG = HarvestdConfig()
BARE = CFG.camera.model_copy(
    update={"render": RenderConfig(leaves=0, leaves_per_apple=0, branches=0)}
)


@dataclass
class Faults:
    on: set[str] = field(default_factory=set)

    def active(self, name: str) -> bool:
        return name in self.on


@dataclass
class StubWorld:
    """A scene with real apples and a clock hook that records what it was asked; the arm at
    its home pose (where the end-effector's marker plate is drawn)."""

    scene: Scene
    faults: Faults = field(default_factory=Faults)
    advanced: list[float] = field(default_factory=list)
    camera_extrinsics: ExtrinsicsConfig = CFG.camera.extrinsics  # calibrated perfectly
    arm: ArmChain = field(default_factory=lambda: ArmChain.from_config(CFG.arm))

    def joint_truth(self) -> JointTruth:
        return JointTruth(0.0, 0.0, 0.0)

    def advance_to(self, t_s: float) -> None:
        self.advanced.append(t_s)

    def rng_for(self, name: str) -> np.random.Generator:
        return np.random.default_rng([7, len(name)])


def _optical_axis_point(distance_m: float) -> np.ndarray:
    """A base-frame point on the default camera's optical axis, worked out by hand: the camera
    sits at (-0.30, 0.09, 0.55) and looks forward, pitched 18 deg down."""
    pitch = math.radians(18.0)
    return np.array(
        [-0.30 + distance_m * math.cos(pitch), 0.09, 0.55 - distance_m * math.sin(pitch)]
    )


def _scene(seed: int = 1) -> Scene:
    return generate_scene(CFG.sim.scene, np.random.default_rng(seed))


def _render(camera: CameraConfig, scene: Scene, seed: int = 3) -> Rendering:
    return Renderer(camera, np.random.default_rng(seed)).render(scene)


def _surface_z(truth: AppleTruth, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """Optical z where each pixel's ray first meets the apple's sphere (independent of the
    renderer: a plain ray-sphere intersection)."""
    k = CFG.camera.intrinsics
    rays = np.stack(
        [(cols - k.cx_px) / k.fx_px, (rows - k.cy_px) / k.fy_px, np.ones(rows.shape)], axis=-1
    )
    c = truth.centre_cam_m
    a = (rays * rays).sum(-1)
    b = rays @ c
    disc = b * b - a * (c @ c - truth.radius_m**2)
    return np.asarray((b - np.sqrt(disc)) / a)


def test_an_apple_on_the_optical_axis_lands_on_the_principal_point() -> None:
    apple = Apple(0, _optical_axis_point(1.2), 0.04, (190, 40, 40))
    left = Apple(1, _optical_axis_point(1.2) + np.array([0.0, 0.25, 0.0]), 0.04, (190, 40, 40))
    up = Apple(2, _optical_axis_point(1.2) + np.array([0.0, 0.0, 0.15]), 0.04, (190, 40, 40))
    truth = {t.apple_id: t for t in _render(BARE, Scene([apple, left, up])).truth}
    u, v = truth[0].centre_px
    assert u == pytest.approx(640.0, abs=1e-6)
    assert v == pytest.approx(360.0, abs=1e-6)
    assert truth[0].centre_cam_m == pytest.approx([0.0, 0.0, 1.2], abs=1e-9)
    assert truth[1].centre_px[0] < 640.0 - 100  # base +y is image left
    assert truth[2].centre_px[1] < 360.0 - 50  # base +z is image up
    # Its blob is a disc of radius f r / z (about 30 px) around the principal point.
    expected = math.pi * (910.0 * 0.04 / 1.2) ** 2
    assert truth[0].projected_px == pytest.approx(expected, rel=0.05)


def test_each_projected_centre_falls_inside_its_blob() -> None:
    rendering = _render(CFG.camera, _scene())
    checked = 0
    for t in rendering.truth:
        assert t.visible_px == int(t.mask.sum())
        if t.visible_fraction <= 0.5:
            continue
        # More than half a disc visible: its box must contain the centre.
        assert t.bbox is not None
        x0, y0, x1, y1 = t.bbox
        u, v = t.centre_px
        assert x0 - 1 <= u <= x1
        assert y0 - 1 <= v <= y1
        checked += 1
    assert checked >= 8
    # Without foliage every centre pixel is the apple's own, in colour and in the truth mask.
    bare = _render(BARE, _scene())
    for t in bare.truth:
        if t.visible_fraction < 0.99:
            continue
        u, v = (round(c) for c in t.centre_px)
        x0, y0 = t.mask_origin
        assert t.mask[v - y0, u - x0]
        r, g, b = (int(c) for c in bare.rgb[v, u])
        assert r > g + 30
        assert r > b + 30


def test_depth_at_apple_pixels_is_the_surface_within_the_noise_model() -> None:
    rendering = _render(CFG.camera, _scene())
    k = CFG.camera.render.depth_noise_m_per_m2
    residuals = []
    for t in rendering.truth:
        full = t.full_mask(720, 1280)
        # Rim pixels sit on the edge band; take the apple's interior.
        rows, cols = np.nonzero(full)
        measured = rendering.depth_m[rows, cols]
        valid = measured > 0
        surface = _surface_z(t, rows[valid].astype(float), cols[valid].astype(float))
        residuals.append((measured[valid] - surface) / (k * surface**2))
        assert np.abs(rendering.clean_depth_m[rows, cols] - _surface_z(t, rows, cols)).max() < 1e-4
    z = np.concatenate(residuals)
    assert z.size > 10_000
    assert np.abs(z).max() < 6.0
    assert abs(float(z.mean())) < 0.05
    assert 0.9 < float(z.std()) < 1.1


def test_depth_has_holes_at_edges_at_random_and_beyond_range() -> None:
    rendering = _render(CFG.camera, _scene())
    depth = rendering.depth_m
    valid = depth[depth > 0]
    assert valid.min() >= CFG.camera.min_depth_m
    assert valid.max() <= CFG.camera.max_depth_m
    # Some random dropouts inside apples, which are far from any edge.
    t = max(rendering.truth, key=lambda t: t.visible_px)
    inner = t.full_mask(720, 1280)
    for _ in range(4):
        inner[1:-1, 1:-1] &= inner[:-2, 1:-1] & inner[2:, 1:-1] & inner[1:-1, :-2] & inner[1:-1, 2:]
    dropout = float((depth[inner] == 0).mean())
    assert 0.005 < dropout < 0.05
    # The rim of a foliage-free apple against the far row has no depth.
    bare = _render(BARE, _scene())
    for t in bare.truth[:3]:
        _u, v = (round(c) for c in t.centre_px)
        x0, y0 = t.mask_origin
        row = t.mask[v - y0]
        left_edge = x0 + int(np.flatnonzero(row)[0])
        assert bare.depth_m[v, left_edge] == 0.0


def test_occluded_apples_report_a_smaller_visible_mask() -> None:
    near = Apple(0, _optical_axis_point(1.0), 0.04, (190, 40, 40))
    # Behind the first, shifted sideways by one radius: about half of it is hidden.
    far = Apple(1, _optical_axis_point(1.3) + np.array([0.0, 0.05, 0.0]), 0.04, (190, 40, 40))
    truth = {t.apple_id: t for t in _render(BARE, Scene([near, far])).truth}
    assert truth[0].visible_px == truth[0].projected_px
    assert 0.3 < truth[1].visible_fraction < 0.8
    alone = _render(BARE, Scene([far])).truth[0]
    assert alone.visible_px == alone.projected_px == truth[1].projected_px
    # Leaves hide parts of some apples of a generated tree, never add pixels.
    leafy = _render(CFG.camera, _scene()).truth
    assert any(t.visible_fraction < 0.9 for t in leafy)
    assert all(t.visible_px <= t.projected_px for t in leafy)
    assert float(np.mean([t.visible_fraction for t in leafy])) > 0.6


def test_same_seed_same_frames_other_seed_differs() -> None:
    scene = _scene()
    a = Renderer(CFG.camera, np.random.default_rng(5))
    b = Renderer(CFG.camera, np.random.default_rng(5))
    c = Renderer(CFG.camera, np.random.default_rng(6))
    for _ in range(2):
        ra, rb, rc = a.render(scene), b.render(scene), c.render(scene)
        assert np.array_equal(ra.rgb, rb.rgb)
        assert np.array_equal(ra.depth_m, rb.depth_m)
        assert not np.array_equal(ra.depth_m, rc.depth_m)
        assert not np.array_equal(ra.rgb, rc.rgb)
    # Consecutive frames of a still scene share the picture but not the depth noise.
    r1, r2 = a.render(scene), a.render(scene)
    assert r1.rgb is r2.rgb
    assert not np.array_equal(r1.depth_m, r2.depth_m)


def test_a_moved_apple_is_drawn_where_it_now_is() -> None:
    scene = _scene()
    renderer = Renderer(BARE, np.random.default_rng(1))
    before = {t.apple_id: t for t in renderer.render(scene).truth}
    scene.apples[0].centre_m = scene.apples[0].centre_m + np.array([0.0, 0.05, 0.0])
    after = {t.apple_id: t for t in renderer.render(scene).truth}
    assert after[0].centre_px[0] < before[0].centre_px[0] - 20
    assert after[1].centre_px == before[1].centre_px


async def test_sim_camera_stamps_frames_on_the_loop_clock_and_skips_picked_apples() -> None:
    scene = _scene()
    world = StubWorld(scene)
    async with SimCamera(world, CFG) as camera:
        frame = await camera.capture()
        now = asyncio.get_running_loop().time()
        assert frame.stamp_s <= now
        assert world.advanced == [frame.stamp_s]
        assert frame.rgb.shape == (720, 1280, 3)
        assert frame.depth_m.shape == (720, 1280)
        assert frame.depth_m.dtype == np.float32
        assert frame.intrinsics.fx_px == CFG.camera.intrinsics.fx_px
        assert {t.apple_id for t in camera.last_truth} == {a.apple_id for a in scene.apples}

        scene.apples[0].state = AppleState.HARVESTED
        scene.apples[1].state = AppleState.DROPPED
        scene.apples[2].state = AppleState.HELD
        scene.apples[2].centre_m = _optical_axis_point(0.8)
        await camera.capture()
        ids = {t.apple_id for t in camera.last_truth}
        assert 0 not in ids
        assert 1 not in ids
        held = next(t for t in camera.last_truth if t.apple_id == 2)
        assert held.centre_px == pytest.approx((640.0, 360.0), abs=1e-6)
        assert held.visible_fraction == 1.0


async def test_sim_camera_times_out_under_the_fault_and_refuses_when_closed() -> None:
    config = CFG.model_copy(
        update={"camera": CFG.camera.model_copy(update={"capture_timeout_s": 0.05})}
    )
    world = StubWorld(_scene())
    camera = SimCamera(world, config)
    with pytest.raises(DriverError):
        await camera.capture()
    async with camera:
        world.faults.on.add("camera-timeout")
        loop = asyncio.get_running_loop()
        start = loop.time()
        with pytest.raises(DeviceTimeout):
            await camera.capture()
        assert loop.time() - start >= 0.05
        world.faults.on.clear()
        assert (await camera.capture()).rgb.shape == (720, 1280, 3)


async def test_a_frame_that_does_not_match_its_intrinsics_is_a_sensor_fault() -> None:
    world = StubWorld(_scene())
    async with SimCamera(world, CFG) as camera:
        good = await camera.capture()
        check_frame("camera", good)  # what the simulated camera renders passes
        cases = {
            "rgb is uint8 (720, 1279, 3)": replace(good, rgb=good.rgb[:, :-1]),
            "depth_m is float64": replace(good, depth_m=good.depth_m.astype(np.float64)),
            "rgb is float32": replace(good, rgb=good.rgb.astype(np.float32)),  # type: ignore[arg-type]
        }
        for problem, frame in cases.items():
            with pytest.raises(
                SensorFault, match=rf"camera: malformed frame: .*{re.escape(problem)}"
            ):
                check_frame("camera", frame)
