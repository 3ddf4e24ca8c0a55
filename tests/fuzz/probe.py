"""A backend for tests that notes each bring-up, then brings up the simulated robot: put it in
``harvestd.drivers.robot.BACKENDS`` to see whether a command got as far as opening devices."""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from harvestd.config import HarvestdConfig
from harvestd.drivers.sim.backend import SimRobot, open_sim_robot

OPENED: list[HarvestdConfig] = []


@asynccontextmanager
async def open_probe_robot(config: HarvestdConfig) -> AsyncIterator[SimRobot]:
    OPENED.append(config)
    async with open_sim_robot(config) as robot:
        yield robot
