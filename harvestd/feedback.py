"""What the robot senses of its own arm: pan and tilt from the step-pulse counter (corrected for
the gearboxes' backlash, ``control/backlash.py``), the carriage from its transducer when one is
fitted.

One reader with one staleness bound (``control.feedback_timeout_periods`` control periods):
the velocity loop, the supervisor and the systemd watchdog all read through it. A reading that
does not come within the bound, or that is older than it, is ``stale_feedback``; a counter
whose link fails is ``counter_lost`` (both cost the pan/tilt reference). Radians, metres,
seconds on the loop clock.
"""

from __future__ import annotations

import asyncio
import math

from harvestd.config import HarvestdConfig
from harvestd.config.arm import ArmConfig
from harvestd.control.backlash import BacklashEstimate
from harvestd.control.kinematics import ArmModel, Joints
from harvestd.drivers import CounterReading, Robot
from harvestd.errors import DeviceTimeout, DriverError, Fault, FaultKind, LinkLost


def counted_joints(arm: ArmConfig, pan_counts: int, tilt_counts: int) -> tuple[float, float]:
    """(pan, tilt) in radians for counts from the counter's zero at home."""
    home = ArmModel.from_config(arm).home
    return (
        home.pan_rad + pan_counts / arm.pan.counts_per_rad,
        home.tilt_rad + tilt_counts / arm.tilt.counts_per_rad,
    )


class Feedback:
    """Joint angles from the pulse counter, the carriage from the transducer when fitted.

    ``last_good_s`` is when a reading last passed the staleness check, ``joints`` the last
    joints read (None before the first), ``error`` why the last read failed (None if it did not).
    """

    def __init__(self, config: HarvestdConfig, robot: Robot) -> None:
        self._robot = robot
        arm = self._arm = config.arm
        home = ArmModel.from_config(arm).home
        self.stale_after_s = config.control.feedback_timeout_periods * config.control.period_s
        self.has_transducer = arm.prismatic.transducer_fitted and robot.prismatic.has_transducer
        self.last_good_s = -math.inf
        self.joints: Joints | None = None
        self.error: str | None = None
        self.readings = 0
        self._no_backlash_seen = BacklashEstimate(arm.pan.backlash_rad, arm.tilt.backlash_rad)
        self.backlash = self._no_backlash_seen
        # Without a transducer the carriage is where it was last sent (the carriage object
        # keeps this current).
        self.carriage_setpoint_m = home.prismatic_m

    def fresh(self, now_s: float) -> bool:
        """Whether a reading passed the staleness check within the bound before ``now_s``."""
        return now_s - self.last_good_s <= self.stale_after_s

    async def zero_at_home(self) -> None:
        """Declare the present pose the home pose (the counter has no absolute reference)."""
        try:
            await self._robot.counter.zero()
        except DriverError as exc:
            raise Fault(FaultKind.COUNTER_LOST, f"zero: {type(exc).__name__}: {exc}") from exc
        # Which side of the gap the joints sit on is not known at a declared home.
        self.backlash = self._no_backlash_seen

    def joints_from(self, reading: CounterReading) -> tuple[float, float]:
        """(pan, tilt) counted, in radians, for a counter reading (no backlash correction)."""
        return counted_joints(self._arm, reading.pan_counts, reading.tilt_counts)

    async def revolute(self, now_s: float) -> tuple[float, float]:
        """(pan, tilt) in radians: the counted angles corrected for the backlash by the last
        drive direction (``backlash``, updated), checked fresh. A ``Fault`` if the reading does
        not come within the bound (a dead link must not leave the servos blind for a whole
        reply-and-retry budget), is older than it, or the counter's link failed."""
        try:
            # asyncio.timeout, not wait_for: on 3.11 wait_for can swallow a cancel (an e-stop)
            # that arrives as the read completes.
            async with asyncio.timeout(self.stale_after_s):
                reading = await self._robot.counter.read()
        except TimeoutError:
            raise self._failed(
                Fault(
                    FaultKind.STALE_FEEDBACK,
                    f"no counter reading within {self.stale_after_s * 1e3:.1f} ms",
                )
            ) from None
        except DriverError as exc:
            raise self._failed(
                Fault(FaultKind.COUNTER_LOST, f"{type(exc).__name__}: {exc}")
            ) from exc
        age = now_s - reading.stamp_s
        if age > self.stale_after_s:
            raise self._failed(
                Fault(FaultKind.STALE_FEEDBACK, f"counter reading is {age * 1e3:.1f} ms old")
            )
        self.last_good_s = now_s
        self.error = None
        self.readings += 1
        self.backlash = self.backlash.update(*self.joints_from(reading))
        return self.backlash.believed

    def _failed(self, fault: Fault) -> Fault:
        self.error = fault.reason
        return fault

    async def carriage(self) -> float:
        """The carriage position: measured if a transducer is fitted, else the last set-point.
        A transducer whose link fails is ``carriage_lost``; a reading out of range is the
        sensor's fault."""
        if not self.has_transducer:
            return self.carriage_setpoint_m
        try:
            return (await self._robot.prismatic.read_position()).position_m
        except (LinkLost, DeviceTimeout) as exc:
            raise Fault(FaultKind.CARRIAGE_LOST, f"{type(exc).__name__}: {exc}") from exc

    async def read(self, now_s: float) -> Joints:
        """All three joints, checked fresh; kept as ``joints``."""
        pan, tilt = await self.revolute(now_s)
        self.joints = Joints(pan, tilt, await self.carriage())
        return self.joints
