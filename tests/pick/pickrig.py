"""Helpers for pick-cycle tests: a session on the simulated robot, on virtual time."""

from __future__ import annotations

from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from dataclasses import dataclass, field
from typing import Any

from harvestd.config import HarvestdConfig, parse_config
from harvestd.drivers.sim.backend import SimRobot, open_sim_robot
from harvestd.drivers.sim.truth import plant_truth
from harvestd.events import Event, StateEvent
from harvestd.session import PickSession
from harvestd.vision import PerceptionRunner


@dataclass
class Rig:
    robot: SimRobot
    session: PickSession
    events: list[Event] = field(default_factory=list)

    def states(self) -> list[str]:
        return [e.state for e in self.events if isinstance(e, StateEvent)]


def config_from(yaml_text: str = "") -> HarvestdConfig:
    return parse_config(yaml_text, "<test>")


@asynccontextmanager
async def rig(
    config: HarvestdConfig,
    on_event: Callable[[Event], None] | None = None,
    *,
    truth: bool = False,
    **session_kwargs: Any,
) -> AsyncIterator[Rig]:
    """A supervised session on the simulated robot; its events are kept in ``Rig.events``, and
    each is passed to ``on_event`` as it happens. With ``truth`` the session is given the
    plant's ground truth (its records carry the true figures)."""
    async with open_sim_robot(config) as robot, PerceptionRunner(config) as locate:
        events: list[Event] = []

        def keep(event: Event) -> None:
            events.append(event)
            if on_event is not None:
                on_event(event)

        if truth:
            session_kwargs["truth"] = plant_truth(robot)
        session = PickSession(
            config, robot, locate, on_event=keep, find_marker=locate.find_marker, **session_kwargs
        )
        async with session:
            yield Rig(robot, session, events)
