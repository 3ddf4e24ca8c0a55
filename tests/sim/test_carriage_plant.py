"""The pneumatic carriage: S2 set-point settling and steady error, valve volts, the BTL6."""

from __future__ import annotations

import statistics

import pytest
from sim_helpers import make_config, quiet_world

CFG = make_config().sim.carriage


def _settled(world_trace: list[tuple[float, float]], tolerance_m: float) -> float:
    """The time after which the carriage stays within ``tolerance_m`` of where it ends."""
    final = world_trace[-1][1]
    return next(t for t, x in reversed(world_trace) if abs(x - final) > tolerance_m)


@pytest.mark.parametrize(("command", "paper"), [(0.1, 0.111), (0.2, 0.208), (0.3, 0.311)])
def test_set_point_settles_within_a_second_with_the_papers_steady_error(
    command: float, paper: float
) -> None:
    world = quiet_world()
    world.pulse_board.set_valve_setpoint(command)
    world.advance_to(2.0)
    trace = [(s.t_s, s.carriage_m) for s in world.trace]
    final = trace[-1][1]
    # The paper measured 0.111 / 0.208 / 0.311 m: an overrun of about 1 cm, never short.
    assert final - command == pytest.approx(paper - command, abs=0.005)
    assert final > command
    assert _settled(trace, 0.002) < 1.0
    assert world.carriage.speed_m_s == 0.0


def test_full_stroke_settles_within_about_a_second() -> None:
    world = quiet_world()
    world.pulse_board.set_valve_setpoint(0.58)
    world.advance_to(2.5)
    trace = [(s.t_s, s.carriage_m) for s in world.trace]
    assert _settled(trace, 0.002) < 1.1
    assert 0.58 < trace[-1][1] <= 0.61
    # And back: the steady error is in the direction of travel.
    world.pulse_board.set_valve_setpoint(0.05)
    world.advance_to(5.0)
    assert world.carriage.position_m < 0.05


def test_a_set_point_inside_the_dead_band_does_not_move_the_carriage() -> None:
    world = quiet_world()
    world.pulse_board.set_valve_setpoint(0.2)
    world.advance_to(2.0)
    here = world.carriage.position_m
    world.pulse_board.set_valve_setpoint(here - 0.5 * CFG.s2_deadband_m)
    world.advance_to(3.0)
    assert world.carriage.position_m == here


def test_valve_volts_set_a_speed_beyond_the_dead_band_around_the_null() -> None:
    world = quiet_world()
    board = world.pulse_board
    board.set_valve_volts(CFG.null_v + 0.8 * CFG.volts_deadband_v)
    world.advance_to(0.5)
    assert world.carriage.position_m == 0.0
    board.set_valve_volts(CFG.null_v + 2.0)
    world.advance_to(0.8)
    expected = (2.0 - CFG.volts_deadband_v) * CFG.speed_per_volt_m_s
    assert world.carriage.speed_m_s == pytest.approx(expected)
    board.set_valve_volts(CFG.null_v + 10.0)  # far beyond: the flow limit
    world.advance_to(0.95)
    assert world.carriage.speed_m_s == pytest.approx(CFG.max_speed_m_s)
    board.valve_hold()
    world.advance_to(1.2)
    assert world.carriage.speed_m_s == 0.0


def test_transducer_reads_the_carriage_with_noise_in_resolution_steps() -> None:
    world = quiet_world()
    world.pulse_board.set_valve_setpoint(0.25)
    world.advance_to(2.0)
    truth = world.carriage.position_m
    readings = [world.pulse_board.read_transducer_m() for _ in range(400)]
    step = CFG.transducer_resolution_m
    assert all(abs(r / step - round(r / step)) < 1e-6 for r in readings)
    assert statistics.fmean(readings) == pytest.approx(truth, abs=0.0002)
    assert 0.0 < statistics.pstdev(readings) < 3 * (CFG.transducer_noise_m + step)
    assert len(set(readings)) > 1
