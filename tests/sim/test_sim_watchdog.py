"""The plant's pulse board watchdog: silence for watchdog_ms makes it safe, a new frame re-arms
it. (An idle link kept alive, and a lost one tripping it, are in the contract suite.)"""

from __future__ import annotations

import pytest
from sim_helpers import make_config

from harvestd.drivers.sim.world import World


@pytest.mark.parametrize("safe_state", ["off", "on"])
def test_silence_stops_pulses_holds_the_valve_and_makes_the_vacuum_safe(safe_state: str) -> None:
    config = make_config(f"pick: {{vacuum: {{safe_state: '{safe_state}'}}}}\n")
    watchdog_s = config.drivers.link.watchdog_ms / 1000.0
    world = World(config)
    board = world.pulse_board
    board.set_step_rates(4000.0, -4000.0)
    board.set_valve_volts(8.0)
    board.set_vacuum(safe_state == "off")
    world.advance_to(0.05)
    last_frame = world.now_s
    board.read_vacuum_kpa()  # any frame re-arms it
    world.advance_to(1.0)
    pulsing = [s for s in world.trace if s.pan_pulse_hz != 0.0]
    stopped_at = pulsing[-1].t_s + world.dt_s
    assert stopped_at == pytest.approx(last_frame + watchdog_s, abs=1.5 * world.dt_s)
    assert world.pan.pulse_hz == world.tilt.pulse_hz == 0.0
    assert world.carriage.speed_m_s == 0.0
    assert world.vacuum.on is (safe_state == "on")
    assert board.watchdog_trips == 1
    board.set_step_rates(100.0, 0.0)  # a new command re-arms and is obeyed
    world.advance_to(1.01)
    assert world.pan.pulse_hz != 0.0
