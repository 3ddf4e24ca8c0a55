"""The sim backend's own behaviour: the safe state on close and its timing, reading stamps and
latency, the platform, the settings it refuses. What every backend does is in
``tests/hardware/test_contract.py``."""

from __future__ import annotations

import asyncio
import math
from typing import Any

import pytest
import structlog
from sim_helpers import make_config

from harvestd import clock
from harvestd.drivers import open_robot
from harvestd.drivers.sim.backend import SimRobot, open_sim_robot
from harvestd.drivers.sim.devices import HostLink
from harvestd.drivers.sim.world import World
from harvestd.errors import ConfigError
from tests.logcheck import crashes


def test_closing_the_robot_sends_the_safe_state_one_link_latency_later() -> None:
    config = make_config()

    async def main() -> tuple[World, float]:
        loop = asyncio.get_running_loop()
        async with open_robot(config) as robot:
            assert isinstance(robot, SimRobot)
            await robot.servos.set_velocity(0.3, -0.3)
            await robot.prismatic.set_valve(8.0)
            await robot.vacuum.set(True)
            await asyncio.sleep(0.2)
            world = robot.world
            closed_at = loop.time()
        await asyncio.sleep(0.5)
        world.advance_to(asyncio.get_running_loop().time())
        return world, closed_at

    world, closed_at = clock.run(main(), realtime=False)
    # The close sent the safe state: the pulses stopped one link latency after it (and at most
    # its seeded spread more; a substep of resolution either side), long before the board's
    # watchdog would have acted.
    latency = config.sim.link.command_latency_s
    spread = config.sim.link.command_latency_spread_s
    dt = config.sim.substep_s
    moving = [s.t_s for s in world.trace if s.pan_pulse_hz != 0.0 or s.tilt_pulse_hz != 0.0]
    assert closed_at + latency - dt <= moving[-1] <= closed_at + latency + spread + dt
    soon = closed_at + 2 * latency
    after = [s for s in world.trace if s.t_s >= soon]
    assert all(s.vacuum_on is False for s in after)  # pick.vacuum.safe_state: off
    assert all(math.isnan(s.valve_volts) for s in after)  # the valve holds
    last = world.trace[-1]
    assert last.pan_shaft_rad_s == last.tilt_shaft_rad_s == 0.0
    assert world.carriage.speed_m_s == 0.0


def test_readings_are_stamped_when_sampled_and_arrive_after_the_read_latency() -> None:
    config = make_config()

    async def main() -> None:
        loop = asyncio.get_running_loop()
        async with open_sim_robot(config) as robot:
            await asyncio.sleep(0.1)
            t0 = loop.time()
            reading = await robot.counter.read()
            assert reading.stamp_s == t0
            assert loop.time() - t0 == pytest.approx(config.sim.link.read_latency_s)

    clock.run(main(), realtime=False)


def test_the_platform_moves_on_to_a_new_tree() -> None:
    config = make_config()

    async def main() -> None:
        loop = asyncio.get_running_loop()
        async with open_sim_robot(config) as robot:
            before = {a.apple_id for a in robot.world.scene.apples}
            assert robot.platform is not None
            t0 = loop.time()
            await robot.platform.advance()
            # It takes the move's time; the wake-up after it is late by the scheduler's jitter.
            late = loop.time() - t0 - config.sim.platform_move_s
            assert 0.0 <= late <= config.sim.scheduler.spike_max_s + 0.001
            after = {a.apple_id for a in robot.world.scene.apples}
            assert after
            assert not (before & after)

    clock.run(main(), realtime=False)


def test_the_sim_backend_refuses_a_camera_it_cannot_drive() -> None:
    config = make_config("camera: {kind: realsense}\n")

    async def main() -> None:
        async with open_robot(config):
            pass

    with pytest.raises(ConfigError, match=r"camera\.kind: 'realsense' cannot be used") as caught:
        clock.run(main(), realtime=False)
    assert len(caught.value.errors) == 1


def test_a_crashed_keepalive_is_logged_as_it_happens_and_once() -> None:
    """A bug in the pulse board line's PING (an error no driver raises) ends the keep-alive: it
    is logged the moment it ends, not when the line is released, and not again then."""
    config = make_config()
    period_s = config.drivers.link.heartbeat_ms / 1000.0

    async def main() -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
        line = HostLink(World(config), config)

        async def ping() -> None:
            raise ZeroDivisionError("ping")

        line.keepalive._ping = ping
        with structlog.testing.capture_logs() as logs:
            line.acquire()
            await asyncio.sleep(3 * period_s)  # nothing written: the PING is due, and crashes
            at_once = list(logs)
            await line.release()
        return at_once, logs

    at_once, logs = clock.run(main(), realtime=False)
    assert crashes(at_once) == [("sim-pulse-board-keepalive", "ZeroDivisionError: ping")]
    assert crashes(logs) == crashes(at_once)
