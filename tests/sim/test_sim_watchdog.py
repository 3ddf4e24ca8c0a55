"""The pulse board's watchdog: silence for watchdog_ms makes it safe; keepalives from open
devices keep a healthy idle link up; a lost link trips it."""

from __future__ import annotations

import asyncio

import pytest
from sim_helpers import make_config

from harvestd import clock
from harvestd.drivers.sim.devices import HostLink, SimServos, SimVacuum
from harvestd.drivers.sim.world import World
from harvestd.errors import LinkLost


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


def test_an_idle_healthy_link_never_trips_and_a_lost_one_does() -> None:
    config = make_config()
    watchdog_s = config.drivers.link.watchdog_ms / 1000.0
    budget_s = config.drivers.link.reply_timeout_ms / 1000.0 * (1 + config.drivers.link.retries)

    async def main() -> tuple[World, float, float]:
        loop = asyncio.get_running_loop()
        world = World(config, start_s=loop.time())
        line = HostLink(world, config)
        async with SimServos(world, config, line) as servos, SimVacuum(world, config, line) as vac:
            await vac.set(True)
            await servos.set_velocity(0.05, 0.0)
            await asyncio.sleep(2.0)  # no commands: only keepalives
            world.advance_to(loop.time())
            assert world.pulse_board.watchdog_trips == 0
            assert world.vacuum.on
            lost_at = loop.time()
            world.faults.inject("link-loss", board="pulse")
            t0 = loop.time()
            with pytest.raises(LinkLost):
                await servos.stop()
            waited = loop.time() - t0
            await asyncio.sleep(0.5)
            world.advance_to(loop.time())
            world.faults.clear("link-loss")
        return world, lost_at, waited

    world, lost_at, waited = clock.run(main(), realtime=False)
    assert waited == pytest.approx(budget_s)
    assert world.pulse_board.watchdog_trips == 1
    pulsing = [s for s in world.trace if s.pan_pulse_hz != 0.0]
    # The last keepalive arrived at most a heartbeat before the loss: pulses stop within
    # watchdog_ms of the last frame.
    assert lost_at < pulsing[-1].t_s + world.dt_s <= lost_at + watchdog_s
    assert not world.vacuum.on
