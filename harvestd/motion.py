"""Approach and return: the carriage set-point goes out while, concurrently, the velocity loop
drives pan and tilt so the tube mouth's (y, z) tracks a quintic reference (paper Section III).

Feedback is the step-pulse counter (joint angle = home angle + counts / counts_per_rad) and, when
fitted, the carriage transducer. Base frame, metres, radians, seconds on the loop clock.
"""

from __future__ import annotations

import asyncio
import math
from collections import deque
from dataclasses import dataclass

from harvestd.config import HarvestdConfig
from harvestd.control.kinematics import ArmModel, Joints, Point, forward, forward_yz, solve
from harvestd.control.laws import JointVelocity, lyapunov, open_loop, saturate
from harvestd.control.loop import Ticker
from harvestd.control.prismatic import PrismaticPI, s2_setpoint
from harvestd.control.trajectory import QuinticYZ, fastest_duration
from harvestd.drivers import CounterReading, Robot
from harvestd.errors import HarvestdError
from harvestd.records import Trace

# A carriage whose readings spread less than this over the window has stopped: above the BTL6
# reading's noise and step, below what a carriage still on its way covers in the window.
CARRIAGE_STILL_M = 0.002
CARRIAGE_STILL_WINDOW_S = 0.1
# S2 legs after the first, when the transducer shows the carriage stopped off its target.
_SETPOINT_TRIMS = 2
# The S2 makes no move for a set-point change within its dead band (a few millimetres).
_S2_MIN_LEG_M = 0.005
# The S2's overrun before one is measured: the paper's S2 stopped at 0.111 / 0.208 / 0.311 m
# for 0.1 / 0.2 / 0.3 m set-points.
_S2_OVERRUN_PRIOR_M = 0.010
# A learnt S2 overrun beyond this is a disturbance, not the valve's steady error.
_S2_MAX_OVERRUN_M = 0.05


class MotionFault(HarvestdError):
    """The motion cannot go on safely; ``kind`` names the fault for the record."""

    def __init__(self, kind: str, message: str) -> None:
        self.kind = kind
        super().__init__(f"{kind}: {message}")


@dataclass(frozen=True, slots=True)
class MotionResult:
    """How a move ended. ``error_m`` is the tube mouth's distance from the target as measured
    (pan/tilt from the counter, carriage from the transducer or else its set-point)."""

    target: Point
    joints_target: Joints
    joints_final: Joints
    error_m: float
    yz_error_m: float
    duration_s: float
    settled: bool
    trace: Trace | None


class Feedback:
    """Joint angles from the pulse counter, the carriage from the transducer when fitted."""

    def __init__(self, config: HarvestdConfig, robot: Robot) -> None:
        self._robot = robot
        arm = config.arm
        self._pan_cpr = arm.pan.counts_per_rad
        self._tilt_cpr = arm.tilt.counts_per_rad
        self._pan0 = math.radians(arm.home.pan_deg)
        self._tilt0 = math.radians(arm.home.tilt_deg)
        self._stale_s = config.control.feedback_timeout_periods * config.control.period_s
        self.has_transducer = arm.prismatic.transducer_fitted and robot.prismatic.has_transducer
        self.carriage_setpoint_m = arm.home.prismatic_m
        # How far past its set-point the S2 stopped on its last measured leg, in the direction
        # of travel (metres); the next set-points allow for it.
        self.s2_overrun_m = _S2_OVERRUN_PRIOR_M

    async def zero_at_home(self) -> None:
        """Declare the present pose the home pose (the counter has no absolute reference)."""
        await self._robot.counter.zero()

    def joints_from(self, reading: CounterReading) -> tuple[float, float]:
        """(pan, tilt) in radians for a counter reading."""
        return (
            self._pan0 + reading.pan_counts / self._pan_cpr,
            self._tilt0 + reading.tilt_counts / self._tilt_cpr,
        )

    async def revolute(self, now_s: float) -> tuple[float, float]:
        """(pan, tilt) in radians; ``MotionFault('stale_feedback')`` if the reading is old, or
        does not come within the same bound (a dead link must not leave the servos blind for a
        whole reply-and-retry budget)."""
        try:
            # asyncio.timeout, not wait_for: on 3.11 wait_for can swallow a cancel (an e-stop)
            # that arrives as the read completes.
            async with asyncio.timeout(self._stale_s):
                reading = await self._robot.counter.read()
        except TimeoutError:
            raise MotionFault(
                "stale_feedback", f"no counter reading within {self._stale_s * 1e3:.1f} ms"
            ) from None
        age = now_s - reading.stamp_s
        if age > self._stale_s:
            raise MotionFault("stale_feedback", f"counter reading is {age * 1e3:.1f} ms old")
        return self.joints_from(reading)

    async def carriage(self) -> float:
        """The carriage position: measured if a transducer is fitted, else the last set-point."""
        if not self.has_transducer:
            return self.carriage_setpoint_m
        return (await self._robot.prismatic.read_position()).position_m

    async def joints(self, now_s: float) -> Joints:
        pan, tilt = await self.revolute(now_s)
        return Joints(pan, tilt, await self.carriage())


class _Carriage:
    """Drives the carriage to D_d in the configured mode and says whether it is there."""

    def __init__(self, config: HarvestdConfig, robot: Robot, feedback: Feedback) -> None:
        self._robot = robot
        self._feedback = feedback
        self._mode = config.arm.prismatic.mode
        self._lower_m = config.arm.prismatic.min_m
        self._upper_m = config.arm.prismatic.max_m
        self._tolerance = config.control.prismatic_tolerance_m
        self._pi = PrismaticPI.from_config(config.arm.prismatic.pi)
        self._target = feedback.carriage_setpoint_m
        self._history: deque[tuple[float, float]] = deque()
        self._blind_done_s = 0.0
        self._leg: tuple[float, float] | None = None  # (start, set-point) of the S2's leg
        self._trims_left = 0
        self.position_m = feedback.carriage_setpoint_m

    async def start(self, target_m: float, now_s: float) -> None:
        travel = abs(target_m - self._feedback.carriage_setpoint_m)
        self._target = target_m
        self._feedback.carriage_setpoint_m = target_m
        self._history.clear()
        self._pi.reset()
        # Without a transducer, all we know is that the S2 settles a full stroke within ~1 s.
        self._blind_done_s = now_s + 0.2 + 1.3 * travel
        if self._mode != "s2_setpoint":
            return
        if not self._feedback.has_transducer:
            await self._robot.prismatic.set_target(target_m)
            return
        self._trims_left = _SETPOINT_TRIMS
        self.position_m = await self._feedback.carriage()
        await self._next_leg()

    async def _next_leg(self) -> None:
        """Send the S2 the set-point of its next leg from ``position_m``; none if it is there
        (a leg that short would not move)."""
        self._leg = None
        if abs(self.position_m - self._target) <= self._tolerance:
            return
        command = s2_setpoint(
            self._target,
            self.position_m,
            self._feedback.s2_overrun_m,
            _S2_MIN_LEG_M,
            self._lower_m,
            self._upper_m,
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
        at_an_end = not (
            self._lower_m + self._tolerance < self.position_m < self._upper_m - self._tolerance
        )
        if abs(travel) < _S2_MIN_LEG_M or at_an_end:
            return  # no move, or one the stroke's end stopped
        overrun = math.copysign(1.0, travel) * (self.position_m - command)
        self._feedback.s2_overrun_m = min(max(overrun, -_S2_MAX_OVERRUN_M), _S2_MAX_OVERRUN_M)

    async def tick(self, now_s: float, dt_s: float) -> bool:
        """One control period; whether the carriage is now settled at its target: within
        tolerance and still (or, the S2's legs spent, still within three tolerances)."""
        if not self._feedback.has_transducer:
            return now_s >= self._blind_done_s
        self.position_m = position = await self._feedback.carriage()
        if self._mode == "host_pi":
            await self._robot.prismatic.set_valve(self._pi.step(self._target, position, dt_s))
        history = self._history
        history.append((now_s, position))
        while history[0][0] < now_s - CARRIAGE_STILL_WINDOW_S:
            history.popleft()
        span = now_s - history[0][0]
        moved = max(p for _, p in history) - min(p for _, p in history)
        if span < 0.9 * CARRIAGE_STILL_WINDOW_S or moved >= CARRIAGE_STILL_M:
            return False
        if self._mode == "s2_setpoint":
            self._learn_overrun()
        off = abs(position - self._target)
        if off <= self._tolerance:
            return True
        if self._mode != "s2_setpoint":
            return False  # the PI's integral is still working the error off
        if self._trims_left > 0:
            self._trims_left -= 1
            await self._next_leg()
            history.clear()
            return False
        return off <= 3 * self._tolerance

    async def finish(self) -> None:
        if self._mode == "host_pi":
            await self._robot.prismatic.hold()


async def move_to(
    config: HarvestdConfig,
    robot: Robot,
    feedback: Feedback,
    target: Point,
    *,
    law: str | None = None,
    record_trace: bool = False,
) -> MotionResult:
    """Move the tube mouth to ``target`` (base frame) with the configured (or given) law.

    Raises ``UnreachableError`` before anything moves if a joint limit forbids the target, and
    ``MotionFault`` on stale feedback or a tracking error beyond its bound. Whatever happens, the
    servos are commanded to zero before this returns or raises.
    """
    model = ArmModel.from_config(config.arm)
    joints_target = solve(model, target)
    law = law or config.control.law
    control = config.control
    loop = asyncio.get_running_loop()
    t0 = loop.time()
    pan, tilt = await feedback.revolute(t0)
    y0, z0 = forward_yz(model.links, pan, tilt)
    duration = control.trajectory.duration_s
    if duration == "fastest":
        duration = fastest_duration(
            model, y0, z0, target.y_m, target.z_m, floor_s=control.trajectory.min_duration_s
        )
    reference = QuinticYZ(y0, z0, target.y_m, target.z_m, duration)
    trace = Trace() if record_trace else None
    carriage = _Carriage(config, robot, feedback)
    command = JointVelocity(0.0, 0.0)
    settled = False
    carriage_done = False
    yz_error = math.inf
    try:
        await carriage.start(joints_target.prismatic_m, t0)
        if law == "position":
            await robot.servos.move_to(joints_target.pan_rad, joints_target.tilt_rad)
        async with Ticker(control.period_s, control.max_overruns_in_row) as ticker:
            while True:
                tick = await ticker.next()
                t = tick.now_s - t0
                pan, tilt = await feedback.revolute(tick.now_s)
                ref = reference.sample(t)
                y, z = forward_yz(model.links, pan, tilt)
                off_reference = math.hypot(y - ref.y_m, z - ref.z_m)
                if law != "position" and off_reference > control.tracking_error_limit_m:
                    raise MotionFault(
                        "tracking_error",
                        f"(y, z) is {off_reference * 1e3:.1f} mm off the reference "
                        f"(limit {control.tracking_error_limit_m * 1e3:.0f} mm)",
                    )
                if law == "lyapunov":
                    wanted = lyapunov(
                        model.links, pan, tilt, ref, control.k1_per_s, control.k2_per_s
                    )
                elif law == "open_loop":
                    wanted = open_loop(model.links, pan, tilt, ref)
                else:
                    wanted = None
                if wanted is not None:
                    command = saturate(
                        model.pan, model.tilt, pan, tilt, wanted, command, control.period_s
                    )
                    await robot.servos.set_velocity(command.pan_rad_s, command.tilt_rad_s)
                carriage_done = await carriage.tick(tick.now_s, control.period_s)
                yz_error = math.hypot(y - target.y_m, z - target.z_m)
                if trace is not None:
                    trace.append(t, y, z, ref.y_m, ref.z_m, command.pan_rad_s, command.tilt_rad_s)
                if t >= duration:
                    if yz_error <= control.tolerance_m and carriage_done:
                        settled = True
                        break
                    if t >= duration + control.settle_timeout_s:
                        break
    finally:
        await robot.servos.stop()
    await carriage.finish()
    if not carriage_done:
        where = f"at {carriage.position_m:.3f} m" if feedback.has_transducer else "unmeasured"
        raise MotionFault(
            "carriage_stalled",
            f"carriage did not reach {joints_target.prismatic_m:.3f} m within "
            f"{duration + control.settle_timeout_s:.2f} s ({where})",
        )
    final = Joints(
        pan, tilt, carriage.position_m if feedback.has_transducer else joints_target.prismatic_m
    )
    reached = forward(model.links, final)
    error = math.dist((reached.x_m, reached.y_m, reached.z_m), (target.x_m, target.y_m, target.z_m))
    return MotionResult(
        target=target,
        joints_target=joints_target,
        joints_final=final,
        error_m=error,
        yz_error_m=yz_error,
        duration_s=loop.time() - t0,
        settled=settled,
        trace=trace,
    )
