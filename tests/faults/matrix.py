"""The fault matrix: every named fault of the simulator, and stop and e-stop, injected at a point
of the pick cycle on the simulated robot (virtual time), judged from the plant's own trace.

One case = one fault at one injection point. The session harvests a two-apple tree; when the
phase of the point starts (the session's ``phase`` event), the fault is injected (or stop /
e-stop requested) at once or ``offset_s`` into the phase. What is measured (``CaseResult``):

- when the fault became *detectable*: the latest moment the design's own rule must have seen
  it (``tests/faults/detectable.py``, one rule per fault, from the config and the trace);
- the plant's last step pulse and last unsafe vacuum sample after the fault, from
  ``world.trace`` (1 ms samples);
- the state, the fault (its kind, and its reason for people) and the pick records;
- recovery: ``reset()`` while the cause is still there, then clear it, reset, home and pick a
  fresh apple.

A case is judged by fault kinds (``FaultKind``), never by a message's text.

The faults and their points are ``tests/faults/specs.py``. ``tests/faults/test_matrix.py``
asserts on the results; ``bench/fault_table.py`` writes the table of
``docs/safety.md`` from them. Times are loop (virtual) seconds.
"""

from __future__ import annotations

import asyncio
import dataclasses
import functools
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from harvestd import clock
from harvestd.config import HarvestdConfig, parse_config
from harvestd.control.kinematics import Point
from harvestd.drivers.sim.backend import SimRobot, open_sim_robot
from harvestd.drivers.sim.scene import Apple, AppleState
from harvestd.drivers.sim.world import World
from harvestd.errors import HarvestdError, NotReady, ResetRefused
from harvestd.events import Event, PhaseEvent, RecordEvent, StateEvent
from harvestd.fsm import HALTED_STATES
from harvestd.session import PickSession
from harvestd.vision import PerceptionRunner
from tests.faults.by_hand import push_home_by_hand
from tests.faults.detectable import Mark, detectable_s, motions_of, pose_error_m
from tests.faults.specs import (
    FAULTS,
    FAULTS_BY_KEY,
    POINTS_BY_NAME,
    FaultSpec,
    InjectionPoint,
    Kind,
)

# The tree of every case: two apples well inside the workspace, in view, apart, and clear of the
# end-effector's marker plate as the camera sees it with the arm at home (it hid one at z 0.12).
APPLES_M: tuple[tuple[float, float, float], ...] = ((1.00, 0.02, 0.24), (1.02, 0.22, -0.06))
APPLE_RADIUS_M = 0.04
# The apple hung for the recovery pick: below the end-effector's marker plate as the camera sees
# it with the arm at home (the plate would hide an apple at (0.98, 0.12, 0.02)).
FRESH_APPLE_M = (0.98, 0.12, -0.15)
# Half the D435i's resolution (same field of view): rendering the tree is most of a case's wall
# time, and the detector's sizes are fractions of the image.
SCENARIO_YAML = """
sim:
  seed: 3
camera:
  intrinsics: {width_px: 640, height_px: 360, fx_px: 455.0, fy_px: 455.0, cx_px: 320.0,
               cy_px: 180.0}
"""
# Wait after the harvest ends before the trace is read: commands sent by the safe state take
# the link latency to act.
_SETTLE_S = 0.3


@dataclass(slots=True)
class CaseResult:
    """What one case measured. Times are loop seconds; ``None`` where it does not apply."""

    key: str
    point: str
    kind: Kind
    inject_s: float
    detectable_s: float | None
    ended_s: float | None  # the session entered faulted / stopped
    state: str
    fault_kind: str | None  # the kind of the fault that holds the session (a FaultKind value)
    fault_by: str  # who saw it ("supervisor"), or ""
    fault_reason: str | None  # the same, for people
    # (outcome, fault_kind, fault reason) of every record after injection
    records: list[tuple[str, str | None, str | None]]
    last_pulse_s: float | None  # the last 1 ms sample with step pulses on either axis
    last_unsafe_vacuum_s: float | None  # the last sample with the vacuum not in its safe state
    vacuum_safe_at_end: bool
    valve_holding_at_end: bool
    affected_apple: str | None  # the plant's state of the apple of the first record after it
    pose_error_m: float  # the worst true-vs-counted tube mouth at any event after the fault
    reset_while_active: str  # "accepted", "not needed" or "refused" (ResetRefused)
    reset_refusal: str | None  # the refusal's message, for people
    persisting_kind: str | None  # refused: the kind the supervisor's check still finds
    home_refused: str | None  # home's refusal after the reset (a lost pan/tilt reference)
    reference_lost_kind: str | None  # then: the kind of the fault that lost the reference
    home_refused_pulses: int  # 1 ms samples with step pulses while homing was refused (none)
    recovered_outcome: str  # the fresh apple's pick after clear, reset, home (or the error)
    home_error_m: float | None  # true tube mouth to the true home after re-homing
    period_s: float
    supervisor_period_s: float
    notes: list[str] = field(default_factory=list)

    @property
    def safe_at_s(self) -> float | None:
        """When the plant was last unsafe after the fault (pulses on, vacuum not safe)."""
        times = [t for t in (self.last_pulse_s, self.last_unsafe_vacuum_s) if t is not None]
        return max(times) if times else None

    def to_json(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}


def scenario_config() -> HarvestdConfig:
    return parse_config(SCENARIO_YAML, "<fault matrix>")


def _apple(apple_id: int, centre: tuple[float, float, float]) -> Apple:
    return Apple(apple_id, np.array(centre, dtype=np.float64), APPLE_RADIUS_M, (190, 40, 40))


class _Case:
    """The running case: injects the fault when its point comes, and keeps the marks."""

    def __init__(
        self, spec: FaultSpec, point: InjectionPoint, world: World, session: PickSession
    ) -> None:
        self.spec = spec
        self.point = point
        self.world = world
        self.session = session
        self.marks: list[Mark] = []
        self.inject_s: float | None = None
        self.inject_counts: tuple[int, int] = (0, 0)
        self.first_record_after: str | None = None
        self._armed = False

    def on_event(self, event: Event) -> None:
        loop = asyncio.get_running_loop()
        self.world.advance_to(loop.time())
        self.marks.append(
            Mark(
                loop.time(),
                event,
                (self.world.pan.counted, self.world.tilt.counted),
                self.world.joint_truth(),
            )
        )
        if (
            self.inject_s is None
            and not self._armed
            and isinstance(event, PhaseEvent)
            and event.phase == self.point.phase
            and event.status == "start"
        ):
            self._armed = True
            if self.point.offset_s > 0.0:
                loop.call_later(self.point.offset_s, self.inject)
            else:
                self.inject()
        if (
            isinstance(event, RecordEvent)
            and self.inject_s is not None
            and self.first_record_after is None
        ):
            self.first_record_after = event.pick_id
            if self.spec.kind in ("tolerable", "undetected") and self.spec.sim_name is not None:
                self.world.faults.clear(self.spec.sim_name)  # the harvest must go on after it

    def inject(self) -> None:
        loop = asyncio.get_running_loop()
        self.world.advance_to(loop.time())
        self.inject_s = loop.time()
        self.inject_counts = (self.world.pan.counted, self.world.tilt.counted)
        spec = self.spec
        if spec.sim_name is not None:
            self.world.faults.inject(spec.sim_name, **spec.params)
        elif spec.rule_key == "stop":
            self.session.request_stop()
        else:
            self.session.request_estop()


def _trace_after(
    world: World, since_s: float, safe_vacuum_on: bool
) -> tuple[float | None, float | None]:
    """The last samples from ``since_s`` on with step pulses, and with the vacuum unsafe."""
    last_pulse: float | None = None
    last_unsafe: float | None = None
    for sample in world.trace:
        if sample.t_s < since_s:
            continue
        if sample.pan_pulse_hz != 0.0 or sample.tilt_pulse_hz != 0.0:
            last_pulse = sample.t_s
        if sample.vacuum_on != safe_vacuum_on:
            last_unsafe = sample.t_s
    return last_pulse, last_unsafe


async def _run_case(spec: FaultSpec, point: InjectionPoint) -> CaseResult:
    config = parse_config(SCENARIO_YAML + spec.yaml, "<fault matrix>")
    period = config.control.period_s
    safe_on = config.pick.vacuum.safe_state == "on"
    loop = asyncio.get_running_loop()
    async with open_sim_robot(config) as sim, PerceptionRunner(config) as locate:
        world = sim.world
        world.replace_apples([_apple(i, c) for i, c in enumerate(APPLES_M)])
        # No platform: when the tree is done the harvest ends (the soak covers moving on).
        robot: SimRobot = dataclasses.replace(sim, platform=None)
        holder: list[_Case] = []
        session = PickSession(
            config,
            robot,
            locate,
            on_event=lambda e: holder[0].on_event(e),
            find_marker=locate.find_marker,
        )
        case = _Case(spec, point, world, session)
        holder.append(case)
        async with session:
            await session.home()
            await session.harvest(len(APPLES_M) + 1)
            await asyncio.sleep(_SETTLE_S)
            world.advance_to(loop.time())
            return await _measure(config, spec, point, case, session, robot, period, safe_on)


async def _measure(
    config: HarvestdConfig,
    spec: FaultSpec,
    point: InjectionPoint,
    case: _Case,
    session: PickSession,
    robot: SimRobot,
    period: float,
    safe_on: bool,
) -> CaseResult:
    world = robot.world
    if case.inject_s is None:
        raise AssertionError(f"{spec.key} at {point.name}: the phase never started")
    inject_s = case.inject_s
    # Records of this harvest after the fault, and the approach targets of every pick.
    records = list(session.records)
    record_ids = [m.event.pick_id for m in case.marks if isinstance(m.event, RecordEvent)]
    after: list[tuple[str, str | None, str | None]] = [
        (str(r.outcome), r.fault_kind, r.fault)
        for r in records
        if case.first_record_after is not None
        and record_ids.index(r.pick_id) >= record_ids.index(case.first_record_after)
    ]
    motions = motions_of(config, case.marks, _approach_targets(case.marks, records))
    detectable = detectable_s(
        spec, config, inject_s, case.inject_counts, case.marks, motions, world
    )
    ended = [
        m.t_s
        for m in case.marks
        if isinstance(m.event, StateEvent)
        and m.event.state in ("faulted", "stopped")
        and m.t_s >= inject_s
    ]
    last_pulse, last_unsafe = _trace_after(world, inject_s, safe_on)
    last = world.trace[-1]
    affected = _affected_apple(world, session, case.first_record_after)
    pose_error = max(
        (pose_error_m(config, m) for m in case.marks if m.t_s >= inject_s), default=0.0
    )
    result = CaseResult(
        key=spec.key,
        point=point.name,
        kind=spec.kind,
        inject_s=inject_s,
        detectable_s=detectable,
        ended_s=ended[0] if ended else None,
        state=session.state,
        fault_kind=_held_kind(session),
        fault_by=session.fault.by if session.fault is not None and _held_kind(session) else "",
        fault_reason=session.fault_reason,
        records=after,
        last_pulse_s=last_pulse,
        last_unsafe_vacuum_s=last_unsafe,
        vacuum_safe_at_end=last.vacuum_on == safe_on,
        valve_holding_at_end=math.isnan(last.valve_setpoint_m) and math.isnan(last.valve_volts),
        affected_apple=affected,
        pose_error_m=pose_error,
        reset_while_active="",
        reset_refusal=None,
        persisting_kind=None,
        home_refused=None,
        reference_lost_kind=None,
        home_refused_pulses=0,
        recovered_outcome="",
        home_error_m=None,
        period_s=period,
        supervisor_period_s=1.0 / config.supervisor.rate_hz,
    )
    await _recover(spec, robot, session, result)
    return result


def _held_kind(session: PickSession) -> str | None:
    """The kind of the fault (or stop) that holds the session halted, else None."""
    if session.state not in HALTED_STATES or session.fault is None:
        return None
    return str(session.fault.kind)


def _approach_targets(marks: list[Mark], records: list[Any]) -> list[Point]:
    """The (y, z) target of each approach in order: a pick's record holds its target, and a
    pick with retries approached it once per attempt."""
    out: list[Point] = []
    by_id = {r.pick_id: r for r in records}
    # Records are written after their approaches; walk the marks and attribute approaches to
    # the next record.
    pending = 0
    for mark in marks:
        ev = mark.event
        if isinstance(ev, PhaseEvent) and ev.phase == "approach" and ev.status == "start":
            pending += 1
        elif isinstance(ev, RecordEvent):
            record = by_id.get(ev.pick_id)
            if record is not None and record.target_base_m is not None:
                out.extend([Point(*record.target_base_m)] * pending)
            pending = 0
    return out


def _affected_apple(world: World, session: PickSession, pick_id: str | None) -> str | None:
    """The plant's state of the apple nearest the target of record ``pick_id``."""
    record = next((r for r in session.records if r.pick_id == pick_id), None)
    if record is None or record.target_base_m is None:
        return None
    target = record.target_base_m
    apples = world.scene.apples
    nearest = min(apples, key=lambda a: math.dist(tuple(a.rest_m), target))
    return nearest.state.value


async def _recover(
    spec: FaultSpec, robot: SimRobot, session: PickSession, result: CaseResult
) -> None:
    """Reset while the cause is active; then clear it, reset, home (if home is refused for a
    lost reference: the operator puts the arm home and declares it) and pick a fresh apple."""
    world = robot.world
    if session.state in ("faulted", "stopped"):
        try:
            await session.reset()
            result.reset_while_active = "accepted"
        except ResetRefused as exc:
            result.reset_while_active = "refused"
            result.reset_refusal = str(exc)
            # The refusal's message names the cause for people; what it is, is the kind the
            # supervisor's check (the reset's own) still finds.
            persisting = await session.supervisor.check()
            result.persisting_kind = None if persisting is None else str(persisting.kind)
        except HarvestdError as exc:
            result.reset_while_active = f"error: {type(exc).__name__}"
            result.reset_refusal = str(exc)
    else:
        result.reset_while_active = "not needed"
    if spec.sim_name is not None:
        world.faults.clear(spec.sim_name)
    # The operator's routine: wait until the cause has cleared (a lost link comes back after
    # the link's back-off, up to 2 s), as the supervisor's own check sees it.
    for _ in range(60):
        await asyncio.sleep(0.05)
        if await session.supervisor.check() is None:
            break
    try:
        if session.state in ("faulted", "stopped"):
            await session.reset()
        loop = asyncio.get_running_loop()
        world.advance_to(loop.time())
        home_asked_s = loop.time()
        try:
            await session.home()
        except NotReady as exc:
            if session.reference_lost is None:
                raise
            world.advance_to(loop.time())
            result.home_refused = str(exc)
            result.reference_lost_kind = str(session.reference_lost.kind)
            result.home_refused_pulses = sum(
                1
                for sample in world.trace
                if sample.t_s >= home_asked_s and (sample.pan_pulse_hz or sample.tilt_pulse_hz)
            )
            push_home_by_hand(robot)
            await session.home(declare=True)
        world.advance_to(asyncio.get_running_loop().time())
        mouth = world.tube_mouth_m()
        result.home_error_m = math.dist((mouth.x_m, mouth.y_m, mouth.z_m), world.home_mouth)
        fresh = _apple(100, FRESH_APPLE_M)
        world.replace_apples([fresh])
        summary = await session.harvest(session.session.picks_attempted + 1)
        outcomes = [r.outcome for r in summary.records]
        result.recovered_outcome = ",".join(outcomes) or f"no pick (state {session.state})"
        if fresh.state is not AppleState.HARVESTED:
            result.notes.append(f"fresh apple ended {fresh.state.value}")
    except HarvestdError as exc:
        result.recovered_outcome = f"error: {exc}"


@functools.cache
def run_case(key: str, point: str) -> CaseResult:
    """Run one case on virtual time (cached: the matrix tests and the doc check share it)."""
    spec = FAULTS_BY_KEY[key]
    where = POINTS_BY_NAME[point]
    return clock.run(_run_case(spec, where), realtime=False)


def _ms(seconds: float) -> float:
    return round(seconds * 1e3, 1)


def case_times_ms(result: CaseResult) -> dict[str, float | None]:
    """A case's times, ms: fault to detectable; detectable to safe (the last sample with pulses
    or the vacuum unsafe, 0 if none was after detectable); fault to safe (the sum); fault to
    the state that names it. None where the fault never became detectable."""
    detectable = result.detectable_s
    if detectable is None:
        return {
            "to_detectable_ms": None,
            "reaction_ms": None,
            "fault_to_safe_ms": None,
            "to_state_ms": None
            if result.ended_s is None
            else _ms(result.ended_s - result.inject_s),
        }
    safe = result.safe_at_s
    reaction = max(0.0, (safe if safe is not None else detectable) - detectable)
    return {
        "to_detectable_ms": _ms(detectable - result.inject_s),
        "reaction_ms": _ms(reaction),
        "fault_to_safe_ms": _ms(detectable + reaction - result.inject_s),
        "to_state_ms": None if result.ended_s is None else _ms(result.ended_s - result.inject_s),
    }


@dataclass(frozen=True, slots=True)
class Row:
    """One fault's line of the safety table: the worst of its cases."""

    spec: FaultSpec
    points: tuple[str, ...]
    to_detectable_ms: float | None
    reaction_ms: float | None
    fault_to_safe_ms: float | None
    to_state_ms: float | None
    outcomes: tuple[str, ...]
    worst_at: dict[str, str]  # time name -> the injection point of its worst


def summarise(results: list[CaseResult]) -> list[Row]:
    """The worst times of each fault over its injection points, in the order of ``FAULTS``."""
    rows = []
    for spec in FAULTS:
        mine = [r for r in results if r.key == spec.key]
        if not mine:
            continue
        times = [(case_times_ms(r), r.point) for r in mine]
        worst: dict[str, float | None] = {}
        worst_at: dict[str, str] = {}
        for name in ("to_detectable_ms", "reaction_ms", "fault_to_safe_ms", "to_state_ms"):
            timed = [(t[name], point) for t, point in times if t[name] is not None]
            if timed:
                value, point = max(timed, key=lambda vp: vp[0] or 0.0)
                worst[name], worst_at[name] = value, point
            else:
                worst[name] = None
        outcomes = sorted({outcome for r in mine for outcome, _, _ in r.records})
        rows.append(
            Row(
                spec,
                tuple(r.point for r in mine),
                worst["to_detectable_ms"],
                worst["reaction_ms"],
                worst["fault_to_safe_ms"],
                worst["to_state_ms"],
                tuple(outcomes),
                worst_at,
            )
        )
    return rows


def worst_times(results: list[CaseResult]) -> dict[str, Any]:
    """The worst reaction (detectable to safe) and fault to safe over the fatal and stop cases,
    and the cases they came from."""
    timed = [(case_times_ms(r), r) for r in results if r.detectable_s is not None]
    reaction = max(timed, key=lambda tr: tr[0]["reaction_ms"] or 0.0)
    total = max(timed, key=lambda tr: tr[0]["fault_to_safe_ms"] or 0.0)
    return {
        "cases": len(results),
        "reaction_ms": reaction[0]["reaction_ms"] or 0.0,
        "reaction_case": f"{reaction[1].key}@{reaction[1].point}",
        "fault_to_safe_ms": total[0]["fault_to_safe_ms"] or 0.0,
        "fault_to_safe_case": f"{total[1].key}@{total[1].point}",
    }
