"""Perception beside the motion (``pick.lookout``): a frame taken as each detach begins, the
arm standing at the apple, and detected while the vacuum takes it and the arm moves on, so that
the detector is never on the pick's critical path. (Not while the arm moves: a simulated
camera renders beside the control loop on the wall clock.)

A look is a background task that captures one frame, sights the apples in it and keeps those
the arm did not stand in front of (``perception.occlusion``: its silhouette at the pose where
the approach left it). The cycle uses the newest finished look twice: when a queue runs out, the
next queue is planned from it (no survey waits on the detector), and before each approach the
target is checked against it (``Look.check``): an apple no longer there is passed over, one
that moved is approached where it is now. One look runs at a time; a look asked for while one
is under way is not taken. A look that fails (the camera silent, a detector error) is logged and
leaves the newest finished one in place: the session's own captures are the ones that fault.

Seconds on the loop clock, base frame, metres.
"""

from __future__ import annotations

import asyncio
import math
from dataclasses import dataclass
from typing import Literal

from harvestd.config import HarvestdConfig
from harvestd.control.kinematics import ArmModel, Joints
from harvestd.drivers import Robot
from harvestd.logs import get_logger
from harvestd.perception.occlusion import ArmSilhouette, arm_silhouette
from harvestd.planner import Sighting, Target
from harvestd.ports import Locator
from harvestd.tasks import TaskOwner, start

log = get_logger(__name__)

# What a look says of a target: ``seen`` where its queue had it, ``moved`` (the sighting to
# go to now), ``gone`` (no apple there), ``hidden`` (the arm stood in front of it).
Verdict = Literal["seen", "moved", "gone", "hidden"]


@dataclass(frozen=True, slots=True)
class Look:
    """One frame's apples, those the arm stood in front of (``behind``) apart; when it was
    taken (loop s) and the arm's silhouette then."""

    taken_s: float
    sightings: tuple[Sighting, ...]
    arm: ArmSilhouette
    behind: tuple[Sighting, ...] = ()

    def check(self, target: Target, moved_m: float, same_m: float) -> tuple[Verdict, Sighting]:
        """Where ``target``'s apple is in this frame: the nearest sighting within ``same_m``
        of it (farther than ``moved_m``: it has moved); else hidden, if one behind the arm is
        that near or the arm hides where the apple was; else gone."""
        was = target.sighting

        def near(sightings: tuple[Sighting, ...]) -> list[Sighting]:
            return [s for s in sightings if math.dist(s.centre_base_m, was.centre_base_m) < same_m]

        seen = near(self.sightings)
        if not seen:
            hidden = near(self.behind) or self.arm.hides(was.centre_base_m, was.radius_m)
            return ("hidden" if hidden else "gone"), was
        now = min(seen, key=lambda s: math.dist(s.centre_base_m, was.centre_base_m))
        moved = math.dist(now.centre_base_m, was.centre_base_m) > moved_m
        return ("moved" if moved else "seen"), now


class Lookout(TaskOwner):
    """The looks of one session. ``look(q)`` starts one with the arm at joints ``q``;
    ``latest`` is the newest finished. ``async with``: a look under way is stopped on exit."""

    def __init__(self, config: HarvestdConfig, robot: Robot, locate: Locator) -> None:
        self._config = config
        self._robot = robot
        self._locate = locate
        self._links = ArmModel.from_config(config.arm).links
        self.latest: Look | None = None

    @property
    def enabled(self) -> bool:
        return self._config.pick.lookout.enabled

    def look(self, q: Joints) -> None:
        """Take a frame now and sight it in the background, unless a look is under way."""
        if not self.enabled or (self._task is not None and not self._task.done()):
            return
        self._task = start(self._look(q), "harvestd-lookout")

    def forget(self) -> None:
        """What was seen no longer holds (a fault, a reset, the platform moved on): the newest
        look is dropped, and one under way is cancelled, so that it cannot take its place."""
        self.latest = None
        if self._task is not None:
            self._task.cancel()

    async def _look(self, q: Joints) -> None:
        try:
            frame = await self._robot.camera.capture()
            taken = asyncio.get_running_loop().time()
            sightings = await self._locate(frame)
        except Exception as exc:  # a look is extra: the session's own captures fault
            log.warning("look_failed", error=f"{type(exc).__name__}: {exc}")
            return
        arm = arm_silhouette(self._config, self._links, q)
        behind = tuple(s for s in sightings if arm.hides(s.centre_base_m, s.radius_m))
        kept = tuple(s for s in sightings if s not in behind)
        self.latest = Look(taken, kept, arm, behind)
        log.debug("looked", seen=len(sightings), behind_the_arm=len(behind))


__all__ = ["Look", "Lookout", "Verdict"]
