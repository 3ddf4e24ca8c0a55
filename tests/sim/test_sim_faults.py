"""Each named fault changes the plant the way the real failure would, and never makes the
simulator itself raise."""

from __future__ import annotations

import asyncio

import pytest
from pydantic import ValidationError
from sim_helpers import make_config, place_apple, quiet_world

from harvestd import clock
from harvestd.config.sim import FAULT_NAMES
from harvestd.drivers.sim.camera import SimCamera
from harvestd.drivers.sim.world import World
from harvestd.errors import DeviceTimeout


def test_a_scheduled_fault_is_active_only_in_its_window() -> None:
    world = quiet_world("sim:\n  faults:\n    - {name: air-loss, start_s: 1.0, duration_s: 1.0}\n")
    world.pulse_board.set_valve_setpoint(0.4)
    world.advance_to(0.99)
    assert not world.faults.active("air-loss")
    at_loss = world.carriage.position_m
    assert at_loss == pytest.approx(0.41, abs=0.01)
    world.advance_to(1.5)
    assert world.faults.active("air-loss")
    world.pulse_board.set_valve_setpoint(0.2)  # ignored: no air to move it
    world.advance_to(1.99)
    sag = make_config().sim.carriage.air_loss_sag_m_s
    assert world.carriage.position_m == pytest.approx(at_loss + sag * 0.95, abs=0.003)
    world.advance_to(3.5)
    assert not world.faults.active("air-loss")
    assert world.carriage.position_m == pytest.approx(0.19, abs=0.01)  # follows again


def test_ended_faults_are_forgotten_and_live_ones_kept() -> None:
    """A long run injects thousands of faults: the ended ones must not pile up, and forgetting
    them must not touch one still active or one scheduled for later."""
    world = quiet_world("sim:\n  faults:\n    - {name: air-loss, start_s: 900.0}\n")
    world.faults.inject("valve-stuck")  # active until cleared
    for k in range(2000):
        world.advance_to(0.4 * k)
        world.faults.inject("seal-leak", duration_s=0.2)
    world.advance_to(800.0)
    assert world.faults.active_names() == ["valve-stuck"]
    assert world.faults.next_change_after(800.0) == 900.0
    world.advance_to(900.5)
    assert world.faults.active_names() == ["air-loss", "valve-stuck"]  # declared order
    assert len(world.faults._entries) <= 3  # the live two and the last seal leak


def test_valve_stuck_keeps_the_flow_it_had() -> None:
    world = quiet_world()
    board = world.pulse_board
    board.set_valve_volts(7.0)
    world.advance_to(0.3)
    speed = world.carriage.speed_m_s
    assert speed > 0.3
    world.faults.inject("valve-stuck")
    board.valve_hold()
    world.advance_to(0.5)
    assert world.carriage.speed_m_s == pytest.approx(speed)
    world.faults.clear("valve-stuck")
    board.valve_hold()
    world.advance_to(0.8)
    assert world.carriage.speed_m_s == 0.0


def test_vacuum_fail_makes_no_vacuum_and_no_seal() -> None:
    world = quiet_world()
    place_apple(world, stem_hold_s=0.2)
    world.faults.inject("vacuum-fail")
    world.pulse_board.set_vacuum(True)
    world.advance_to(1.0)
    assert world.vacuum.pressure_kpa == 0.0
    assert world.vacuum.seal is None


def test_vacuum_fail_drops_a_held_apple() -> None:
    world = quiet_world()
    world.carriage.position_m = 0.3
    apple = place_apple(world, stem_hold_s=0.2)
    world.pulse_board.set_vacuum(True)
    world.advance_to(1.0)
    world.faults.inject("vacuum-fail")
    world.advance_to(1.5)
    assert apple.state.value == "dropped"


def test_seal_leak_lowers_the_sealed_vacuum() -> None:
    levels = []
    for leak in (None, 0.6):
        world = quiet_world()
        place_apple(world, stem_hold_s=100.0)
        if leak is not None:
            world.faults.inject("seal-leak", leak_fraction=leak)
        world.pulse_board.set_vacuum(True)
        world.advance_to(1.0)
        assert world.vacuum.seal is not None
        levels.append(world.vacuum.pressure_kpa)
    assert levels[1] == pytest.approx(levels[0] * 0.4, rel=0.02)
    assert levels[1] < make_config().pick.detach.seal_kpa


def test_apple_sway_moves_the_apples() -> None:
    world = quiet_world()
    apple = world.scene.apples[0]
    still = [world.scene.apples[0].centre_m.copy()]
    world.advance_to(0.3)
    still.append(world.scene.apples[0].centre_m.copy())
    assert (still[0] == still[1]).all()  # default scene: nothing sways
    world.faults.inject("apple-sway", amplitude_m=0.05, hz=1.0)
    offsets = []
    for i in range(1, 21):
        world.advance_to(0.3 + 0.05 * i)
        offsets.append(float(((world.scene.apples[0].centre_m - apple.rest_m) ** 2).sum() ** 0.5))
    assert max(offsets) == pytest.approx(0.05, abs=0.005)
    assert min(offsets) < 0.02


def test_camera_timeout_makes_capture_time_out() -> None:
    cfg = make_config()

    async def main() -> float:
        loop = asyncio.get_running_loop()
        world = World(cfg, start_s=loop.time())
        async with SimCamera(world, cfg) as camera:
            await camera.capture()
            world.faults.inject("camera-timeout")
            t0 = loop.time()
            with pytest.raises(DeviceTimeout):
                await camera.capture()
            return loop.time() - t0

    assert clock.run(main(), realtime=False) == pytest.approx(cfg.camera.capture_timeout_s)


def test_every_fault_at_once_never_makes_the_plant_raise() -> None:
    world = quiet_world()
    for name in FAULT_NAMES:
        world.faults.inject(name)
    board = world.pulse_board
    board.set_step_rates(5000.0, -5000.0)
    board.set_valve_setpoint(0.3)
    board.set_vacuum(True)
    world.advance_to(2.0)
    board.move_to_counts(100, 100)
    board.read_transducer_m()
    board.read_vacuum_kpa()
    world.counter_board.read_counts()
    world.advance_to(3.0)
    assert set(world.faults.active_names()) == set(FAULT_NAMES)
    for name in FAULT_NAMES:
        world.faults.clear(name)
    assert world.faults.active_names() == []


def test_unknown_faults_and_bad_parameters_are_refused() -> None:
    world = quiet_world()
    with pytest.raises(ValueError, match="unknown fault"):
        world.faults.inject("gremlins")
    with pytest.raises(ValidationError):
        world.faults.inject("lost-steps", fraction=2.0)
    with pytest.raises(ValidationError):
        world.faults.inject("link-loss", board="camera")


def test_a_fault_ends_even_when_its_end_and_the_substep_clock_differ_in_the_last_bits() -> None:
    """start + duration and k * dt are computed differently: at the substep of the end the
    two may differ by 1e-13 s, and the fault must end there, not stay on for good."""
    world = quiet_world()
    world.advance_to(901.931)
    world.faults.inject("valve-stuck", duration_s=2.95)  # ends at 904.8810000000001
    assert world.carriage.stuck
    world.advance_to(905.5)
    assert world.faults.active_names() == []
    assert not world.carriage.stuck
