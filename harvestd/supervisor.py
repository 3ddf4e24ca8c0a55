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

from harvestd.carriage import Carriage
from harvestd.config import HarvestdConfig
from harvestd.control.loop import Ticker
from harvestd.errors import Fault, FaultKind
from harvestd.feedback import Feedback
from harvestd.tasks import OwnedLoop

log = structlog.get_logger(__name__)

BY = "supervisor"


class Supervisor(OwnedLoop):
    """Runs while ``async with supervisor`` lasts; ``trip(fault)`` is awaited once per fault,
    then checking pauses until ``rearm()``. Paused, it goes on reading the feedback, so that
    ``feedback.fresh`` says whether the daemon can see its robot, faulted or not."""

    task_name = "harvestd-supervisor"

    def __init__(
        self,
        config: HarvestdConfig,
        feedback: Feedback,
        carriage: Carriage,
        trip: Callable[[Fault], Awaitable[None]],
    ) -> None:
        self._config = config
        self._rules = config.supervisor
        self._feedback = feedback
        self._carriage = carriage
        self._trip = trip
        self.armed = True
        self.tripped: Fault | None = None
        self.checks = 0
        self.last_seen_s = -math.inf  # when a round last read fresh feedback (loop clock)
        self._lost = False  # the feedback, as last logged
        self._period_s = 1.0 / config.supervisor.rate_hz

    def seeing(self) -> bool:
        """Whether it runs and read fresh feedback within its last two rounds: the daemon can
        see its robot (faulted or not). The systemd watchdog pings only while this holds."""
        now = asyncio.get_running_loop().time()
        return self.running and now - self.last_seen_s <= 2 * self._period_s

    def rearm(self) -> None:
        self.tripped = None
        self.armed = True

    async def check(self) -> Fault | None:
        """One round of checks; the fault it finds, or None. A loss of the feedback is logged
        when it begins and when it ends."""
        try:
            found = await self._check()
        except Fault as fault:  # the feedback's own: stale, or a link that failed
            if not self._lost:
                log.warning("feedback lost", error=fault.reason)
                self._lost = True
            return Fault(fault.kind, fault.detail, by=BY)
        if self._lost:
            log.info("feedback back")
            self._lost = False
        return found

    async def _check(self) -> Fault | None:
        rules = self._rules
        arm = self._config.arm
        now = asyncio.get_running_loop().time()
        joints = await self._feedback.read(now)
        self.last_seen_s = now
        pan, tilt, position = joints.pan_rad, joints.tilt_rad, joints.prismatic_m
        margin = math.radians(rules.joint_margin_deg)
        for name, value, joint in (("pan", pan, arm.pan), ("tilt", tilt, arm.tilt)):
            if not joint.min_rad - margin <= value <= joint.max_rad + margin:
                return Fault(
                    FaultKind.JOINT_LIMIT,
                    f"{name} at {math.degrees(value):.2f} deg, limit "
                    f"[{joint.min_deg:.2f}, {joint.max_deg:.2f}] deg",
                    by=BY,
                )
        if not self._carriage.measured:
            return None
        lo, hi = arm.prismatic.min_m, arm.prismatic.max_m
        if not lo - rules.carriage_margin_m <= position <= hi + rules.carriage_margin_m:
            return Fault(
                FaultKind.CARRIAGE_RANGE,
                f"carriage at {position:.3f} m, stroke [{lo:.3f}, {hi:.3f}] m",
                by=BY,
            )
        hold = self._carriage.hold_m
        if hold is not None and abs(position - hold) > rules.carriage_drift_m:
            return Fault(
                FaultKind.CARRIAGE_DRIFT,
                f"carriage at {position:.3f} m moved {abs(position - hold) * 1e3:.0f} mm "
                f"while holding at {hold:.3f} m",
                by=BY,
            )
        return None

    async def run(self) -> None:
        try:
            await self._watch()
        except Exception as exc:
            # Unwatched is not safe: a supervisor that broke faults the session on its way out.
            log.exception("supervisor failed")
            await self._trip(
                Fault(FaultKind.SUPERVISOR_FAILED, f"{type(exc).__name__}: {exc}", by=BY)
            )
            raise

    async def _watch(self) -> None:
        async with Ticker(self._period_s, max_overruns_in_row=10**6, timing_samples=0) as ticker:
            while True:
                await ticker.next()
                fault = await self.check()
                self.checks += 1
                if fault is not None and self.armed:
                    self.armed = False
                    self.tripped = fault
                    log.error("supervisor_trip", reason=fault.reason, fault_kind=str(fault.kind))
                    await self._trip(fault)
