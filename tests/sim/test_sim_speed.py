"""What the simulator keeps between calls, to run faster, gives what building afresh gives."""

from __future__ import annotations

import numpy as np

from harvestd.config import HarvestdConfig
from harvestd.config.arm import ArmConfig
from harvestd.control.kinematics import ArmModel
from harvestd.drivers.sim.render import Renderer, Rendering
from harvestd.drivers.sim.scene import generate_scene

CFG = HarvestdConfig()


def _frames(rendering: Rendering) -> tuple[np.ndarray, np.ndarray]:
    return rendering.rgb.copy(), rendering.clean_depth_m.copy()


def test_a_later_tree_renders_as_a_fresh_renderer_draws_it() -> None:
    # The background is drawn once per renderer; the branches and leaves of every later tree
    # come from the static layers' generator as it was after the background.
    first, second = (generate_scene(CFG.sim.scene, np.random.default_rng(s)) for s in (1, 2))
    kept = Renderer(CFG.camera, np.random.default_rng(5))
    rgb_1, depth_1 = _frames(kept.render(first))
    rgb_2, depth_2 = _frames(kept.render(second))
    fresh_rgb, fresh_depth = _frames(Renderer(CFG.camera, np.random.default_rng(5)).render(second))
    assert np.array_equal(rgb_2, fresh_rgb)
    assert np.array_equal(depth_2, fresh_depth)
    # Drawing the second tree left the kept background as it was.
    again_rgb, again_depth = _frames(kept.render(first))
    assert np.array_equal(again_rgb, rgb_1)
    assert np.array_equal(again_depth, depth_1)


def test_the_arm_model_is_kept_per_configuration() -> None:
    arm = CFG.arm
    assert ArmModel.from_config(arm) is ArmModel.from_config(arm)
    assert ArmModel.from_config(arm) == ArmModel.build(arm)
    longer = ArmConfig.model_validate({**arm.model_dump(), "d3_m": arm.d3_m + 0.01})
    assert ArmModel.from_config(longer).links.d3_m == arm.d3_m + 0.01
    assert ArmModel.from_config(arm).links.d3_m == arm.d3_m
