"""Servo axes: quantised pulse rates, latency, ClearPath lag, backlash, and what the counter
sees versus where the shaft and the joint are."""

from __future__ import annotations

import asyncio
import math

import pytest
from sim_helpers import make_config, quiet_world

from harvestd import clock
from harvestd.drivers.sim.devices import SimCounter, SimServos
from harvestd.drivers.sim.servo import PAN_TIMER, TILT_TIMER, PulseTimer, producible_rate, uno_rate
from harvestd.drivers.sim.world import World

CFG = make_config()
CPR_PAN = CFG.arm.pan.counts_per_rad
CPR_TILT = CFG.arm.tilt.counts_per_rad
TICK_HZ = CFG.sim.servos.timer_hz / CFG.sim.servos.timer_prescaler
HALF_BACKLASH_PAN = math.radians(CFG.sim.servos.pan_backlash_deg) / 2.0


def test_producible_rate_is_a_whole_number_of_timer_ticks() -> None:
    assert producible_rate(40000.0, TICK_HZ, 65536, 50000.0) == 40000.0
    assert producible_rate(39000.0, TICK_HZ, 65536, 50000.0) == pytest.approx(TICK_HZ / 51)
    assert producible_rate(-39000.0, TICK_HZ, 65536, 50000.0) == pytest.approx(-TICK_HZ / 51)
    assert producible_rate(90000.0, TICK_HZ, 65536, 50000.0) == 50000.0  # capped
    assert producible_rate(20.0, TICK_HZ, 65536, 50000.0) == 0.0  # slower than a full period
    assert producible_rate(40.0, TICK_HZ, 65536, 50000.0) == pytest.approx(TICK_HZ / 50000)


def test_constant_velocity_moves_the_joint_after_the_latency_at_the_quantised_rate() -> None:
    async def main() -> tuple[World, float, int]:
        loop = asyncio.get_running_loop()
        world = World(CFG, start_s=loop.time())
        async with SimServos(world, CFG) as servos, SimCounter(world, CFG) as counter:
            await asyncio.sleep(0.1)
            t0 = loop.time()
            await servos.set_velocity(0.2, 0.0)
            await asyncio.sleep(1.0)
            await servos.stop()
            await asyncio.sleep(0.5)
            reading = await counter.read()
        return world, t0, reading.pan_counts

    world, t0, counts = clock.run(main(), realtime=False)
    latency = CFG.sim.link.command_latency_s
    spread = CFG.sim.link.command_latency_spread_s  # the link's jitter (on by default)
    dt = CFG.sim.substep_s
    requested = round(0.2 * CPR_PAN)  # the board takes whole steps a second
    rate = uno_rate(requested, PAN_TIMER, 50000.0)  # pan: Timer1, as the firmware
    assert rate != requested  # the timer cannot make the exact rate
    samples = list(world.trace)
    pulsing = [s for s in samples if s.pan_pulse_hz != 0.0]
    assert pulsing
    # The pulses start one latency (and at most its spread) after the command, run at the
    # quantised rate and stop one latency after the stop, about 1 s later.
    assert t0 + latency - 1e-9 <= pulsing[0].t_s - dt <= t0 + latency + spread + 1e-9
    assert all(s.pan_pulse_hz == rate for s in pulsing)
    assert [s.t_s for s in pulsing] == [
        s.t_s for s in samples if pulsing[0].t_s <= s.t_s <= pulsing[-1].t_s
    ]
    assert len(pulsing) * dt == pytest.approx(1.0, abs=spread + 0.002)
    # Every pulse counted; the joint settles one half backlash short of the counted angle (it
    # was driven forward).
    assert abs(counts - rate * dt * len(pulsing)) <= 1
    assert world.pan.joint_rad == pytest.approx(counts / CPR_PAN - HALF_BACKLASH_PAN, abs=1e-6)
    assert world.tilt.joint_rad == 0.0


def test_shaft_lags_the_counted_pulses_while_moving() -> None:
    world = quiet_world()
    world.pulse_board.set_step_rates(2000.0, 0.0)
    world.advance_to(0.5)
    rate = world.pan.pulse_hz
    counted_angle = world.pan.counted / CPR_PAN
    lag = rate * CFG.sim.servos.follow_lag_s / CPR_PAN
    assert counted_angle - world.pan.joint_rad == pytest.approx(lag + HALF_BACKLASH_PAN, rel=0.05)
    # The counter counts what was generated, exactly.
    assert world.pan.counted == world.pan.generated == world.pan.received


def test_backlash_shows_on_reversal() -> None:
    world = quiet_world()
    board = world.pulse_board
    board.set_step_rates(2000.0, 0.0)
    world.advance_to(0.5)
    board.stop_pulses()
    world.advance_to(0.8)
    forward_gap = world.pan.counted / CPR_PAN - world.pan.joint_rad
    assert forward_gap == pytest.approx(HALF_BACKLASH_PAN, abs=1e-9)
    joint_at_reversal = world.pan.joint_rad
    t_rev = world.now_s
    board.set_step_rates(-2000.0, 0.0)
    world.advance_to(1.3)
    board.stop_pulses()
    world.advance_to(1.6)
    after = [s for s in world.trace if s.t_s > t_rev]
    first_move = next(s for s in after if s.pan_joint_rad != joint_at_reversal)
    # Up to that instant the shaft crossed the whole backlash with the joint standing still.
    shaft_before = [s for s in after if s.t_s < first_move.t_s]
    travel = sum(-s.pan_shaft_rad_s * CFG.sim.substep_s for s in shaft_before)
    backlash_motor = 2.0 * HALF_BACKLASH_PAN * CFG.arm.pan.gear_ratio
    assert travel == pytest.approx(backlash_motor, rel=0.15)
    reverse_gap = world.pan.counted / CPR_PAN - world.pan.joint_rad
    assert reverse_gap == pytest.approx(-HALF_BACKLASH_PAN, abs=1e-9)


def test_lost_steps_leave_the_shaft_short_of_the_count() -> None:
    world = quiet_world()
    world.faults.inject("lost-steps", fraction=0.25, axis="pan")
    world.pulse_board.set_step_rates(4000.0, 4000.0)
    world.advance_to(1.0)
    world.pulse_board.stop_pulses()
    world.advance_to(1.5)
    pan, tilt = world.pan, world.tilt
    assert pan.counted == pan.generated
    assert pan.received == pytest.approx(0.75 * pan.generated, rel=0.05)
    assert pan.joint_rad * CPR_PAN == pytest.approx(0.75 * pan.counted, rel=0.05)
    assert tilt.received == tilt.generated  # the other axis is untouched


def test_counter_stall_freezes_counts_while_the_shaft_moves() -> None:
    world = quiet_world()
    world.pulse_board.set_step_rates(3000.0, 0.0)
    world.advance_to(0.5)
    world.faults.inject("counter-stall", axis="pan")
    frozen = world.counter_board.read_counts()[0]
    joint_then = world.pan.joint_rad
    world.advance_to(1.0)
    assert world.counter_board.read_counts()[0] == frozen
    assert world.pan.joint_rad > joint_then + 0.5 * 3000.0 * 0.5 / CPR_PAN
    world.faults.clear("counter-stall")
    world.advance_to(1.2)
    assert world.counter_board.read_counts()[0] > frozen


def test_step_rates_are_capped_and_slow_rates_come_from_the_postscaler() -> None:
    world = quiet_world()
    world.pulse_board.set_step_rates(80000.0, 20.0)
    world.advance_to(0.1)
    assert world.trace[-1].pan_pulse_hz == CFG.sim.servos.max_rate_hz
    assert world.trace[-1].tilt_pulse_hz == pytest.approx(20.0, rel=0.01)  # Timer2 /1024, post
    assert world.tilt.counted == 2


@pytest.mark.parametrize(
    ("timer", "requested", "made"),
    [
        # Measured on the simulated AVR's pins (bench/firmware.py, docs/firmware.md).
        (TILT_TIMER, 3000, 2994.0),
        (TILT_TIMER, 7000, 7042.0),
        (TILT_TIMER, 30000, 29851.0),
        (PAN_TIMER, 3000, 3000.0),
        (PAN_TIMER, 30000, 30018.8),  # 533 ticks at /1
    ],
)
def test_the_uno_timers_make_the_rates_the_firmware_makes(
    timer: PulseTimer, requested: int, made: float
) -> None:
    assert timer.rate(requested) == pytest.approx(made, abs=0.5)


def test_slow_rates_come_from_the_postscaler_not_nothing() -> None:
    for steps_s in (1, 10, 60):  # below Timer2's slowest period at /1024
        assert TILT_TIMER.rate(steps_s) == pytest.approx(steps_s, rel=0.01)
    assert uno_rate(-20.0, TILT_TIMER, 50000.0) == pytest.approx(-20.0, rel=0.01)
    assert uno_rate(0.4, PAN_TIMER, 50000.0) == 0.0  # the board takes whole steps a second
    assert uno_rate(90000.0, PAN_TIMER, 50000.0) == 50000.0  # capped


def test_the_rest_forecast_is_where_the_plant_comes_to_rest_and_leaves_it_alone() -> None:
    world = quiet_world()
    world.faults.inject("lost-steps", fraction=0.05, axis="both")
    board = world.pulse_board
    board.set_valve_setpoint(0.3)
    board.set_step_rates(3000.0, -2500.0)
    world.advance_to(0.4)
    board.stop_pulses()
    world.advance_to(0.401)  # the drives still chase their pulses, the carriage still moves
    mouth_now = world.tube_mouth_m()
    counts = (world.pan.generated, world.pan.received, world.tilt.received)
    forecast = world.rest_mouth_m()
    assert world.tube_mouth_m() == mouth_now  # the plant did not move for it
    assert (world.pan.generated, world.pan.received, world.tilt.received) == counts
    assert math.dist(forecast, mouth_now) > 1e-4  # the lag and backlash still to play out
    world.advance_to(3.0)
    assert world.pan.is_idle()
    assert world.tilt.is_idle()
    assert world.tube_mouth_m() == pytest.approx(forecast, abs=1e-12)
