"""The pick-cycle state machine and the harvest session.

States: idle, homing, detecting, planning, approaching, detaching, returning, releasing, faulted,
stopped. Motions run as tasks the session owns; triggers only report their outcomes (never
cancel or time out a trigger: transitions' AsyncMachine swallows that). Every active state has a
timeout (``AsyncTimeout``) that cancels the owned task and ends in ``faulted``. Any fault: servos
to zero, carriage holding, vacuum to its safe state, ``faulted`` with the reason, a record.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import math
import time
import uuid
from collections import deque
from collections.abc import AsyncIterator, Awaitable, Callable, Coroutine, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol, TypeVar

import structlog
from transitions import MachineError
from transitions.extensions.asyncio import AsyncMachine, AsyncTimeout
from transitions.extensions.states import add_state_features

from harvestd.config import HarvestdConfig
from harvestd.control.kinematics import ArmModel, Joints, Point, forward, solve
from harvestd.detach import detach, holding
from harvestd.drivers import Frame, Robot
from harvestd.errors import DriverError, HarvestdError, ResetRefused, UnreachableError
from harvestd.motion import Feedback, MotionFault, MotionResult, move_to
from harvestd.planner import Plan, Sighting, Target, plan
from harvestd.records import Outcome, PickRecord, SessionRecord
from harvestd.safety import make_safe
from harvestd.supervisor import Supervisor

log = structlog.get_logger(__name__)
T = TypeVar("T")

ACTIVE_STATES = (
    "homing",
    "detecting",
    "planning",
    "approaching",
    "detaching",
    "returning",
    "releasing",
)
STATES = ("idle", *ACTIVE_STATES, "faulted", "stopped")

# (trigger, sources, destination)
TRANSITIONS: tuple[tuple[str, tuple[str, ...] | str, str], ...] = (
    ("go_home", ("idle", "stopped"), "homing"),
    ("home_reached", "homing", "idle"),
    ("detect", "idle", "detecting"),
    ("detected", "detecting", "planning"),
    ("planned", "planning", "idle"),
    ("approach", "idle", "approaching"),
    ("arrived", "approaching", "detaching"),
    ("detach_done", "detaching", "returning"),
    ("returned", "returning", "releasing"),
    ("released", "releasing", "idle"),
    ("fault", (*ACTIVE_STATES, "idle", "stopped"), "faulted"),
    ("stop", ACTIVE_STATES, "stopped"),
    ("clear", ("faulted", "stopped"), "idle"),
)


def check_table(
    states: tuple[str, ...],
    transitions: tuple[tuple[str, tuple[str, ...] | str, str], ...],
    initial: str,
    active: tuple[str, ...],
) -> None:
    """Raise ``ValueError`` unless every state is reachable from ``initial`` and ``faulted`` is
    reachable in one step from every active state."""
    edges: dict[str, set[str]] = {s: set() for s in states}
    for _, sources, dest in transitions:
        for src in (sources,) if isinstance(sources, str) else sources:
            if src not in edges or dest not in edges:
                raise ValueError(f"transition {src} -> {dest} names an unknown state")
            edges[src].add(dest)
    seen = {initial}
    frontier = [initial]
    while frontier:
        for nxt in edges[frontier.pop()]:
            if nxt not in seen:
                seen.add(nxt)
                frontier.append(nxt)
    unreachable = sorted(set(states) - seen)
    if unreachable:
        raise ValueError(f"states unreachable from {initial}: {', '.join(unreachable)}")
    trapped = sorted(s for s in active if "faulted" not in edges[s])
    if trapped:
        raise ValueError(f"no path to faulted from: {', '.join(trapped)}")


# Faults after which the pulse counter may no longer match the joints: it missed pulses
# (stalled, unplugged, answered late) or the joints moved outside its knowledge.
_REFERENCE_FAULTS = ("tracking_error", "stale_feedback", "joint_limit")


def reference_at_risk(reason: str) -> bool:
    """Whether a fault with this reason may have cost the pan/tilt zero."""
    text = reason.removeprefix("supervisor: ")
    if text.startswith(_REFERENCE_FAULTS):
        return True
    return "counter" in text and ("LinkLost" in text or "DeviceTimeout" in text or "link" in text)


def mermaid() -> str:
    """The transition table as a mermaid state diagram."""
    lines = ["stateDiagram-v2", "    [*] --> idle"]
    for trigger, sources, dest in TRANSITIONS:
        for src in (sources,) if isinstance(sources, str) else sources:
            lines.append(f"    {src} --> {dest}: {trigger}")
    return "\n".join(lines) + "\n"


@add_state_features(AsyncTimeout)
class _Machine(AsyncMachine):
    pass


class Locator(Protocol):
    """Frame -> sighted apples (base and camera frames); runs perception off the event loop."""

    async def __call__(self, frame: Frame) -> list[Sighting]: ...


class PickLogWriter(Protocol):
    def write_pick(self, record: PickRecord) -> None: ...

    def write_session(self, record: SessionRecord) -> None: ...


class Fault(HarvestdError):
    """A fault that ended the work; ``reason`` is what the state and the record say."""

    def __init__(self, reason: str) -> None:
        self.reason = reason
        super().__init__(reason)


class Refused(Fault):
    """Work not begun because a fault holds the session, or is being entered: that fault ended
    the work and has its own record."""


class Stopped(HarvestdError):
    """The operator stopped the work (stop, SIGTERM)."""


@dataclass(slots=True)
class HarvestSummary:
    """One harvest: every record it wrote (as the pick log has them, the attempt a fault or a
    stop ended included) and the planner's reasons for the targets it rejected."""

    session: SessionRecord
    records: list[PickRecord] = field(default_factory=list)
    rejected: list[str] = field(default_factory=list)


Event = dict[str, Any]


class PickSession:
    """Owns the robot's motions for one session: homing, single picks, whole harvests."""

    def __init__(
        self,
        config: HarvestdConfig,
        robot: Robot,
        locate: Locator,
        *,
        log_writer: PickLogWriter | None = None,
        on_event: Callable[[Event], None] | None = None,
        config_source: str = "(built-in)",
        record_traces: bool = False,
    ) -> None:
        self.config = config
        self.robot = robot
        self.model = ArmModel.from_config(config.arm)
        self.feedback = Feedback(config, robot)
        self._locate = locate
        self._log = log_writer
        self._on_event = on_event
        self._record_traces = record_traces
        self.state = "idle"
        self.fault_reason: str | None = None
        self._motion: asyncio.Task[Any] | None = None
        self._cancel_reason: str | None = None
        self._homed = False
        self._counter_zeroed = False
        self._failed_at: list[tuple[float, float, float]] = []  # apples that failed a pick
        self._hold_at: float | None = None  # where the carriage must stay, while it must
        self.reference_lost: str | None = None  # why the counter may no longer match the arm
        self.supervisor: Supervisor | None = None
        self._fault_lock = asyncio.Lock()
        self._faulting: str | None = None  # the reason, while a fault is being entered
        self._working = 0  # works under way, each in ``_ends_work``
        self._unrecorded: str | None = None  # a fault entered during one, not yet recorded
        self._harvest: HarvestSummary | None = None  # the harvest under way, if one is
        self.last_survey_s: dict[str, float] = {}  # detect and plan time of the last survey
        self._pick_seq = itertools.count(1)
        self.records: deque[PickRecord] = deque(maxlen=1000)
        check_table(STATES, TRANSITIONS, "idle", ACTIVE_STATES)
        timeouts = config.pick.timeouts  # one field per active state: ``<state>_s``
        states = [
            {"name": s, "timeout": getattr(timeouts, f"{s}_s"), "on_timeout": "_on_state_timeout"}
            if s in ACTIVE_STATES
            else {"name": s}
            for s in STATES
        ]
        self._machine = _Machine(
            model=self,
            states=states,
            transitions=[
                {"trigger": t, "source": list(src) if isinstance(src, tuple) else src, "dest": d}
                for t, src, d in TRANSITIONS
            ],
            initial="idle",
            queued="model",
            send_event=False,
            auto_transitions=False,
            after_state_change="_after_state_change",
        )
        self.session = SessionRecord(
            session_id=uuid.uuid4().hex[:12],
            wall_time=time.time(),
            config_source=config_source,
            law=config.control.law,
            seed=config.sim.seed if config.drivers.kind != "serial" else None,
        )
        if log_writer is not None:
            log_writer.write_session(self.session)

    # -- plumbing -------------------------------------------------------------------------------

    trigger: Callable[..., Awaitable[bool]]  # bound by the machine

    def _emit(self, event: Event) -> None:
        if self._on_event is not None:
            self._on_event(event)

    async def _after_state_change(self) -> None:
        structlog.contextvars.bind_contextvars(state=self.state)
        self._emit({"event": "state", "state": self.state, "fault": self.fault_reason})

    async def _on_state_timeout(self) -> None:
        self._cancel(f"timeout in {self.state}")

    def _cancel(self, reason: str) -> None:
        if self._motion is not None and not self._motion.done():
            self._cancel_reason = reason
            self._motion.cancel()

    def _refuse_if_faulting(self) -> None:
        """``Refused`` while a fault holds the session or is being entered (by the supervisor
        or an e-stop while no motion ran): nothing new may start behind its safe state."""
        if self._faulting is not None:
            raise Refused(self._faulting)
        if self.state == "faulted":
            raise Refused(self.fault_reason or "faulted")

    async def _fire(self, trigger: str) -> None:
        self._refuse_if_faulting()
        try:
            fired = await self.trigger(trigger)
        except MachineError:
            fired = False
        if not fired:
            self._refuse_if_faulting()  # the fault came while the trigger waited its turn
            raise HarvestdError(f"transition {trigger!r} refused in state {self.state}")

    async def _run(self, phase: str, work: Coroutine[Any, Any, T]) -> T:
        """Run ``work`` as the owned motion task; a cancel (timeout, stop, e-stop) or an error in
        it becomes ``Fault`` or ``Stopped``, after the robot is made safe."""
        try:
            self._refuse_if_faulting()
        except Refused:
            work.close()  # never started
            raise
        task: asyncio.Task[T] = asyncio.create_task(work, name=f"harvestd-{phase}")
        self._motion = task
        self._emit({"event": "phase", "phase": phase, "status": "start"})
        try:
            await asyncio.wait({task})
        except asyncio.CancelledError:
            task.cancel()
            await asyncio.wait({task})
            raise
        finally:
            self._motion = None
        if task.cancelled():
            reason, self._cancel_reason = self._cancel_reason or "cancelled", None
            if reason.startswith("stop"):
                raise Stopped(reason)
            raise Fault(reason)
        exc = task.exception()
        if isinstance(exc, MotionFault):
            raise Fault(str(exc)) from exc
        if isinstance(exc, DriverError):
            raise Fault(f"{type(exc).__name__}: {exc}") from exc
        if isinstance(exc, UnreachableError):
            # Targets are checked before the work begins: one refused inside it leaves the
            # machine in an active state with nothing running, so it is a fault like any other.
            raise Fault(f"unreachable: {exc}") from exc
        if exc is not None:
            raise Fault(f"internal: {type(exc).__name__}: {exc}") from exc
        self._emit({"event": "phase", "phase": phase, "status": "end"})
        return task.result()

    async def _enter_fault(self, reason: str) -> str:
        """Make safe and enter ``faulted``; returns the reason as the state holds it."""
        async with self._fault_lock:  # one fault at a time; a second one waits for the first
            self._faulting = self.fault_reason or reason
            try:
                if reference_at_risk(reason):
                    self.reference_lost = reason
                failures = await make_safe(self.robot, self.config)
                if failures:
                    reason = f"{reason} (safe state incomplete: {'; '.join(failures)})"
                self.fault_reason = reason
                self.session.fault = reason
                if self.state != "faulted":
                    await self.trigger("fault")
            finally:
                self._faulting = None
            log.error("faulted", reason=reason)
            return reason

    async def _enter_stopped(self, reason: str) -> None:
        await make_safe(self.robot, self.config)
        if self.state in ACTIVE_STATES:
            await self.trigger("stop")
        log.warning("stopped", reason=reason)

    def _write(self, record: PickRecord) -> None:
        self.records.append(record)
        if self._harvest is not None:
            self._harvest.records.append(record)
        self.session.picks_attempted += 1
        if record.outcome == "picked":
            self.session.picked += 1
        if self._log is not None:
            self._log.write_pick(record)
        self._emit({"event": "record", "pick_id": record.pick_id, "outcome": record.outcome})

    # -- supervision ----------------------------------------------------------------------------

    @contextlib.asynccontextmanager
    async def supervised(self) -> AsyncIterator[PickSession]:
        """Run the supervisor beside the session (an owned task, cancelled on exit)."""
        supervisor = Supervisor(
            self.config, self.robot, self.feedback, lambda: self._hold_at, self._trip
        )
        self.supervisor = supervisor
        try:
            async with supervisor:
                yield self
        finally:
            self.supervisor = None

    async def _trip(self, reason: str) -> None:
        """The supervisor saw a fault: stop the motion (its pick records it), or fault now."""
        if self._motion is not None:
            # The motion's owner records how it ended; a motion that just failed on its own
            # (its owner not yet resumed) has the same cause the supervisor saw.
            self._cancel(f"supervisor: {reason}")
            return
        if self._fault_lock.locked() or self.state == "faulted":
            return  # a fault already being entered has its own record
        # From stopped too: the supervisor has disarmed itself, and reset must see the fault.
        await self._fault_between_motions(f"supervisor: {reason}")

    async def _fault_between_motions(self, reason: str) -> None:
        """Fault now: no motion runs to cancel. A pick or survey under way is refused at its
        next step and records the fault itself; outside one, the fault is recorded here."""
        held = await self._enter_fault(reason)
        if self._working:
            self._unrecorded = held
        else:
            self._write(self._bare_record("fault", held))

    @contextlib.asynccontextmanager
    async def _ends_work(self, record: PickRecord | None = None) -> AsyncIterator[None]:
        """Work under way (a pick with its ``record``, or a survey or homing): a fault or a stop
        enters its state and is recorded (in ``record``, else a bare record), then re-raised. A
        fault entered between its motions is its to record too; one that came after its last
        step (nothing refused it) is recorded on its way out."""
        self._working += 1
        try:
            yield
        except Fault as exc:
            held = await self._enter_fault(exc.reason)
            self._unrecorded = None
            if record is None:
                record = self._bare_record("fault", held)
            else:
                record.outcome = "timeout" if exc.reason.startswith("timeout") else "fault"
                record.fault = held
            self._write(record)
            raise
        except Stopped as exc:
            await self._enter_stopped(str(exc))
            if record is None:
                record = self._bare_record("stopped", str(exc))
            else:
                record.outcome, record.fault = "stopped", str(exc)
            self._write(record)
            raise
        finally:
            self._working -= 1
            if not self._working and self._unrecorded is not None:
                self._write(self._bare_record("fault", self._unrecorded))
                self._unrecorded = None

    def _bare_record(self, outcome: Outcome, reason: str) -> PickRecord:
        """The record of a fault or stop outside a pick (no target yet)."""
        return PickRecord(
            pick_id=f"{self.session.session_id}-{next(self._pick_seq):04d}",
            session_id=self.session.session_id,
            wall_time=time.time(),
            outcome=outcome,
            law=self.config.control.law,
            fault=reason,
        )

    # -- operator commands ----------------------------------------------------------------------

    def request_stop(self, reason: str = "stop requested") -> None:
        """Stop the current motion safely (vacuum to its safe state); the session ends stopped."""
        self._cancel(f"stop: {reason}")

    def request_estop(self, reason: str = "e-stop") -> None:
        """Cancel the current motion at once; the session ends faulted."""
        self._cancel(f"estop: {reason}")

    async def estop(self, reason: str = "e-stop") -> None:
        """E-stop: cancel any motion, make safe, and fault, even when idle."""
        self.request_estop(reason)
        if self._motion is None and self.state != "faulted" and not self._fault_lock.locked():
            await self._fault_between_motions(f"estop: {reason}")

    async def reset(self, *, declare_home: bool = False) -> None:
        """From faulted or stopped back to idle; the arm must be homed again before it picks.

        With ``declare_home`` the operator has put pan and tilt at their home pose by hand: the
        counter is zeroed there before the fault check, so counts that a fault left past a
        joint limit (or off after a lost reference) no longer hold the session faulted."""
        if self.state not in ("faulted", "stopped"):
            raise HarvestdError(f"reset only from faulted or stopped, not {self.state}")
        self._hold_at = None  # the arm is homed again before it moves; so is the carriage
        if declare_home:
            try:
                await self.feedback.zero_at_home()
            except DriverError as exc:
                raise ResetRefused(f"cannot reset: cannot declare home: {exc}") from exc
            self.reference_lost = None
            self._counter_zeroed = False  # the next homing declares again, moving pan/tilt not
        if self.supervisor is not None:
            if not self.supervisor.running:
                raise ResetRefused(
                    "cannot reset: the supervisor is not running (it failed: see the log); "
                    "restart harvestd"
                )
            cause = await self.supervisor.check()
            if cause is not None:
                raise ResetRefused(f"cannot reset: the fault persists: {cause}")
            self.supervisor.rearm()
        self.fault_reason = None
        self._homed = False
        if not await self.trigger("clear"):  # not _fire: that refuses anything from faulted
            raise HarvestdError(f"transition 'clear' refused in state {self.state}")

    # -- the cycle ------------------------------------------------------------------------------

    async def home(self, *, declare: bool = False) -> None:
        """Bring the arm home. The first time, or with ``declare`` (the operator has put the arm
        at its home pose), the present pose is declared home: the pulse counter has no absolute
        reference. Otherwise the arm is driven home, which a fault that may have cost counts
        forbids until home is declared again. With ``declare`` this also leaves ``faulted``
        (a reset whose fault check sees the declared counts), else a reset comes first."""
        if self.reference_lost is not None and not declare:
            raise HarvestdError(
                f"pan/tilt reference lost ({self.reference_lost}): put the arm at its home pose "
                "and home with declare (harvestd home --declare)"
            )
        if declare and self.state == "faulted":
            # Counts a fault left past a joint limit hold the fault; declared, they are gone.
            await self.reset(declare_home=True)
        if declare:
            self._counter_zeroed = False
        await self._fire("go_home")
        async with self._ends_work():
            await self._run("home", self._go_home())
        self._homed = True
        await self._fire("home_reached")

    async def _go_home(self) -> None:
        await self.robot.vacuum.set(self.config.pick.vacuum.safe_state == "on")
        self._hold_at = None
        if not self._counter_zeroed:
            # Pan and tilt have no absolute reference: where they are now is home. The
            # carriage does: send it home and wait until it is there.
            await self.feedback.zero_at_home()
            self._counter_zeroed = True
            self.reference_lost = None
            await self._carriage_home()
            return
        await move_to(self.config, self.robot, self.feedback, self._home_point())
        if self.feedback.has_transducer:
            self._hold_at = await self.feedback.carriage()

    async def _carriage_home(self) -> None:
        target = self.config.arm.home.prismatic_m
        await self.robot.prismatic.set_target(target)
        self.feedback.carriage_setpoint_m = target
        if not self.feedback.has_transducer:
            await asyncio.sleep(self.config.control.prismatic_timeout_s)
            return
        loop = asyncio.get_running_loop()
        give_up = loop.time() + self.config.control.prismatic_timeout_s
        tolerance = 3 * self.config.control.prismatic_tolerance_m
        while abs((position := await self.feedback.carriage()) - target) > tolerance:
            if loop.time() > give_up:
                raise MotionFault("carriage_stalled", f"carriage at {position:.3f} m, not home")
            await asyncio.sleep(self.config.control.period_s)
        self._hold_at = position

    @property
    def homed(self) -> bool:
        """Whether the arm has been homed since the session began or was last reset."""
        return self._homed

    def _home_point(self) -> Point:
        home = self.config.arm.home
        q = Joints(math.radians(home.pan_deg), math.radians(home.tilt_deg), home.prismatic_m)
        return forward(self.model.links, q)

    def _release_point(self, carriage_m: float) -> Point:
        home = self.config.arm.home
        d = home.prismatic_m if self.config.pick.release_carriage == "home" else carriage_m
        q = Joints(math.radians(home.pan_deg), math.radians(home.tilt_deg), d)
        return forward(self.model.links, q)

    def _release_after(self, q: Joints) -> Joints:
        home = self.config.arm.home
        d = home.prismatic_m if self.config.pick.release_carriage == "home" else q.prismatic_m
        return Joints(math.radians(home.pan_deg), math.radians(home.tilt_deg), d)

    async def _require_ready(self) -> None:
        self._refuse_if_faulting()
        if self.state != "idle":
            raise HarvestdError(f"busy: state is {self.state}")
        if not self._homed:
            await self.home()

    async def survey(self) -> Plan:
        """Detect and plan from one frame: the pick queue and what was rejected."""
        await self._require_ready()
        loop = asyncio.get_running_loop()
        self.last_survey_s = {}
        async with self._ends_work():
            await self._fire("detect")
            t0 = loop.time()
            sightings = await self._run("detect", self._sight())
            self.last_survey_s["detect"] = loop.time() - t0
            await self._fire("detected")
            t0 = loop.time()
            result = await self._run("plan", self._plan(sightings))
            self.last_survey_s["plan"] = loop.time() - t0
            await self._fire("planned")
        for r in result.rejected:
            log.info("target_rejected", centre=r.sighting.centre_base_m, reason=r.reason)
        return result

    async def _sight(self) -> list[Sighting]:
        frame = await self.robot.camera.capture()
        return await self._locate(frame)

    async def _plan(self, sightings: list[Sighting]) -> Plan:
        here = await self.feedback.joints(asyncio.get_running_loop().time())
        return plan(self.config, sightings, here, self._release_after)

    def survey_share(self, picks: int) -> dict[str, float]:
        """Each of ``picks`` picks' share of the last survey's detect and plan time (s)."""
        return {p: t / picks for p, t in self.last_survey_s.items()} if picks else {}

    async def pick_at(
        self,
        point: Point,
        *,
        target: Target | None = None,
        shared_s: Mapping[str, float] | None = None,
    ) -> PickRecord:
        """Pick with the tube mouth sent to ``point`` (base frame). Raises ``UnreachableError``
        before anything moves; a fault ends in ``faulted`` with a record written. ``shared_s``:
        phase times this pick is charged from a survey that served several (``survey_share``)."""
        pick_id = f"{self.session.session_id}-{next(self._pick_seq):04d}"
        record = PickRecord(
            pick_id=pick_id,
            session_id=self.session.session_id,
            wall_time=time.time(),
            outcome="fault",
            law=self.config.control.law,
            target_base_m=(point.x_m, point.y_m, point.z_m),
        )
        record.phases_s.update(shared_s or {})
        if target is not None:
            record.target_camera_m = target.sighting.centre_camera_m
            record.detection_score = target.sighting.score
        try:
            solve(self.model, point)  # refuse before anything moves (and before homing)
        except UnreachableError as exc:
            record.outcome = "unreachable"
            record.fault = str(exc)
            self._write(record)
            raise
        await self._require_ready()
        with structlog.contextvars.bound_contextvars(pick_id=pick_id):
            async with self._ends_work(record):
                await self._pick_attempts(point, record)
                self._write(record)
        return record

    async def _timed(self, record: PickRecord, phase: str, work: Coroutine[Any, Any, T]) -> T:
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        try:
            return await self._run(phase, work)
        finally:
            record.phases_s[phase] = record.phases_s.get(phase, 0.0) + loop.time() - t0

    async def _move(self, record: PickRecord, phase: str, target: Point) -> MotionResult:
        """A timed motion of the arm; the carriage must hold where it ends until the next."""
        self._hold_at = None
        work = move_to(
            self.config,
            self.robot,
            self.feedback,
            target,
            record_trace=self._record_traces and phase == "approach",
        )
        motion = await self._timed(record, phase, work)
        if self.feedback.has_transducer:
            self._hold_at = motion.joints_final.prismatic_m
        return motion

    async def _pick_attempts(self, point: Point, record: PickRecord) -> None:
        rules = self.config.pick
        for attempt in range(1, rules.detach.retries + 2):
            record.attempt = attempt
            await self._fire("approach")
            motion = await self._move(record, "approach", point)
            record.joints_target = _joints_tuple(motion.joints_target)
            record.joints_final = _joints_tuple(motion.joints_final)
            record.approach_error_m = motion.error_m
            record.trace = motion.trace
            await self._fire("arrived")
            if self.config.pick.detach.mode == "pressure":
                self._hold_at = None  # it pulls the carriage back
            work = detach(self.config, self.robot, self.feedback, motion.joints_final.prismatic_m)
            result = await self._timed(record, "detach", work)
            await self._fire("detach_done")
            await self._move(record, "return", self._release_point(result.carriage_m))
            await self._fire("returned")
            outcome = result.outcome
            if outcome == "detached":
                held = await holding(self.config, self.robot)
                outcome = "slipped" if held is False else "detached"
            await self._timed(record, "release", self._release())
            await self._fire("released")
            if outcome == "detached":
                record.outcome = "picked"
                return
            record.outcome = outcome  # no_seal or slipped
            log.info("pick_retry", outcome=outcome, attempt=attempt)

    async def _release(self) -> None:
        await self.robot.vacuum.set(False)
        await asyncio.sleep(self.config.pick.vacuum.release_s)

    def _tries_at(self, target: Target) -> int:
        """Failed picks so far at this apple (sightings within the merge distance)."""
        near = self.config.planner.merge_distance_m
        centre = target.sighting.centre_base_m
        return sum(math.dist(where, centre) < near for where in self._failed_at)

    async def harvest(self, max_picks: int | None = None) -> HarvestSummary:
        """Detect, plan and pick until nothing reachable is left or ``max_picks`` attempts."""
        rules = self.config.pick
        limit = max_picks if max_picks is not None else rules.max_picks
        summary = HarvestSummary(self.session)
        self._harvest = summary
        empty_surveys = 0
        try:
            while self.session.picks_attempted < limit:
                survey = await self.survey()
                summary.rejected.extend(r.reason for r in survey.rejected)
                if not survey.queue:
                    if self.robot.platform is None or empty_surveys >= 1:
                        break
                    empty_surveys += 1
                    await self.robot.platform.advance()  # this section is picked clean
                    self._failed_at.clear()
                    continue
                fresh = [
                    t for t in survey.queue if self._tries_at(t) < rules.max_attempts_per_apple
                ]
                if not fresh:
                    survey = Plan([], survey.rejected)
                if not fresh and self.robot.platform is not None and empty_surveys < 1:
                    empty_surveys += 1
                    await self.robot.platform.advance()  # what is left here cannot be picked
                    self._failed_at.clear()
                    continue
                if not fresh:
                    break
                empty_surveys = 0
                queue = fresh[: limit - self.session.picks_attempted]
                share = self.survey_share(len(queue))  # one survey served the whole queue
                for target in queue:
                    try:
                        record = await self.pick_at(target.point, target=target, shared_s=share)
                    except UnreachableError as exc:
                        log.info("target_unreachable", reason=str(exc))
                        continue
                    if record.outcome != "picked":
                        self._failed_at.append(target.sighting.centre_base_m)
        except (Fault, Stopped):
            pass
        finally:
            self._harvest = None
            self.session.ended_wall_time = time.time()
            if self._log is not None:
                self._log.write_session(self.session)
        return summary


def _joints_tuple(q: Joints) -> tuple[float, float, float]:
    return (math.degrees(q.pan_rad), math.degrees(q.tilt_rad), q.prismatic_m)


__all__ = [
    "STATES",
    "TRANSITIONS",
    "Fault",
    "HarvestSummary",
    "Locator",
    "PickSession",
    "Stopped",
    "check_table",
    "mermaid",
]
