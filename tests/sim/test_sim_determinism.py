"""Same seed and config give bit-identical runs; another seed differs; real time works too."""

from __future__ import annotations

import asyncio
import math
import time

import pytest
from sim_helpers import make_config

from harvestd import clock
from harvestd.config import HarvestdConfig
from harvestd.drivers.sim.backend import SimRobot, open_sim_robot

Run = tuple[list[tuple[float, ...]], list[tuple[float, ...]], list[tuple[float, ...]]]


async def deadline_loop(config: HarvestdConfig, seconds: float) -> Run:
    """A 200 Hz stand-in controller: read counts and the carriage, command a velocity."""
    readings: list[tuple[float, ...]] = []
    async with open_sim_robot(config) as robot:
        assert isinstance(robot, SimRobot)
        loop = asyncio.get_running_loop()
        period = 1.0 / 200.0
        start = next_tick = loop.time()
        await robot.prismatic.set_target(0.3)
        await robot.vacuum.set(True)
        while loop.time() - start < seconds:
            counts = await robot.counter.read()
            position = await robot.prismatic.read_position()
            pressure = await robot.vacuum.read_pressure()
            phase = 2.0 * math.pi * 0.5 * (loop.time() - start)
            await robot.servos.set_velocity(0.3 * math.sin(phase), 0.2 * math.cos(phase))
            readings.append(
                (
                    counts.pan_counts,
                    counts.tilt_counts,
                    counts.stamp_s,
                    position.position_m,
                    pressure.vacuum_kpa,
                )
            )
            next_tick += period
            await asyncio.sleep(max(0.0, next_tick - loop.time()))
        trace = [tuple(float(v) for v in s) for s in robot.world.trace]
        apples = [tuple(float(v) for v in a.rest_m) for a in robot.world.scene.apples]
    return readings, trace, apples


def test_same_seed_is_bit_identical_and_another_seed_differs() -> None:
    a = clock.run(deadline_loop(make_config("sim: {seed: 5}\n"), 2.0), realtime=False)
    b = clock.run(deadline_loop(make_config("sim: {seed: 5}\n"), 2.0), realtime=False)
    c = clock.run(deadline_loop(make_config("sim: {seed: 6}\n"), 2.0), realtime=False)
    assert len(a[0]) == 400
    assert a == b  # readings, plant trace and scene, exactly
    assert a[0] != c[0]  # the transducer's and the sensor's noise
    assert a[2] != c[2]  # another tree


@pytest.mark.wallclock
def test_the_same_code_runs_on_the_wall_clock() -> None:
    config = make_config("sim: {realtime: true}\n")
    t0 = time.monotonic()
    readings, trace, _ = clock.run(deadline_loop(config, 0.3), realtime=config.sim.realtime)
    wall = time.monotonic() - t0
    assert wall >= 0.3
    stamps = [r[2] for r in readings]
    assert stamps == sorted(stamps)
    assert stamps[-1] - stamps[0] == pytest.approx(0.3, abs=0.05)
    # The plant kept up: stepped through the loop's 0.3 s, and no further than the wall clock
    # went (later on a loaded machine, where the loop's last wake-up comes late).
    assert 0.3 - 0.05 <= trace[-1][0] - trace[0][0] <= wall
    assert readings[-1][0] > 0  # and the pan moved
