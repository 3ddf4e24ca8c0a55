"""Shared set-ups for the plant tests: a world, an apple placed in front of the tube mouth."""

from __future__ import annotations

import numpy as np

from harvestd.config import HarvestdConfig, parse_config
from harvestd.drivers.sim.scene import Apple
from harvestd.drivers.sim.world import World


def make_config(yaml: str = "") -> HarvestdConfig:
    return parse_config(yaml) if yaml else HarvestdConfig()


def quiet_world(yaml: str = "") -> World:
    """A world whose pulse board watchdog is out of the way (plant tests talk to it rarely)."""
    world = World(make_config(yaml))
    world.pulse_board.set_watchdog_ms(1.0e9)
    return world


def place_apple(
    world: World,
    *,
    lateral_m: float = 0.0,
    standoff_m: float = 0.0,
    stem_hold_s: float = 0.5,
    radius_m: float = 0.04,
) -> Apple:
    """Make the scene one apple on the tube axis ahead of the mouth, ``standoff_m`` from its
    surface and ``lateral_m`` off the axis (sideways, +y)."""
    mouth = world.tube_mouth_m()
    axis = np.array(world.tube_axis())
    side = np.cross(axis, [0.0, 0.0, 1.0])
    side = side / np.linalg.norm(side)
    centre = np.array([mouth.x_m, mouth.y_m, mouth.z_m]) + axis * (radius_m + standoff_m)
    centre = centre - side * lateral_m
    apple = Apple(999, centre, radius_m, (180, 30, 30), stem_hold_s=stem_hold_s)
    world.replace_apples([apple])
    return apple
