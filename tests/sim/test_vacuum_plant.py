"""The vacuum: capture distance, pressure signatures of seal / detach / slip, detach rates
against the paper's, carrying and releasing."""

from __future__ import annotations

import math

import numpy as np
import pytest
from sim_helpers import place_apple, quiet_world

from harvestd.drivers.sim.scene import AppleState
from harvestd.drivers.sim.vacuum import approach_error
from harvestd.drivers.sim.world import World

SEAL_KPA = 6.0  # pick.detach.seal_kpa's default: what the pick cycle calls a seal


def kinds(world: World) -> list[str]:
    return [e.kind for e in world.vacuum.events]


def pressure_between(world: World, t0: float, t1: float) -> list[float]:
    return [s.vacuum_kpa for s in world.trace if t0 <= s.t_s < t1]


def test_approach_error_is_lateral_offset_and_stand_off() -> None:
    axis = (1.0, 0.0, 0.0)
    assert approach_error((0, 0, 0), axis, (0.05, 0, 0), 0.04) == pytest.approx(0.01)
    assert approach_error((0, 0, 0), axis, (0.02, 0.01, 0), 0.04) == pytest.approx(0.01)
    assert approach_error((0, 0, 0), axis, (0.07, 0.01, 0), 0.04) == pytest.approx(
        math.hypot(0.03, 0.01)
    )
    assert approach_error((0, 0, 0), axis, (-0.06, 0, 0), 0.04) == math.inf


@pytest.mark.parametrize(
    ("lateral", "standoff", "seals"),
    [(0.0, 0.015, True), (0.0, 0.025, False), (0.015, 0.0, True), (0.03, 0.0, False)],
)
def test_a_seal_forms_only_within_the_capture_distance(
    lateral: float, standoff: float, seals: bool
) -> None:
    world = quiet_world()
    place_apple(world, lateral_m=lateral, standoff_m=standoff, stem_hold_s=100.0)
    world.pulse_board.set_vacuum(True)
    world.advance_to(1.0)
    assert (world.vacuum.seal is not None) is seals
    peak = max(pressure_between(world, 0.0, 1.0))
    if seals:
        assert kinds(world) == ["seal"]
        assert peak > SEAL_KPA
    else:
        assert kinds(world) == []
        assert peak < 0.5 * SEAL_KPA  # an open tube: air flows, little vacuum


def test_pressure_tells_seal_detach_and_slip_apart() -> None:
    world = quiet_world()
    place_apple(world, stem_hold_s=0.4)
    world.pulse_board.set_vacuum(True)
    world.advance_to(1.5)
    events = {e.kind: e.t_s for e in world.vacuum.events}
    assert list(events) == ["seal", "detach"]
    before = pressure_between(world, events["detach"] - 0.05, events["detach"])
    dip = pressure_between(world, events["detach"], events["detach"] + 0.1)
    held = pressure_between(world, 1.3, 1.5)
    assert min(before) > SEAL_KPA  # seal: the rise
    assert min(dip) < min(before) - 2.0  # detach: a short dip as the apple seats ...
    assert min(held) > max(before) - 0.5  # ... then the seated level
    world.faults.inject("seal-leak", leak_fraction=0.0, slip_rate_per_s=100.0)
    world.advance_to(2.5)
    assert kinds(world)[-1] == "slip"
    t_slip = world.vacuum.events[-1].t_s
    after = pressure_between(world, t_slip + 0.4, t_slip + 0.6)
    assert max(after) < 0.5 * SEAL_KPA  # slip: back down to the open tube's level
    assert world.vacuum.seal is None


def test_released_at_home_is_harvested_and_elsewhere_dropped() -> None:
    for carriage_m, outcome in ((0.0, AppleState.HARVESTED), (0.3, AppleState.DROPPED)):
        world = quiet_world()
        apple = place_apple(world, stem_hold_s=0.2)
        board = world.pulse_board
        board.set_vacuum(True)
        world.advance_to(1.0)
        assert apple.state is AppleState.HELD
        board.set_valve_setpoint(carriage_m)
        world.advance_to(2.5)
        assert apple.state is AppleState.HELD
        mouth = world.tube_mouth_m()
        centre = world.scene.apples[0].centre_m
        # Carried at the mouth: one radius ahead of it along the tube (tilt and pan are 0).
        assert centre == pytest.approx([mouth.x_m + apple.radius_m, mouth.y_m, mouth.z_m])
        board.set_vacuum(False)
        world.advance_to(3.5)
        assert apple.state is outcome
        assert kinds(world)[-1] == outcome.value


def test_pulling_an_attached_apple_pulls_it_out_of_the_mouth_or_breaks_the_stem() -> None:
    for stem_s, outcome in ((20.0, "pulled_off"), (0.9, "detach")):
        world = quiet_world()
        world.carriage.position_m = 0.3
        apple = place_apple(world, stem_hold_s=stem_s)
        rest = apple.rest_m.copy()
        board = world.pulse_board
        board.set_vacuum(True)
        world.advance_to(0.6)
        assert kinds(world) == ["seal"]
        board.set_valve_setpoint(0.15)  # the carriage pulls back: the stem stretches
        world.advance_to(1.2)
        assert kinds(world) == ["seal", outcome]
        if outcome == "pulled_off":
            assert apple.state is AppleState.ON_TREE
            assert world.scene.apples[0].centre_m == pytest.approx(rest)


def _detach_rate(yaml: str, trials: int) -> float:
    """The paper's pick: < 2 cm approach, vacuum for 1 s, return home, release."""
    picked = 0
    rng = np.random.default_rng(7)
    for trial in range(trials):
        world = quiet_world(f"sim:\n  seed: {trial}\n" + yaml)
        world.carriage.position_m = 0.3
        stem = world.scene.apples[0].stem_hold_s  # seeded from the scene's generator
        error = 0.02 * math.sqrt(rng.random())  # uniform over the disc of radius 2 cm
        apple = place_apple(world, lateral_m=error, stem_hold_s=stem)
        board = world.pulse_board
        board.set_vacuum(True)
        world.advance_to(1.0)
        board.set_valve_setpoint(0.0)
        world.advance_to(2.2)
        board.set_vacuum(False)
        world.advance_to(2.8)
        picked += apple.state is AppleState.HARVESTED
    return picked / trials


def test_field_stems_detach_about_the_papers_eighty_percent() -> None:
    field = "  scene: {stem_hold_median_s: 0.9, stem_hold_sigma: 0.5}\n"
    assert 0.68 <= _detach_rate(field, 60) <= 0.92


def test_default_lab_stems_detach_like_the_papers_sixty_of_sixty() -> None:
    assert _detach_rate("", 60) >= 59 / 60


def test_vacuum_off_releases_an_attached_apple_back_to_the_tree() -> None:
    world = quiet_world()
    apple = place_apple(world, stem_hold_s=50.0)
    world.pulse_board.set_vacuum(True)
    world.advance_to(0.5)
    world.pulse_board.set_vacuum(False)
    world.advance_to(1.5)
    assert kinds(world) == ["seal", "released_on_tree"]
    assert apple.state is AppleState.ON_TREE
    assert world.vacuum.pressure_kpa == 0.0


@pytest.mark.parametrize(("standoff", "seals"), [(0.015, True), (0.025, False)])
def test_the_seal_follows_the_tube_mouth_at_any_pan_and_tilt(standoff: float, seals: bool) -> None:
    world = quiet_world()
    world.pan.joint_rad, world.tilt.joint_rad = 0.2, -0.15
    world.pan.shaft_rad = 0.2 * world.pan.gear_ratio  # consistent: the axis stays at rest
    world.tilt.shaft_rad = -0.15 * world.tilt.gear_ratio
    world.pan.received = round(world.pan.shaft_rad / world.pan.rad_per_pulse)
    world.tilt.received = round(world.tilt.shaft_rad / world.tilt.rad_per_pulse)
    world.pan.shaft_rad = world.pan.received * world.pan.rad_per_pulse
    world.tilt.shaft_rad = world.tilt.received * world.tilt.rad_per_pulse
    place_apple(world, standoff_m=standoff, stem_hold_s=100.0)
    world.pulse_board.set_vacuum(True)
    world.advance_to(0.5)
    assert (world.vacuum.seal is not None) is seals
