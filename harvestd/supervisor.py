"""The supervisor: watches what the state machine alone cannot, in every state.

It reads the pulse counter and (when fitted) the carriage transducer at its own rate and trips
on: feedback older than its bound, a lost link or a sensor out of range, a joint past its limit,
the carriage outside its stroke, a carriage that moves while it should hold (air loss). The
velocity loop checks its own tracking error during a motion; this covers the time between.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Awaitable, Callable

import structlog

from harvestd.config import HarvestdConfig
from harvestd.control.loop import Ticker
from harvestd.drivers import Robot
from harvestd.errors import DriverError
from harvestd.motion import Feedback
from harvestd.tasks import OwnedLoop

log = structlog.get_logger(__name__)


class Supervisor(OwnedLoop):
    """Runs while ``async with supervisor`` lasts; ``trip(reason)`` is awaited once per fault,
    then checking pauses until ``rearm()``."""

    task_name = "harvestd-supervisor"

    def __init__(
        self,
        config: HarvestdConfig,
        robot: Robot,
        feedback: Feedback,
        hold_reference: Callable[[], float | None],
        trip: Callable[[str], Awaitable[None]],
    ) -> None:
        self._config = config
        self._rules = config.supervisor
        self._robot = robot
        self._feedback = feedback
        self._hold_reference = hold_reference
        self._trip = trip
        self._armed = asyncio.Event()
        self._armed.set()
        self.tripped: str | None = None
        self.checks = 0

    def rearm(self) -> None:
        self.tripped = None
        self._armed.set()

    async def check(self) -> str | None:
        """One round of checks; the reason for a fault, or None."""
        rules = self._rules
        arm = self._config.arm
        now = asyncio.get_running_loop().time()
        try:
            async with asyncio.timeout(rules.feedback_timeout_s):
                reading = await self._robot.counter.read()
        except TimeoutError:
            return f"stale_feedback: no counter reading within {rules.feedback_timeout_s:.3f} s"
        except DriverError as exc:
            return f"link: counter: {type(exc).__name__}: {exc}"
        if now - reading.stamp_s > rules.feedback_timeout_s:
            return f"stale_feedback: counter reading is {(now - reading.stamp_s) * 1e3:.0f} ms old"
        pan, tilt = self._feedback.joints_from(reading)
        margin = math.radians(rules.joint_margin_deg)
        for name, value, joint in (("pan", pan, arm.pan), ("tilt", tilt, arm.tilt)):
            if not joint.min_rad - margin <= value <= joint.max_rad + margin:
                return (
                    f"joint_limit: {name} at {math.degrees(value):.2f} deg, limit "
                    f"[{joint.min_deg:.2f}, {joint.max_deg:.2f}] deg"
                )
        if self._feedback.has_transducer:
            try:
                position = (await self._robot.prismatic.read_position()).position_m
            except DriverError as exc:
                return f"link: carriage: {type(exc).__name__}: {exc}"
            lo, hi = arm.prismatic.min_m, arm.prismatic.max_m
            if not lo - rules.carriage_margin_m <= position <= hi + rules.carriage_margin_m:
                return (
                    f"carriage_range: carriage at {position:.3f} m, stroke [{lo:.3f}, {hi:.3f}] m"
                )
            hold = self._hold_reference()
            if hold is not None and abs(position - hold) > rules.carriage_drift_m:
                return (
                    f"carriage_drift: carriage at {position:.3f} m moved "
                    f"{abs(position - hold) * 1e3:.0f} mm while holding at {hold:.3f} m"
                )
        return None

    async def run(self) -> None:
        try:
            await self._watch()
        except Exception as exc:
            # Unwatched is not safe: a supervisor that broke faults the session on its way out.
            log.exception("supervisor failed")
            await self._trip(f"internal: supervisor: {type(exc).__name__}: {exc}")
            raise

    async def _watch(self) -> None:
        period = 1.0 / self._rules.rate_hz
        async with Ticker(period, max_overruns_in_row=10**6, timing_samples=0) as ticker:
            while True:
                await self._armed.wait()
                await ticker.next()
                reason = await self.check()
                self.checks += 1
                if reason is not None and self._armed.is_set():
                    self._armed.clear()
                    self.tripped = reason
                    log.error("supervisor_trip", reason=reason)
                    await self._trip(reason)
