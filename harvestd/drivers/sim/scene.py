"""The orchard scene: a seeded tree section of apples in front of the arm.

Positions are in the base frame (metres). An apple's ``rest_m`` is where it hangs; ``centre_m``
is where it is now (sway, or carried by the tube once detached).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from harvestd.config.sim import SceneConfig


class AppleState(Enum):
    ON_TREE = "on_tree"
    HELD = "held"  # detached, held at the tube mouth by the vacuum
    IN_TUBE = "in_tube"  # detached, on its way down the tube (through-tube release)
    HARVESTED = "harvested"  # in the bin: released at home, or down the tube
    DROPPED = "dropped"  # fell: slipped from the tube, or released away from home


@dataclass(slots=True)
class Apple:
    """One apple. ``colour_rgb`` is its base colour (0-255)."""

    apple_id: int
    rest_m: np.ndarray  # (3,) float64, where it hangs
    radius_m: float
    colour_rgb: tuple[int, int, int]
    centre_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    state: AppleState = AppleState.ON_TREE
    # Sway: centre = rest + amplitude * sin(2 pi f t + phase), per axis (zero amplitude = still).
    sway_amplitude_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    sway_hz: float = 0.0
    sway_phase_rad: float = 0.0
    # Unit direction an ``apple-sway`` fault swings it along (mostly sideways, like wind).
    sway_axis: np.ndarray = field(default_factory=lambda: np.array([0.0, 1.0, 0.0]))
    # Vacuum time at a perfect seal that breaks the stem, seconds (seeded per apple).
    stem_hold_s: float = 0.5

    def __post_init__(self) -> None:
        self.centre_m = np.array(self.rest_m, dtype=np.float64)


# Gala-like reds and a few blush-yellows, as base colours for the shaded spheres.
_PALETTE: tuple[tuple[int, int, int], ...] = (
    (178, 34, 34),
    (196, 48, 40),
    (160, 30, 45),
    (205, 70, 50),
    (185, 60, 30),
    (215, 120, 50),
)


@dataclass(slots=True)
class Scene:
    """All apples of the current tree section."""

    apples: list[Apple]

    def on_tree(self) -> list[Apple]:
        return [a for a in self.apples if a.state is AppleState.ON_TREE]


def generate_scene(config: SceneConfig, rng: np.random.Generator, first_id: int = 0) -> Scene:
    """Apples scattered over the canopy box, at least ``min_spacing_m`` apart (best effort)."""
    lo = np.array([config.x_min_m, config.y_min_m, config.z_min_m])
    hi = np.array([config.x_max_m, config.y_max_m, config.z_max_m])
    apples: list[Apple] = []
    tries = 0
    while len(apples) < config.apples and tries < config.apples * 200:
        tries += 1
        centre = lo + (hi - lo) * rng.random(3)
        if any(np.linalg.norm(centre - a.rest_m) < config.min_spacing_m for a in apples):
            continue
        radius = float(rng.uniform(config.radius_min_m, config.radius_max_m))
        colour = _PALETTE[int(rng.integers(len(_PALETTE)))]
        apples.append(Apple(first_id + len(apples), centre, radius, colour))
    # Drawn after the placement so that the positions depend only on the placement draws.
    for apple in apples:
        axis = np.array([0.3 * rng.standard_normal(), 1.0, 0.3 * rng.standard_normal()])
        apple.sway_axis = axis / np.linalg.norm(axis)
        apple.sway_phase_rad = float(rng.uniform(0.0, 2.0 * np.pi))
        if rng.random() < config.sway_fraction:
            apple.sway_amplitude_m = config.sway_amplitude_m * apple.sway_axis
            apple.sway_hz = config.sway_hz * float(rng.uniform(0.8, 1.25))
        apple.stem_hold_s = config.stem_hold_median_s * float(
            np.exp(config.stem_hold_sigma * rng.standard_normal())
        )
    return Scene(apples)
