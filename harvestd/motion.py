"""Approach and return: the carriage set-point goes out while, concurrently, the velocity loop
drives pan and tilt so the tube mouth's (y, z) tracks a quintic reference (paper Section III).

Feedback is the step-pulse counter (joint angle = home angle + counts / counts_per_rad) and, when
fitted, the carriage transducer. Base frame, metres, radians, seconds on the loop clock.
"""

from __future__ import annotations

import asyncio
import math
from dataclasses import dataclass, field

import structlog

from harvestd.carriage import Carriage
from harvestd.config import HarvestdConfig
from harvestd.control.kinematics import ArmModel, Joints, Point, forward, forward_yz, solve
from harvestd.control.laws import JointVelocity, lyapunov, open_loop, saturate
from harvestd.control.loop import LoopCounts, Ticker
from harvestd.control.trajectory import QuinticYZ, ReferenceSample, fastest_duration
from harvestd.drivers import Robot
from harvestd.errors import Fault, FaultKind
from harvestd.feedback import Feedback
from harvestd.records import Trace

log = structlog.get_logger(__name__)


@dataclass(frozen=True, slots=True)
class MotionResult:
    """How a move ended. ``error_m`` is the tube mouth's distance from the target as measured
    (pan/tilt from the counter corrected for backlash, carriage from the transducer or else its
    set-point). ``settled``: it ended with the carriage arrived and (y, z) within its law's end
    tolerance (eq. 8: ``control.settle_tolerance_m``; the baselines: ``tolerance_m``).
    ``accepted``: settled, or when ``settle_timeout_s`` ran out, the carriage arrived and (y, z)
    within ``control.tolerance_m``; a move that is not goes on all the same, as measured."""

    target: Point
    joints_target: Joints
    joints_final: Joints
    error_m: float
    yz_error_m: float
    duration_s: float
    settled: bool
    accepted: bool
    trace: Trace | None
    timing: dict[str, float]  # the control loop's tick timing over the move (LoopStats.summary)


@dataclass(frozen=True, slots=True)
class Zone:
    """A sphere about a move's target (``radius_m``, metres): ``entered`` is set once the tube
    mouth, as measured, is within it. Only a measured carriage counts (a set-point says where
    the carriage is going, not where it is); a radius of 0 is never entered."""

    radius_m: float
    entered: asyncio.Event = field(default_factory=asyncio.Event)

    def check(self, mouth: Point, target: Point) -> None:
        if self.entered.is_set() or self.radius_m <= 0.0:
            return
        offset = (mouth.x_m - target.x_m, mouth.y_m - target.y_m, mouth.z_m - target.z_m)
        if math.hypot(*offset) <= self.radius_m:
            self.entered.set()


def reference_for(
    config: HarvestdConfig, model: ArmModel, pan: float, tilt: float, target: Point
) -> QuinticYZ:
    """The quintic (y, z) reference a move from (pan, tilt) to ``target`` tracks: its duration
    configured, or the fastest the joint limits allow."""
    y0, z0 = forward_yz(model.links, pan, tilt)
    trajectory = config.control.trajectory
    duration = trajectory.duration_s
    if duration == "fastest":
        duration = fastest_duration(
            model,
            y0,
            z0,
            target.y_m,
            target.z_m,
            floor_s=trajectory.min_duration_s,
            headroom=trajectory.headroom,
        )
    return QuinticYZ(y0, z0, target.y_m, target.z_m, duration)


def _law(
    config: HarvestdConfig,
    model: ArmModel,
    law: str,
    pan: float,
    tilt: float,
    y: float,
    z: float,
    ref: ReferenceSample,
    acts: ReferenceSample,
) -> JointVelocity | None:
    """The joint velocities the law wants this tick (None: the servos' own position move):
    ``ref`` is the reference now, ``acts`` when the command will act (eq. 8's feed-forward;
    open loop, the paper's baseline, keeps ``ref``'s). ``tracking_error`` if (y, z) is off the
    reference beyond its bound."""
    control = config.control
    if law == "position":
        return None
    off_reference = math.hypot(y - ref.y_m, z - ref.z_m)
    if off_reference > control.tracking_error_limit_m:
        raise Fault(
            FaultKind.TRACKING_ERROR,
            f"(y, z) is {off_reference * 1e3:.1f} mm off the reference "
            f"(limit {control.tracking_error_limit_m * 1e3:.0f} mm)",
        )
    if law == "lyapunov":
        return lyapunov(model.links, pan, tilt, ref, control.k1_per_s, control.k2_per_s, acts)
    return open_loop(model.links, pan, tilt, ref)


async def move_to(
    config: HarvestdConfig,
    robot: Robot,
    feedback: Feedback,
    carriage: Carriage,
    target: Point,
    *,
    law: str | None = None,
    record_trace: bool = False,
    counts: LoopCounts | None = None,
    zone: Zone | None = None,
) -> MotionResult:
    """Move the tube mouth to ``target`` (base frame) with the configured (or given) law;
    ``zone`` is told when the mouth comes near the target.

    Raises ``UnreachableError`` before anything moves if a joint limit forbids the target, and
    ``Fault`` on stale feedback, a tracking error beyond its bound or a stalled carriage.
    Whatever happens, the servos are commanded to zero before this returns or raises.
    """
    model = ArmModel.from_config(config.arm)
    joints_target = solve(model, target)
    law = law or config.control.law
    control = config.control
    loop = asyncio.get_running_loop()
    t0 = loop.time()
    pan, tilt = await feedback.revolute(t0)
    reference = reference_for(config, model, pan, tilt, target)
    duration = reference.duration_s
    trace = Trace() if record_trace else None
    # Eq. 8 regulates (y, z) to the settle tolerance; the baselines have no feedback to do that
    # with and end, as the paper's did, within the looser acceptance.
    end_tolerance = control.settle_tolerance_m if law == "lyapunov" else control.tolerance_m
    lead = control.command_latency_s + 0.5 * control.period_s
    command = JointVelocity(0.0, 0.0)
    settled = False
    carriage_done = False
    yz_error = math.inf
    try:
        await carriage.go(joints_target.prismatic_m, t0)
        if law == "position":
            await robot.servos.move_to(joints_target.pan_rad, joints_target.tilt_rad)
        async with Ticker(control.period_s, control.max_overruns_in_row, counts=counts) as ticker:
            while True:
                tick = await ticker.next()
                t = tick.now_s - t0
                pan, tilt = await feedback.revolute(tick.now_s)
                ref = reference.sample(t)
                y, z = forward_yz(model.links, pan, tilt)
                # The command acts from command_latency_s after now for one period: eq. 8's
                # feed-forward is the reference's velocity in the middle of that.
                acts = reference.sample(t + lead)
                wanted = _law(config, model, law, pan, tilt, y, z, ref, acts)
                if wanted is not None:
                    command = saturate(
                        model.pan, model.tilt, pan, tilt, wanted, command, control.period_s
                    )
                    await robot.servos.set_velocity(command.pan_rad_s, command.tilt_rad_s)
                carriage_done = await carriage.tick(tick.now_s, control.period_s)
                yz_error = math.hypot(y - target.y_m, z - target.z_m)
                if zone is not None and carriage.measured:
                    zone.check(forward(model.links, Joints(pan, tilt, carriage.position_m)), target)
                if trace is not None:
                    d = carriage.position_m if carriage.measured else carriage.setpoint_m
                    x = forward(model.links, Joints(pan, tilt, d)).x_m
                    trace.append(
                        t,
                        mouth=(x, y, z),
                        ref_yz=(ref.y_m, ref.z_m),
                        joints=(pan, tilt, d),
                        w_pan=command.pan_rad_s,
                        w_tilt=command.tilt_rad_s,
                    )
                if t >= duration:
                    # The reference holds at the target; the move ends once both ends are in:
                    # the carriage arrived and (y, z) within the law's end tolerance.
                    if carriage_done and yz_error <= end_tolerance:
                        settled = True
                        break
                    if t >= duration + control.settle_timeout_s:
                        break
    finally:
        await robot.servos.stop()
    await carriage.finish()
    if not carriage_done:
        raise carriage.stalled(duration + control.settle_timeout_s)
    final = Joints(pan, tilt, carriage.position_m if carriage.measured else carriage.target_m)
    reached = forward(model.links, final)
    error = math.dist((reached.x_m, reached.y_m, reached.z_m), (target.x_m, target.y_m, target.z_m))
    accepted = settled or yz_error <= control.tolerance_m
    if not settled:
        log.warning("move_unsettled", yz_error_mm=round(yz_error * 1e3, 2), accepted=accepted)
    return MotionResult(
        target=target,
        joints_target=joints_target,
        joints_final=final,
        error_m=error,
        yz_error_m=yz_error,
        duration_s=loop.time() - t0,
        settled=settled,
        accepted=accepted,
        trace=trace,
        timing=ticker.stats.summary(),
    )
