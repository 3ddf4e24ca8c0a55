"""The harvest session: the only gatekeeper of the robot's motions.

An operator's command (pick, harvest, home, reset) is admitted by the state machine's table
(``fsm.COMMAND_SOURCES``), one at a time; it runs as a task the session owns, shielded from its
caller (a client that hangs up does not cut a pick in half). Each step of the work is a motion
task the session owns too; triggers only report their outcomes (never cancel or time out a
trigger: transitions' AsyncMachine swallows that). Every active state has a time limit
(``AsyncTimeout``) that cancels the motion and ends in ``faulted``.

A stop, an e-stop, a supervisor trip or a state's timeout is a ``Fault`` of its kind: it
cancels the motion, or, between two motions, enters its halted state at once, which refuses
every later step of the work (the state is the latch). Any fault: servos to zero, carriage
holding, vacuum to its safe state, ``faulted`` (a stop: ``stopped``) with the reason, a record.
The supervisor runs for as long as the session is entered (``async with``).
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import time
import uuid
from collections import deque
from collections.abc import AsyncIterator, Awaitable, Callable, Coroutine, Sequence
from types import TracebackType
from typing import Any, Self, TypeVar

import structlog
from transitions import MachineError

from harvestd.calibration.sweep import Sweep, sweep
from harvestd.carriage import Carriage
from harvestd.config import HarvestdConfig
from harvestd.control.kinematics import ArmModel, Joints, Point
from harvestd.cycle import HarvestSummary, PickCycle
from harvestd.drivers import Robot
from harvestd.errors import (
    Busy,
    Fault,
    FaultKind,
    NotReady,
    PickLogError,
    RefusedByFault,
    fault_of,
)
from harvestd.events import Event, PhaseEvent, RecordEvent, StateEvent
from harvestd.feedback import Feedback
from harvestd.fsm import (
    ACTIVE_STATES,
    COMMAND_SOURCES,
    HALTED_STATES,
    INITIAL,
    attach_machine,
    destination,
)
from harvestd.measure import TubeMeasurement, measure_tube
from harvestd.perception.marker import MarkerNotSeen
from harvestd.ports import Locator, MarkerFinder, PickLogWriter, PlantTruth
from harvestd.records import Outcome, PickRecord, SessionRecord
from harvestd.safety import make_safe
from harvestd.supervisor import Supervisor

log = structlog.get_logger(__name__)
T = TypeVar("T")


class PickSession:
    """Owns the robot's motions for one session: homing, single picks, whole harvests.

    ``async with session`` runs its supervisor; the commands need it entered. Given the plant's
    ``truth`` (a simulated robot's), each pick also records its true figures (``truth.py``)."""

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
        truth: PlantTruth | None = None,
        find_marker: MarkerFinder | None = None,
    ) -> None:
        self.config = config
        self.robot = robot
        self.model = ArmModel.from_config(config.arm)
        self.feedback = Feedback(config, robot)
        self.carriage = Carriage(config, robot, self.feedback)
        self.supervisor = Supervisor(config, self.feedback, self.carriage, self._trip)
        self.locate = locate
        self.find_marker = find_marker  # the end-effector's marker (``measure``, ``pick.measure``)
        self._log = log_writer
        self._on_event = on_event
        self.record_traces = record_traces
        self.truth = truth  # the plant's ground truth: the simulated robot's only
        self.state = INITIAL
        self.fault: Fault | None = None  # what holds the session faulted or stopped
        self.reference_lost: Fault | None = None  # why the counter may not match the arm
        self.counter_zeroed = False  # since the session began, or home was declared
        self._motion: asyncio.Task[Any] | None = None
        self._cancel_with: Fault | None = None
        self._command: asyncio.Task[Any] | None = None
        self.command_name: str | None = None
        self.closed: str | None = None  # why commands are refused for good (shutting down)
        self._transition_lock = asyncio.Lock()  # one fault, or one step's trigger, at a time
        self._entering: Fault | None = None  # while a fault is being entered
        self._working = 0  # works under way, each in ``_ends_work``
        self._unrecorded: Fault | None = None  # entered during one, not yet recorded
        self._records_sink: list[PickRecord] | None = None  # the command's own records
        self._pick_seq = itertools.count(1)
        self.records: deque[PickRecord] = deque(maxlen=1000)
        self.unlogged: deque[PickRecord] = deque()  # written, but not in the pick log yet
        self.cycle = PickCycle(self)
        attach_machine(self, config.pick.timeouts, "_on_timeout", "_after_state_change")
        self.session = SessionRecord(
            session_id=uuid.uuid4().hex[:12],
            wall_time=time.time(),
            config_source=config_source,
            law=config.control.law,
            seed=config.sim.seed if config.drivers.kind != "serial" else None,
        )
        if log_writer is not None:
            log_writer.write_session(self.session)

    async def __aenter__(self) -> Self:
        await self.supervisor.__aenter__()
        await self.cycle.lookout.__aenter__()
        return self

    async def __aexit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        await self.cycle.lookout.__aexit__(et, e, tb)
        await self.supervisor.__aexit__(et, e, tb)

    # -- the table's guards ---------------------------------------------------------------------

    @property
    def reference_kept(self) -> bool:
        """Whether the pan/tilt counts still match the arm (no fault has cost them)."""
        return self.reference_lost is None

    @property
    def work_under_way(self) -> bool:
        return self._command is not None and not self._command.done()

    @property
    def fault_reason(self) -> str | None:
        """What holds the session faulted or stopped, for people."""
        return self.fault.reason if self.fault is not None and self.state in HALTED_STATES else None

    @property
    def homed(self) -> bool:
        """Whether the arm has been homed since the session began or was last cleared, and
        nothing has stopped it since."""
        return self.state == "idle" or (self.state in ACTIVE_STATES and self.state != "homing")

    # -- plumbing -------------------------------------------------------------------------------

    trigger: Callable[..., Awaitable[bool]]  # bound by the machine

    def emit(self, event: Event) -> None:
        if self._on_event is not None:
            self._on_event(event)

    async def _after_state_change(self) -> None:
        structlog.contextvars.bind_contextvars(state=self.state)
        if self.state not in HALTED_STATES:
            self.fault = None  # what held it is behind it
        held = self.fault
        self.emit(
            StateEvent(
                self.state,
                held.reason if held else None,
                str(held.kind) if held else None,
            )
        )

    async def _on_timeout(self) -> None:
        self._cancel(Fault(FaultKind.TIMEOUT, f"in {self.state}"))

    def _cancel(self, fault: Fault) -> bool:
        """Cancel the running motion with ``fault``; whether one ran."""
        if self._motion is None or self._motion.done():
            return False
        self._cancel_with = fault
        self._motion.cancel()
        return True

    def refuse_if_halted(self) -> None:
        """``RefusedByFault`` while a fault (or stop) holds the session or is being entered:
        nothing new may start behind its safe state."""
        held = self._entering or (self.fault if self.state in HALTED_STATES else None)
        if held is not None:
            raise RefusedByFault.of(held)

    async def fire(self, trigger: str) -> None:
        """Fire ``trigger``; the table decides (from ``stopped`` only homing is allowed, from
        ``faulted`` nothing), and a refusal in a halted state is ``RefusedByFault``."""
        async with self._transition_lock:  # a fault being entered goes first, whole
            source = self.state
            expected = destination(trigger, source)
            if expected is not None:
                # A queued machine answers True even when a guard refused: the state tells.
                with contextlib.suppress(MachineError):
                    await self.trigger(trigger)
            if expected is None or self.state != expected:
                self.refuse_if_halted()
                raise NotReady(f"{trigger!r} refused in state {source}")

    async def run_motion(self, phase: str, work: Coroutine[Any, Any, T]) -> T:
        """Run ``work`` as the owned motion task; a cancel (timeout, stop, e-stop, supervisor)
        or an error in it becomes its ``Fault``, after the robot is made safe."""
        try:
            self.refuse_if_halted()
        except RefusedByFault:
            work.close()  # never started
            raise
        task: asyncio.Task[T] = asyncio.create_task(work, name=f"harvestd-{phase}")
        self._motion = task
        self.emit(PhaseEvent(phase, "start"))
        try:
            await asyncio.wait({task})
        except asyncio.CancelledError:
            task.cancel()
            await asyncio.wait({task})
            raise
        finally:
            self._motion = None
        if task.cancelled():
            fault, self._cancel_with = self._cancel_with, None
            raise fault or Fault(FaultKind.INTERNAL, "motion cancelled")
        exc = task.exception()
        if exc is not None:
            raise fault_of(exc) from exc
        self.emit(PhaseEvent(phase, "end"))
        return task.result()

    async def _enter(self, fault: Fault) -> Fault:
        """Make safe and enter ``faulted`` (``stopped`` for a stop); the fault as held."""
        async with self._transition_lock:  # one fault at a time; a second one waits
            if self.state == "faulted" and self.fault is not None:
                self._keep_reference_loss(fault)
                return self.fault  # entered while this one waited: the first cause is kept
            self._entering = fault
            try:
                if fault.kind.loses_reference:
                    self.reference_lost = fault
                failures = await make_safe(self.robot, self.config)
                if failures:
                    fault = fault.noting(f"safe state incomplete: {'; '.join(failures)}")
                if fault.kind.ends_stopped:
                    if self.state not in HALTED_STATES:
                        self.fault = fault
                        with contextlib.suppress(MachineError):  # nothing there to stop
                            await self.trigger("halt")
                    log.warning("stopped", reason=fault.reason)
                    return fault
                self.fault = fault
                self.session.fault = fault.reason
                if self.state != "faulted":
                    await self.trigger("fault")
            finally:
                self._entering = None
            log.error("faulted", reason=fault.reason, fault_kind=str(fault.kind))
            return fault

    async def write(self, record: PickRecord) -> None:
        """Keep ``record`` and commit it to the pick log; only then is it told (its event, and
        the reply of the work it ends). One the log cannot take is kept in ``unlogged`` and
        faults the session (``picklog_failed``, raised): no pick is acknowledged unlogged."""
        self.records.append(record)
        if self._records_sink is not None:
            self._records_sink.append(record)
        self.session.picks_attempted += 1
        if record.outcome == "picked":
            self.session.picked += 1
        if self._log is not None:
            try:
                await self._log.commit_pick(record)
            except PickLogError as exc:
                self.unlogged.append(record)
                fault = Fault(FaultKind.PICKLOG_FAILED, f"{record.pick_id} not logged: {exc}")
                await self._halt(fault, record_it=False)
                raise fault from exc
        self.emit(RecordEvent(record.pick_id, record.outcome, record.fault_kind))

    async def flush_unlogged(self) -> None:
        """Commit the records the pick log could not take; ``PickLogError`` if it still cannot."""
        while self.unlogged and self._log is not None:
            await self._log.commit_pick(self.unlogged[0])
            record = self.unlogged.popleft()
            self.emit(RecordEvent(record.pick_id, record.outcome, record.fault_kind))

    def new_record(self, outcome: Outcome, fault: Fault | None = None) -> PickRecord:
        record = PickRecord(
            pick_id=f"{self.session.session_id}-{next(self._pick_seq):04d}",
            session_id=self.session.session_id,
            wall_time=time.time(),
            outcome=outcome,
            law=self.config.control.law,
        )
        if fault is not None:
            record.set_fault(fault)
        return record

    @contextlib.asynccontextmanager
    async def ends_work(self, record: PickRecord | None = None) -> AsyncIterator[None]:
        """Work under way (a pick with its ``record``, or a survey or homing): a fault or a stop
        enters its state and is recorded (in ``record``, else a bare record), then re-raised. A
        fault entered between its motions is its to record too; one that came after its last
        step (nothing refused it) is recorded on its way out."""
        self._working += 1
        try:
            yield
        except Fault as exc:
            held = exc if isinstance(exc, RefusedByFault) else await self._enter(exc)
            self._unrecorded = None
            if record is None:
                record = self.new_record(held.kind.outcome)
            record.outcome = held.kind.outcome
            record.set_fault(held)
            if not any(kept is record for kept in self.unlogged):  # not written already
                await self.write(record)
            if held is not exc:  # another fault got there first: the work ended with that one
                raise held from exc
            raise
        finally:
            self._working -= 1
            if not self._working and self._unrecorded is not None:
                fault, self._unrecorded = self._unrecorded, None
                await self.write(self.new_record(fault.kind.outcome, fault))

    # -- halts: stop, e-stop, the supervisor ----------------------------------------------------

    async def _halt(self, fault: Fault, *, record_it: bool = True) -> None:
        """Cancel the motion with ``fault``; with none running, enter its state now if work is
        under way (the work is refused at its next step and records it) or, for a fault, even
        when idle (recorded here, unless ``record_it`` is false)."""
        if self._cancel(fault):
            return
        if self._entering is not None or self.state == "faulted":
            self._keep_reference_loss(fault)
            return  # a fault already being entered, or held, has its own record
        if fault.kind.ends_stopped and not self.work_under_way:
            return  # a stop with nothing to stop
        if fault.kind.ends_stopped and self.state == "stopped":
            return
        held = await self._enter(fault)
        if self._working:
            self._unrecorded = held if record_it else None
        elif record_it:
            # A pick log that fails here faults the session itself: nothing more to do.
            with contextlib.suppress(Fault):
                await self.write(self.new_record(held.kind.outcome, held))

    def _keep_reference_loss(self, fault: Fault) -> None:
        """A fault that comes while another is held keeps the first cause, but a loss of the
        pan/tilt reference must still be known, or a reset would drive home on wrong counts."""
        if fault.kind.loses_reference and self.reference_lost is None:
            self.reference_lost = fault
            log.error("reference lost while faulted", reason=fault.reason)

    async def _trip(self, fault: Fault) -> None:
        """The supervisor saw a fault: stop the motion (its pick records it), or fault now
        (from stopped too: the supervisor has disarmed itself, and reset must see the fault)."""
        await self._halt(fault)

    async def stop(self, reason: str = "stop requested") -> bool:
        """Stop the work safely (vacuum to its safe state); it ends ``stopped``. Whether work
        was under way. Waits for the work's end up to ``daemon.stop_timeout_s``, then makes the
        robot safe beside it (``NotReady`` says so)."""
        return await self._halt_and_wait(Fault(FaultKind.STOP, reason))

    async def estop(self, reason: str = "e-stop") -> bool:
        """E-stop: cancel any motion, make safe, and fault, even when idle; whether work was
        under way. Already faulted, the safe state is commanded again."""
        fault = Fault(FaultKind.ESTOP, reason)
        moving = await self._halt_and_wait(fault)
        if self.state == "faulted" and not moving:
            await self.command_safe()
        return moving

    async def _halt_and_wait(self, fault: Fault) -> bool:
        command = self._command if self.work_under_way else None
        await self._halt(fault)
        if command is None:
            return False
        done, _ = await asyncio.wait({command}, timeout=self.config.daemon.stop_timeout_s)
        if not done:
            log.error(
                "the work did not end in time; making safe beside it",
                command=self.command_name,
                timeout_s=self.config.daemon.stop_timeout_s,
            )
            await self.command_safe()
            raise NotReady(f"the {self.command_name} did not {fault.kind} in time")
        return True

    async def command_safe(self) -> bool:
        """``make_safe``, its failures logged; True if every step of it succeeded."""
        failures = await make_safe(self.robot, self.config)
        if failures:
            log.error("safe state incomplete", failures=failures)
        return not failures

    async def close(self, reason: str) -> None:
        """Refuse commands from now on; stop the work (its records say so) and, if it has not
        ended within ``daemon.stop_timeout_s``, cancel it."""
        self.closed = reason
        command = self._command if self.work_under_way else None
        if command is None:
            return
        log.info("stopping the work", command=self.command_name, reason=reason)
        try:
            await self.stop(reason)
        except NotReady:
            log.error("the work did not stop in time; cancelling it", command=self.command_name)
            command.cancel()
            await asyncio.wait({command}, timeout=1.0)

    # -- commands: admitted by the table, one at a time ------------------------------------------

    async def home(self, *, declare: bool = False) -> None:
        """Home the arm (``PickCycle.home``); declared, also from faulted."""
        name = "declare_home" if declare else "home"
        await self.exclusive(name, lambda: self.cycle.home(declare=declare))

    async def reset(self, *, declare_home: bool = False, then_home: bool = False) -> None:
        """Clear a fault or a stop (``PickCycle.reset``); with ``then_home``, home the arm
        after, unless the fault lost the pan/tilt reference (then home must be declared)."""

        async def work() -> None:
            if self.state in HALTED_STATES:
                await self.cycle.reset(declare_home=declare_home)
            if then_home and self.state == "unhomed" and self.reference_kept:
                await self.cycle.home()

        await self.exclusive("reset", work)

    async def measure(self) -> TubeMeasurement:
        """The tube mouth by the marker against the counters', the arm at rest (``measure``):
        only when idle, and ``NotReady`` (nothing moved) if no marker is fitted or none is seen."""

        async def work() -> TubeMeasurement:
            if not self.config.marker.fitted:
                raise NotReady("no marker is fitted on the end-effector (marker.fitted: false)")
            if self.find_marker is None:
                raise NotReady("this session has no marker finder")
            found = await self.measure_tube()
            if isinstance(found, MarkerNotSeen):
                raise NotReady(f"cannot measure the tube: {found.reason}")
            return found

        return await self.exclusive("measure", work)

    async def measure_tube(self) -> TubeMeasurement | MarkerNotSeen:
        """One marker measurement where the arm is now (``measure.measure_tube``)."""
        if self.find_marker is None:
            return MarkerNotSeen("this session has no marker finder")
        return await measure_tube(
            self.config, self.robot, self.feedback, self.model.links, self.find_marker, self.truth
        )

    async def pick_at(self, point: Point) -> PickRecord:
        """One pick with the tube mouth sent to ``point`` (base frame)."""
        return await self.exclusive("pick", lambda: self.cycle.pick_at(point))

    async def calibrate(self, poses: Sequence[Joints]) -> Sweep:
        """Visit the calibration ``poses`` and look for the marker at each with ``find_marker``
        (``calibration.sweep``); from ``idle`` only (homed, not faulted), and ``NotReady``
        (nothing moved) if no marker is fitted or the session has no marker finder."""
        find = self.find_marker
        if not self.config.marker.fitted:
            raise NotReady("no marker is fitted on the end-effector (marker.fitted: false)")
        if find is None:
            raise NotReady("this session has no marker finder")
        return await self.exclusive("calibrate", lambda: sweep(self, poses, find))

    async def pick_seen(self) -> HarvestSummary:
        """Pick what the camera sees now: one survey, its queue in order."""
        return await self._collecting(self.cycle.pick_seen)

    async def harvest(self, max_picks: int | None = None) -> HarvestSummary:
        """Detect, plan and pick until nothing reachable is left or ``max_picks`` attempts; a
        fault or a stop ends it (its records are in the summary)."""
        limit = max_picks if max_picks is not None else self.config.pick.max_picks

        async def work(summary: HarvestSummary) -> None:
            with contextlib.suppress(Fault):  # recorded; the state says how it ended
                await self.cycle.harvest(summary, limit)

        try:
            return await self._collecting(work)
        finally:
            self.session.ended_wall_time = time.time()
            if self._log is not None:
                self._log.write_session(self.session)

    async def _collecting(
        self, work: Callable[[HarvestSummary], Coroutine[Any, Any, None]]
    ) -> HarvestSummary:
        """Run the pick command ``work`` with a summary that gathers every record it writes."""
        summary = HarvestSummary(self.session)

        async def collect() -> HarvestSummary:
            self._records_sink = summary.records
            try:
                await work(summary)
            finally:
                self._records_sink = None
            return summary

        return await self.exclusive("pick", collect)

    def request_stop(self, reason: str = "stop requested") -> None:
        """Stop the running motion now (its work ends stopped); ``stop`` waits for the end."""
        self._cancel(Fault(FaultKind.STOP, reason))

    def request_estop(self, reason: str = "e-stop") -> None:
        """Cancel the running motion now (its work ends faulted); ``estop`` also faults idle."""
        self._cancel(Fault(FaultKind.ESTOP, reason))

    async def exclusive(self, name: str, work: Callable[[], Coroutine[Any, Any, T]]) -> T:
        """Run ``work`` as the command ``name``, admitted if no other command runs and the state
        is one the table lets it start from (``COMMAND_SOURCES``). Shielded: the caller's
        cancellation does not cut it short."""
        if self.closed is not None:
            raise NotReady(f"harvestd is stopping ({self.closed})")
        if not self.supervisor.running:  # never entered, or broken: nothing moves unwatched
            raise NotReady("the supervisor is not running (see the log): restart harvestd")
        if self.work_under_way:
            raise Busy(f"a {self.command_name} is running (state {self.state}); one at a time")
        if self.state not in COMMAND_SOURCES[name]:
            if self.state == "faulted" and self.fault is not None:
                raise NotReady(f"faulted ({self.fault.reason}): reset first", self.fault)
            raise NotReady(f"state is {self.state}: reset or home first")
        task = asyncio.create_task(work(), name=f"harvestd-{name}")
        self._command, self.command_name = task, name
        task.add_done_callback(self._command_done)
        return await asyncio.shield(task)

    def _command_done(self, task: asyncio.Task[Any]) -> None:
        if self._command is task:
            self._command, self.command_name = None, None
        if not task.cancelled():
            task.exception()  # retrieved here: its requester may be gone


__all__ = ["PickSession"]
