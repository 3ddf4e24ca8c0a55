"""Helpers for pick-cycle tests: a session on the simulated robot, on virtual time."""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from dataclasses import dataclass, field
from typing import Any

from harvestd.config import HarvestdConfig, parse_config
from harvestd.drivers.sim.backend import SimRobot, open_sim_robot
from harvestd.fsm import Event, PickSession
from harvestd.vision import PerceptionRunner


@dataclass
class Rig:
    robot: SimRobot
    session: PickSession
    events: list[Event] = field(default_factory=list)

    def states(self) -> list[str]:
        return [e["state"] for e in self.events if e["event"] == "state"]


def config_from(yaml_text: str = "") -> HarvestdConfig:
    return parse_config(yaml_text, "<test>")


@asynccontextmanager
async def rig(config: HarvestdConfig, **session_kwargs: Any) -> AsyncIterator[Rig]:
    async with open_sim_robot(config) as robot, PerceptionRunner(config) as locate:
        events: list[Event] = []
        session = PickSession(config, robot, locate, on_event=events.append, **session_kwargs)
        async with session.supervised():
            yield Rig(robot, session, events)
