"""The separation detector on the simulated vacuum's pressure sensor: it fires on the dip and
recovery of a stem letting go, soon after it, and never on a seal that holds, a seal pulled off
or the vacuum building up."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from harvestd.config import HarvestdConfig
from harvestd.drivers.sim.world import World
from harvestd.separation import SeparationDetector
from tests.sim.sim_helpers import place_apple, quiet_world

RULES = HarvestdConfig().pick.detach
PERIOD_S = HarvestdConfig().control.period_s


def _detector() -> SeparationDetector:
    return SeparationDetector(
        RULES.separation_dip_kpa, RULES.separation_rise_kpa, RULES.separation_hold_s, RULES.held_kpa
    )


def _watch(world: World, until_s: float) -> float | None:
    """Vacuum on at 0; sample the sensor every control period up to ``until_s``: when the
    detector fired (loop s), None if it did not."""
    detector = _detector()
    world.pulse_board.set_vacuum(True)
    for k in range(1, math.floor(until_s / PERIOD_S) + 1):
        t = k * PERIOD_S
        world.advance_to(t)
        if detector.update(t, world.pulse_board.read_vacuum_kpa()):
            return detector.separated_s
    return None


def _event_s(world: World, kind: str) -> float | None:
    return next((e.t_s for e in world.vacuum.events if e.kind == kind), None)


@pytest.mark.parametrize("stem_hold_s", [0.15, 0.3, 0.5, 0.9])
@pytest.mark.parametrize("lateral_m", [0.0, 0.015])
@pytest.mark.parametrize("release", ["hold_and_return", "tube"])
def test_it_fires_soon_after_the_stem_lets_go(
    stem_hold_s: float, lateral_m: float, release: str
) -> None:
    """On the paper's end-effector the apple seats at the mouth; through the tube it goes on
    down the tube, which it closes on its way: the same dip, the same recovery."""
    world = quiet_world(f"pick: {{release: {release}}}\n")
    place_apple(world, stem_hold_s=stem_hold_s, lateral_m=lateral_m)
    fired = _watch(world, 3.0)
    let_go = _event_s(world, "detach")
    assert let_go is not None
    assert fired is not None
    assert let_go < fired < let_go + 0.2  # never before it; the dip alone lasts 0.06 s


def test_a_seal_that_holds_is_not_a_separation() -> None:
    world = quiet_world()
    place_apple(world, stem_hold_s=100.0)
    assert _watch(world, 3.0) is None
    assert _event_s(world, "seal") is not None
    assert _event_s(world, "detach") is None


def test_a_seal_pulled_off_is_not_a_separation() -> None:
    world = quiet_world()
    place_apple(world, stem_hold_s=100.0)
    world.faults.inject("apple-sway", amplitude_m=0.06, hz=2.0)  # swings out of the mouth
    assert _watch(world, 3.0) is None
    assert _event_s(world, "pulled_off") is not None
    assert _event_s(world, "detach") is None


def test_an_open_tube_is_not_a_separation() -> None:
    world = quiet_world()
    world.replace_apples([])
    assert _watch(world, 2.0) is None


@given(
    st.floats(0.5, 12.0),
    st.floats(0.03, 0.5),
    st.floats(0.0, 0.1),
    st.integers(0, 2**32 - 1),
)
def test_noise_on_a_rise_or_a_fall_never_fires(
    level_kpa: float, tau_s: float, noise_kpa: float, seed: int
) -> None:
    """A first-order rise to a level, then a fall to the open tube's 1 kPa (a slip), with
    Gaussian noise up to twice the simulated sensor's: no dip-and-recovery, no firing."""
    rng = np.random.default_rng(seed)
    detector = _detector()
    t = np.arange(1, 601) * PERIOD_S
    rise = level_kpa * (1.0 - np.exp(-t / tau_s))
    fall = 1.0 + (rise[-1] - 1.0) * np.exp(-t / 0.08)
    for i, kpa in enumerate(np.concatenate([rise, fall])):
        noisy = float(kpa + noise_kpa * rng.standard_normal())
        assert not detector.update((i + 1) * PERIOD_S, noisy)


def test_a_seal_lost_and_formed_again_is_not_a_separation() -> None:
    detector = SeparationDetector(1.5, 1.0, 0.0, 4.0)
    trace = [11.0, 9.0, 6.0, 3.0, 1.2, 1.0, 3.0, 6.0, 9.0, 11.0, 11.0]
    assert not any(detector.update(i * 0.005, kpa) for i, kpa in enumerate(trace))


def test_the_recovery_must_hold_unbroken() -> None:
    detector = SeparationDetector(1.5, 1.0, 0.25, 4.0)  # samples 1/8 s apart: exact in binary
    trace = [11.0, 9.0, 8.0, 9.2, 8.5, 9.1, 9.3, 9.5, 9.6]
    fired = [detector.update(i / 8, kpa) for i, kpa in enumerate(trace)]
    # The dip at 1/8 (2 kPa under the peak), the trough 8.0; the rise at 3/8 breaks at 4/8;
    # the one from 5/8 has held 0.25 s at 7/8.
    assert fired == [False] * 7 + [True, True]
    assert (detector.dip_s, detector.separated_s) == (1 / 8, 7 / 8)
    assert detector.update(9 / 8, 1.0)  # seen stays seen


def test_a_repeated_sample_counts_once() -> None:
    detector = SeparationDetector(1.5, 1.0, 0.0, 4.0)
    assert not detector.update(0.0, 11.0)
    assert not detector.update(0.005, 8.0)
    assert not detector.update(0.005, 9.5)  # the same stamp: the same reading, ignored
    assert detector.update(0.01, 9.5)


def test_a_sample_that_came_late_is_ignored() -> None:
    """Two reads in flight can answer out of order: the older reading says nothing new, and it
    neither raises nor counts (here, as the rise it would otherwise complete)."""
    detector = SeparationDetector(1.5, 1.0, 0.0, 4.0)
    assert not detector.update(0.0, 11.0)
    assert not detector.update(0.010, 8.0)
    assert not detector.update(0.005, 9.5)  # taken before the last
    assert detector.update(0.015, 9.5)


@pytest.mark.parametrize(
    ("args", "named"),
    [
        ((0.0, 1.0, 0.02, 4.0), "dip_kpa"),
        ((1.5, math.nan, 0.02, 4.0), "rise_kpa"),
        ((1.5, 1.0, -0.01, 4.0), "hold_s"),
        ((1.5, 1.0, 0.02, -4.0), "floor_kpa"),
    ],
)
def test_bad_thresholds_are_named(args: tuple[float, float, float, float], named: str) -> None:
    with pytest.raises(ValueError, match=named):
        SeparationDetector(*args)


def test_bad_samples_are_named() -> None:
    detector = _detector()
    with pytest.raises(ValueError, match="not a number of kPa"):
        detector.update(0.0, math.nan)
    with pytest.raises(ValueError, match="not a number of seconds"):
        detector.update(math.inf, 5.0)
