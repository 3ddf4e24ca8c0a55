"""The pneumatic carriage (the prismatic joint D): its set-point, the S2's learnt overrun, the
hold reference the supervisor checks, and the one rule for when it has arrived.

The S2 overruns a long leg more than a short one (the carriage comes in faster), so the overrun
is learnt per band of travel (``OVERRUN_BANDS_M``): each measured leg teaches its band, and a
leg uses its band's figure, else the nearest band's that has one, else
``arm.prismatic.s2_overrun_prior_m``.

Arrival, for every move (approach, return, detach's pull-back, homing; a pull clear, ``pull_to``,
only needs the carriage back far enough): with a transducer, the
carriage is within ``control.prismatic_tolerance_m`` of its target and still (its readings
spread less than ``CARRIAGE_STILL_M`` over ``CARRIAGE_STILL_WINDOW_S``); in S2 set-point mode,
once the trim legs are spent, still within three tolerances. Without a transducer, the time the
S2 takes to cross that travel. Metres, seconds on the loop clock.
"""

from __future__ import annotations

import asyncio
import math
from collections import deque
from collections.abc import Callable

from harvestd.config import HarvestdConfig
from harvestd.control.loop import Ticker
from harvestd.control.prismatic import PrismaticPI, s2_setpoint
from harvestd.drivers import Robot
from harvestd.errors import Fault, FaultKind
from harvestd.feedback import Feedback

# A carriage whose readings spread less than this over the window has stopped: above the BTL6
# reading's noise and step, below what a carriage still on its way covers in the window.
CARRIAGE_STILL_M = 0.002
CARRIAGE_STILL_WINDOW_S = 0.1
# S2 legs after the first, when the transducer shows the carriage stopped off its target.
_SETPOINT_TRIMS = 2
# Upper edges of the travel bands the overrun is learnt in, metres (the last band is open).
OVERRUN_BANDS_M = (0.02, 0.05, 0.1, 0.2)


class OverrunTable:
    """The S2's overrun (m, in the direction of travel) learnt per band of travel (m): the mean
    of the latest ``legs`` measured legs of each band, so one leg's spread (the valve's
    repeatability) is averaged out rather than carried into the next leg."""

    def __init__(self, prior_m: float, bound_m: float, legs: int = 1) -> None:
        if legs < 1:
            raise ValueError(f"legs must be >= 1, got {legs}")
        self._prior_m = prior_m
        self._bound_m = bound_m
        self._legs = legs
        self._learnt: dict[int, deque[float]] = {}

    @staticmethod
    def band(travel_m: float) -> int:
        """The index of the band of a leg ``travel_m`` long (either sign)."""
        return sum(1 for edge in OVERRUN_BANDS_M if abs(travel_m) > edge)

    def overrun_m(self, travel_m: float) -> float:
        """The overrun to allow for on a leg ``travel_m`` long: its band's, else the nearest
        learnt band's (the shorter on a tie), else the prior."""
        if not self._learnt:
            return self._prior_m
        band = self.band(travel_m)
        nearest = min(self._learnt, key=lambda b: (abs(b - band), b))
        seen = self._learnt[nearest]
        return sum(seen) / len(seen)

    def learn(self, travel_m: float, overrun_m: float) -> None:
        """A leg ``travel_m`` long stopped ``overrun_m`` past its set-point (clamped to the
        bound: more is a disturbance, not the valve's steady error)."""
        bound = self._bound_m
        seen = self._learnt.setdefault(self.band(travel_m), deque(maxlen=self._legs))
        seen.append(min(max(overrun_m, -bound), bound))

    def forget(self) -> None:
        self._learnt.clear()


class Carriage:
    """The carriage of one session. ``hold_m``: where it must stay while it holds (set when a
    move arrives, with a transducer; None while it moves or is unmeasured). ``overruns``: how
    far past its set-point the S2 stopped on its latest measured legs of each band of travel, in
    the direction of travel (their mean); the next set-points allow for it."""

    def __init__(self, config: HarvestdConfig, robot: Robot, feedback: Feedback) -> None:
        self._robot = robot
        self._feedback = feedback
        axis = config.arm.prismatic
        self._axis = axis
        self._tolerance = config.control.prismatic_tolerance_m
        self._period_s = config.control.period_s
        self._overruns_allowed = config.control.max_overruns_in_row
        self._pi = PrismaticPI.from_config(axis.pi)
        self._history: deque[tuple[float, float]] = deque()
        self._blind_done_s = 0.0
        self._leg: tuple[float, float] | None = None  # (start, set-point) of the S2's leg
        self._trims_left = 0
        self._arrived = False  # this move has arrived: final until the next go
        self.target_m = config.arm.home.prismatic_m
        self.position_m = self.target_m
        self.hold_m: float | None = None
        self.overruns = OverrunTable(
            axis.s2_overrun_prior_m, axis.s2_overrun_max_m, axis.s2_overrun_legs
        )

    @property
    def measured(self) -> bool:
        return self._feedback.has_transducer

    @property
    def setpoint_m(self) -> float:
        """Where the carriage was last sent (its position, as far as a robot without a
        transducer knows)."""
        return self._feedback.carriage_setpoint_m

    def reset(self) -> None:
        """Forget what a fault may have taught: the hold and the learnt overrun (a stuck valve
        teaches up to the bound)."""
        self.hold_m = None
        self.overruns.forget()

    async def go(self, target_m: float, now_s: float) -> None:
        """Send the carriage toward ``target_m``; ``tick`` every period says when it is there."""
        travel = abs(target_m - self.setpoint_m)
        self.hold_m = None
        self.target_m = target_m
        self._feedback.carriage_setpoint_m = target_m
        self._history.clear()
        self._pi.reset()
        self._arrived = False
        # Without a transducer, all we know is that the S2 settles a full stroke within ~1 s.
        self._blind_done_s = now_s + 0.2 + 1.3 * travel
        if self._axis.mode != "s2_setpoint":
            return
        if not self.measured:
            await self._robot.prismatic.set_target(target_m)
            return
        self._trims_left = _SETPOINT_TRIMS
        self.position_m = await self._feedback.carriage()
        await self._next_leg()

    async def _next_leg(self) -> None:
        """Send the S2 the set-point of its next leg from ``position_m``; none if it is there
        (a leg that short would not move): then the valve holds, or the S2 would go on to the
        set-point of the last leg (a pull clear that returned before it came to rest)."""
        self._leg = None
        if abs(self.position_m - self.target_m) <= self._tolerance:
            await self._robot.prismatic.hold()
            return
        axis = self._axis
        command = s2_setpoint(
            self.target_m,
            self.position_m,
            self.overruns.overrun_m(self.target_m - self.position_m),
            axis.s2_min_leg_m,
            axis.min_m,
            axis.max_m,
        )
        self._leg = (self.position_m, command)
        await self._robot.prismatic.set_target(command)

    def _learn_overrun(self) -> None:
        """Take the S2's overrun from the leg that has just come to rest at ``position_m``."""
        if self._leg is None:
            return
        start, command = self._leg
        self._leg = None
        travel = command - start
        axis = self._axis
        at_an_end = not (
            axis.min_m + self._tolerance < self.position_m < axis.max_m - self._tolerance
        )
        if abs(travel) < axis.s2_min_leg_m or at_an_end:
            return  # no move, or one the stroke's end stopped
        self.overruns.learn(travel, math.copysign(1.0, travel) * (self.position_m - command))

    async def tick(self, now_s: float, dt_s: float) -> bool:
        """One control period of the move; whether the carriage has arrived (see the module's
        rule). Arrived and measured, it holds there, and the move stays arrived: a later
        reading is the supervisor's to judge (``hold_m``), not a reason for another leg."""
        if not self.measured:
            return now_s >= self._blind_done_s
        self.position_m = position = await self._feedback.carriage()
        if self._axis.mode == "host_pi":
            await self._robot.prismatic.set_valve(self._pi.step(self.target_m, position, dt_s))
        if self._arrived:
            return True
        if not self._still(now_s, position):
            return False
        if self._axis.mode == "s2_setpoint":
            self._learn_overrun()
        off = abs(position - self.target_m)
        arrived = off <= self._tolerance
        if not arrived and self._axis.mode == "s2_setpoint":
            if self._trims_left > 0:
                self._trims_left -= 1
                await self._next_leg()
                self._history.clear()
                return False
            arrived = off <= 3 * self._tolerance
        if arrived:
            self.hold_m = position
            self._arrived = True
        return arrived

    def _still(self, now_s: float, position_m: float) -> bool:
        history = self._history
        history.append((now_s, position_m))
        while history[0][0] < now_s - CARRIAGE_STILL_WINDOW_S:
            history.popleft()
        span = now_s - history[0][0]
        moved = max(p for _, p in history) - min(p for _, p in history)
        return span >= 0.9 * CARRIAGE_STILL_WINDOW_S and moved < CARRIAGE_STILL_M

    async def finish(self) -> None:
        """End of a move: a host PI stops driving the valve."""
        if self._axis.mode == "host_pi":
            await self._robot.prismatic.hold()

    async def move(self, target_m: float, timeout_s: float) -> float:
        """Drive the carriage to ``target_m`` and wait until it has arrived; its position.
        ``carriage_stalled`` if it has not within ``timeout_s``."""
        await self._drive(target_m, timeout_s, lambda: False)
        return self.position_m if self.measured else target_m

    async def pull_to(self, target_m: float, timeout_s: float, lead_m: float = 0.0) -> None:
        """Pull the carriage toward the base to ``target_m`` and return once it is there or
        past it, without waiting for it to settle: a pull clear of the canopy, where only how
        far back it is matters (the S2 comes to rest on its own; the next move starts from
        wherever it is). With a transducer the S2 is sent ``lead_m`` further (not past the
        stroke's base end), so that it crosses ``target_m`` at speed; without one, to
        ``target_m``, and its arrival by the time rule. ``carriage_stalled`` if it is not there
        within ``timeout_s``."""
        tolerance = self._tolerance
        goal = max(self._axis.min_m, target_m - lead_m) if self.measured else target_m
        await self._drive(
            goal, timeout_s, lambda: self.measured and self.position_m <= target_m + tolerance
        )

    async def _drive(
        self, target_m: float, timeout_s: float, far_enough: Callable[[], bool]
    ) -> None:
        """Send the carriage to ``target_m`` and tick its move until it has arrived or is
        ``far_enough``; ``carriage_stalled`` if neither within ``timeout_s``."""
        loop = asyncio.get_running_loop()
        start = loop.time()
        await self.go(target_m, start)
        try:
            async with Ticker(self._period_s, self._overruns_allowed, timing_samples=0) as ticker:
                while not await self.tick((await ticker.next()).now_s, self._period_s):
                    if far_enough():
                        return
                    if loop.time() - start > timeout_s:
                        raise self.stalled(timeout_s)
        finally:
            await self.finish()

    def stalled(self, after_s: float) -> Fault:
        where = f"at {self.position_m:.3f} m" if self.measured else "unmeasured"
        return Fault(
            FaultKind.CARRIAGE_STALLED,
            f"carriage did not reach {self.target_m:.3f} m within {after_s:.2f} s ({where})",
        )
