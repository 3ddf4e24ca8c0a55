"""The through-tube end-effector (``pick.release: tube``): a detached apple travels down the
tube to the bin in its transit time, closing the tube meanwhile; ``tube-blocked`` stops it
there; the bin counter counts what arrives, either way of releasing."""

from __future__ import annotations

import pytest
from sim_helpers import place_apple, quiet_world

from harvestd.config import parse_config
from harvestd.drivers.sim.scene import AppleState
from harvestd.drivers.sim.world import World
from harvestd.errors import ConfigError

TUBE = "pick:\n  release: tube\n"
HELD_KPA = 4.0  # pick.detach.held_kpa's default: below it the pick cycle calls the tube clear


def _event_s(world: World, kind: str) -> float:
    return next(e.t_s for e in world.vacuum.events if e.kind == kind)


def _kpa_at(world: World, t_s: float) -> float:
    return next(s.vacuum_kpa for s in world.trace if s.t_s >= t_s)


def test_a_detached_apple_goes_down_the_tube_to_the_bin_in_its_transit_time() -> None:
    world = quiet_world(TUBE)
    cfg = world.config.sim.vacuum
    apple = place_apple(world, stem_hold_s=0.3)
    world.pulse_board.set_vacuum(True)
    world.advance_to(0.8)
    detached = _event_s(world, "detach")
    assert apple.state is AppleState.IN_TUBE
    assert world.vacuum.seal is None  # it left the mouth
    world.advance_to(3.0)
    arrived = _event_s(world, "harvested")
    assert apple.state is AppleState.HARVESTED
    assert world.bin_count == 1
    transit = arrived - detached
    assert cfg.transit_s - cfg.transit_spread_s <= transit <= cfg.transit_s + cfg.transit_spread_s
    # The sensor: the apple in the tube keeps it closed, the mouth open; in the bin, clear.
    assert _kpa_at(world, detached + 0.8 * transit) > HELD_KPA
    assert _kpa_at(world, arrived + 0.3) < HELD_KPA
    assert world.vacuum.seal is None


def test_transit_times_spread_by_seed_within_their_bounds() -> None:
    transits = set()
    for seed in range(6):
        world = quiet_world(TUBE + f"sim:\n  seed: {seed}\n")
        place_apple(world, stem_hold_s=0.3)
        world.pulse_board.set_vacuum(True)
        world.advance_to(3.0)
        transits.add(round(_event_s(world, "harvested") - _event_s(world, "detach"), 3))
    assert len(transits) > 3  # a spread, not one fixed time


def test_a_blocked_tube_holds_the_apple_and_stays_closed_until_the_fault_ends() -> None:
    world = quiet_world(TUBE)
    apple = place_apple(world, stem_hold_s=0.3)
    world.faults.inject("tube-blocked")
    world.pulse_board.set_vacuum(True)
    world.advance_to(4.0)
    assert apple.state is AppleState.IN_TUBE
    assert world.bin_count == 0
    assert _kpa_at(world, 3.9) > HELD_KPA  # closed, with nothing at the mouth
    assert world.vacuum.seal is None
    world.faults.clear("tube-blocked")
    world.advance_to(5.0)
    assert apple.state is AppleState.HARVESTED
    assert world.bin_count == 1


def test_the_paper_s_tube_holds_the_apple_at_the_mouth_and_the_bin_counts_it_at_home() -> None:
    world = quiet_world()  # hold_and_return: the mouth is home
    apple = place_apple(world, stem_hold_s=0.3)
    world.pulse_board.set_vacuum(True)
    world.advance_to(1.0)
    assert apple.state is AppleState.HELD
    assert world.vacuum.transit is None
    world.pulse_board.set_vacuum(False)
    world.advance_to(1.5)
    assert apple.state is AppleState.HARVESTED
    assert world.bin_count == 1


def test_a_transit_spread_as_long_as_the_transit_is_refused_by_name() -> None:
    with pytest.raises(ConfigError, match="transit_spread_s"):
        parse_config("sim:\n  vacuum:\n    transit_s: 0.2\n    transit_spread_s: 0.2\n", "<t>")


def test_tube_release_without_a_pressure_sensor_is_refused_by_name() -> None:
    yaml = TUBE + "  vacuum:\n    pressure_sensor_fitted: false\n"
    with pytest.raises(ConfigError, match="pressure_sensor_fitted"):
        parse_config(yaml, "<t>")
