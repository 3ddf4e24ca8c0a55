"""Through-tube release (``pick.release: tube``): watching the tube from the detach until the
apple is through it, by the pressure sensor alone.

The sensor sits on the vacuum's side of the tube: with the vacuum running it reads the sealed
level whenever something closes the tube (an apple on the mouth, or one on its way down) and the
open level once the tube is clear. So an attempt's apple went down the tube if the tube was
closed (at or above ``pick.detach.seal_kpa``) after the detach began and is clear at the end
(below ``pick.detach.held_kpa``; or, after a detach that saw the separation, opening:
``Opening``, the lagging pressure's fall as it starts, about 0.1 s sooner); never closed,
nothing was picked (``no_seal``). Still closed ``pick.tube.transit_timeout_s`` after the
detach's end, the tube is blocked (the fault ``tube_blocked``); below
``pick.vacuum.min_running_kpa`` the vacuum is not running (``vacuum_fail`` at once: an open
tube with the vacuum running reads well above it). An apple pulled out of the mouth by the
pull-back, not off its stem, reads as one that went through: the pressure cannot tell them
apart; nor a vacuum failing while the watch waits from an apple leaving the tube, which the next
pick's seal wait then finds.
"""

from __future__ import annotations

import asyncio
import math
from typing import Literal, Self

from harvestd.config import HarvestdConfig
from harvestd.drivers import Robot
from harvestd.errors import Fault, FaultKind
from harvestd.tasks import TaskOwner

TubeReading = Literal["closed", "clear", "off"]


def tube_reading(kpa: float, held_kpa: float, min_running_kpa: float) -> TubeReading:
    """What a pressure reading (kPa below ambient) says of the tube, the vacuum running:
    ``closed`` (at or above ``held_kpa``), ``clear`` (the open tube's flow), or ``off`` (below
    ``min_running_kpa``: the vacuum is not running)."""
    if kpa >= held_kpa:
        return "closed"
    return "clear" if kpa >= min_running_kpa else "off"


class Opening:
    """The tube opening, seen as its pressure starts to fall: once the pressure has fallen
    ``drop_kpa`` below its highest reading since the watch began. Begun at the end of a detach
    that saw the separation (``separation.py``), the pressure then recovering from the dip: it
    rises to the closed tube's level as the apple goes down and falls as it leaves. Begun
    sooner, the separation's dip itself would read as the opening. Pure: fed one sample at a
    time. kPa below ambient."""

    def __init__(self, drop_kpa: float) -> None:
        if not (math.isfinite(drop_kpa) and drop_kpa > 0.0):
            raise ValueError(f"drop_kpa must be a positive number of kPa, got {drop_kpa}")
        self.drop_kpa = drop_kpa
        self._highest_kpa = -math.inf
        self.seen = False

    def feed(self, kpa: float) -> bool:
        """One sample; True from the first that shows the opening on."""
        self._highest_kpa = max(self._highest_kpa, kpa)
        self.seen = self.seen or kpa <= self._highest_kpa - self.drop_kpa
        return self.seen


class TubeWatch(TaskOwner):
    """Samples the tube's pressure every control period to exit: whether the tube was closed
    since entry (just before the detach), what it reads now, and (after a detach that saw the
    separation, ``detach_ended``) whether it is opening. ``async with``.

    A pressure detach reads the pressure itself, and what it saw (a seal) is handed over at its
    end: the watch samples from then, so that one reader at a time asks the sensor (two would
    queue on the link, each read later than a control period, and may be answered out of
    order). Behind an open-loop detach, which reads nothing, it samples from entry."""

    def __init__(self, config: HarvestdConfig, robot: Robot) -> None:
        self._config = config
        self._robot = robot
        self.closed_seen = False  # at or above detach.seal_kpa since entry
        self.reading: TubeReading | None = None  # the latest, None before the first
        self.kpa = 0.0
        self.opening: Opening | None = None  # from a separated detach's end
        self._sampled = asyncio.Event()

    async def __aenter__(self) -> Self:
        if self._config.pick.detach.mode == "open_loop":
            self._start()
        return self

    def _start(self) -> None:
        if self._task is None:
            # Not ``tasks.start``: what ends the sampler (a lost link) is no crash but its
            # result, which ``through`` raises to the pick; logged as a crash it would be twice.
            self._task = asyncio.create_task(self._sample(), name="harvestd-tube-watch")

    async def _sample(self) -> None:
        rules = self._config.pick
        period = self._config.control.period_s
        while True:
            kpa = (await self._robot.vacuum.read_pressure()).vacuum_kpa
            self.kpa = kpa
            if self.opening is not None:
                self.opening.feed(kpa)
            self.closed_seen = self.closed_seen or kpa >= rules.detach.seal_kpa
            self.reading = tube_reading(kpa, rules.detach.held_kpa, rules.vacuum.min_running_kpa)
            self._sampled.set()
            await asyncio.sleep(period)

    def detach_ended(self, sealed: bool, separated: bool) -> None:
        """The detach has ended, having seen a seal or not (the tube closed) and the separation
        or not; sampling goes on, or begins. If it saw the separation, watch for the tube
        opening from now on (``Opening``). Without it the pressure may dip still, and only the
        open level (below ``pick.detach.held_kpa``) says the tube is clear."""
        self.closed_seen = self.closed_seen or sealed
        if separated and self.opening is None:
            self.opening = Opening(self._config.pick.tube.open_drop_kpa)
        self._start()

    async def _next(self) -> TubeReading:
        """The next sample's reading; the sampler's error if it failed (a lost link)."""
        sampler = self._task
        if sampler is None:
            raise RuntimeError("TubeWatch used outside its async with")
        self._sampled.clear()
        waiter = asyncio.ensure_future(self._sampled.wait())
        try:
            await asyncio.wait({waiter, sampler}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            waiter.cancel()
        if sampler.done():
            sampler.result()  # raises what ended it
            raise RuntimeError("the tube watch's sampler ended")
        assert self.reading is not None
        return self.reading

    async def through(self, deadline_s: float) -> bool:
        """Wait until the tube is clear: True if an apple went through it since entry, False if
        nothing closed it. Clear: the reading is (``clear``), or, closed, the tube is opening
        (``detach_ended``): the apple has left the tube and the pressure, which lags, is on its
        way down. ``vacuum_fail`` as soon as a reading says the vacuum is not running,
        ``tube_blocked`` if the tube is still closed at loop time ``deadline_s``."""
        loop = asyncio.get_running_loop()
        while True:
            reading = await self._next()
            if reading == "off":
                floor = self._config.pick.vacuum.min_running_kpa
                raise Fault(
                    FaultKind.VACUUM_FAIL,
                    f"{self.kpa:.2f} kPa watching the tube (running reads at least {floor})",
                )
            opening = self.opening is not None and self.opening.seen
            if reading == "clear" or (self.closed_seen and opening):
                return self.closed_seen
            if loop.time() >= deadline_s:
                break
        raise Fault(
            FaultKind.TUBE_BLOCKED,
            f"the tube still closed ({self.kpa:.1f} kPa) "
            f"{self._config.pick.tube.transit_timeout_s:.2f} s after the detach: an apple stuck "
            "in it",
        )


__all__ = ["Opening", "TubeReading", "TubeWatch", "tube_reading"]
