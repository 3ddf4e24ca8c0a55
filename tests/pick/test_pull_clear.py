"""The pull clear of the canopy (``Carriage.pull_to``) on the simulated carriage: sent past the
clear pose by ``lead_m``, the S2 crosses the pose at speed and the pull ends sooner; judged by
the plant's true carriage position, never by the host's reading alone."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

import pytest

from harvestd import clock
from harvestd.carriage import Carriage
from harvestd.config import HarvestdConfig
from harvestd.drivers.sim.backend import SimRobot, open_sim_robot
from harvestd.feedback import Feedback

START_M, CLEAR_M = 0.30, 0.20


@asynccontextmanager
async def _at_start(config: HarvestdConfig) -> AsyncIterator[tuple[SimRobot, Feedback, Carriage]]:
    """The simulated robot with its carriage moved to ``START_M`` and come to rest."""
    async with open_sim_robot(config) as robot:
        assert isinstance(robot, SimRobot)
        feedback = Feedback(config, robot)
        carriage = Carriage(config, robot, feedback)
        await carriage.move(START_M, timeout_s=5.0)
        await asyncio.sleep(0.3)
        yield robot, feedback, carriage


def _pull(config: HarvestdConfig, lead_m: float) -> tuple[float, float, float]:
    """From ``START_M`` at rest, pull to ``CLEAR_M``: how long it took (s), where the plant's
    carriage truly was when the pull returned (m), and the set-point the S2 was sent (m)."""

    async def main() -> tuple[float, float, float]:
        async with _at_start(config) as (robot, feedback, carriage):
            loop = asyncio.get_running_loop()
            t0 = loop.time()
            await carriage.pull_to(CLEAR_M, timeout_s=5.0, lead_m=lead_m)
            took = loop.time() - t0
            return took, robot.world.joint_truth().prismatic_m, feedback.carriage_setpoint_m

    return clock.run(main(), realtime=False)


def test_a_lead_crosses_the_clear_pose_sooner_and_is_past_it_when_the_pull_ends() -> None:
    config = HarvestdConfig()
    tolerance = config.control.prismatic_tolerance_m
    bare_s, bare_at, bare_goal = _pull(config, 0.0)
    led_s, led_at, led_goal = _pull(config, 0.05)
    assert (bare_goal, led_goal) == (CLEAR_M, pytest.approx(CLEAR_M - 0.05))
    # Both are back far enough (the BTL6's reading within a step and its noise of the truth).
    for at in (bare_at, led_at):
        assert at <= CLEAR_M + tolerance + 0.0015
    assert led_s < 0.75 * bare_s


def test_a_lead_stops_at_the_stroke_s_base_end() -> None:
    config = HarvestdConfig()
    *_, goal = _pull(config, 0.25)
    assert goal == config.arm.prismatic.min_m


def test_a_move_to_where_the_carriage_already_is_stops_it_there() -> None:
    """After a pull clear with a lead the S2 is still on its way to the lead's set-point; a
    move whose target is within tolerance of where the carriage then is sends no new leg, so it
    must hold the valve: the carriage stops within its stopping distance and stays, instead of
    going on to the old set-point 5 cm on (judged by the plant's true position)."""
    config = HarvestdConfig()
    lead_m = 0.05

    async def main() -> tuple[float, float, float]:
        async with _at_start(config) as (robot, feedback, carriage):
            await carriage.pull_to(CLEAR_M, timeout_s=5.0, lead_m=lead_m)
            here = await feedback.carriage()
            await carriage.go(here, asyncio.get_running_loop().time())
            await asyncio.sleep(0.5)
            stopped = robot.world.joint_truth().prismatic_m
            await asyncio.sleep(0.3)
            return here, stopped, robot.world.joint_truth().prismatic_m

    here, stopped, later = clock.run(main(), realtime=False)
    assert here - stopped < 0.5 * lead_m  # it stopped, well short of the lead's set-point
    assert later == pytest.approx(stopped, abs=1e-6)  # and stays stopped
