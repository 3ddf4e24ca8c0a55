"""The service, ``harvestd run``: owns the robot, serves the control socket, talks to systemd.

Lifecycle (``Daemon.run``), always on the wall clock, the simulated robot included:

1. the control socket's path is checked before anything is opened (a path too long for
   ``AF_UNIX``, a directory that cannot be made, another daemon listening there: an error; a
   stale socket is removed), the perception worker is started and warmed up, the pick log is
   opened;
2. the drivers come up as one transaction (``open_robot`` closes what it opened if a device
   fails), the session's supervisor starts, the arm is homed, the feedback heartbeat starts, the
   control socket listens, and ``READY=1`` goes to systemd; ``STATUS=`` follows the state;
3. SIGTERM or SIGINT: motions are refused, the current one is stopped (``request_stop``; the
   session writes the interrupted pick's record, outcome ``stopped``), the robot is made safe
   (servos at zero, carriage holding, vacuum in its safe state) and the servos are checked to be
   still on the counter, ``STOPPING=1``, then the socket, the devices and the log are closed.

The watchdog (``WATCHDOG=1``) pings only while ``FeedbackHeartbeat`` beat in the last
``PROGRESS_WINDOW_S`` and the supervisor runs (one that broke has faulted the session, and
only a restart brings it back). The heartbeat is a task that reads the joints every
``HEARTBEAT_PERIODS`` control periods. A beat proves that the event loop runs its timers on time
(a blocked loop beats no more), that the daemon's own tasks are alive, and that the pulse
counter answers with fresh readings (and the carriage transducer, when fitted): the feedback
the velocity loop steers by. It does not prove that a running approach tracks well; the loop
faults on that itself. The supervisor faults the session when the feedback is lost and pauses
until a reset; the heartbeat goes on reading, so the pings say whether the daemon can see its
robot, faulted or not.

``Service`` serves the requests from the pick session: one motion at a time (a second one gets
``busy``); ``stop`` and ``estop`` act at once, whatever runs.
"""

from __future__ import annotations

import asyncio
import math
import os
import signal
import time
from collections import Counter
from collections.abc import Callable, Coroutine, Mapping
from contextlib import AsyncExitStack
from pathlib import Path
from typing import Any, assert_never

import numpy as np
import structlog

from harvestd import clock
from harvestd.api import (
    ApiError,
    ControlServer,
    ErrorCode,
    EstopRequest,
    HomeRequest,
    PickRequest,
    Request,
    ResetRequest,
    StatusRequest,
    StopRequest,
    WatchRequest,
    prepare_socket_path,
)
from harvestd.config import HarvestdConfig
from harvestd.config.daemon import db_path as default_db_path
from harvestd.config.daemon import socket_path as default_socket_path
from harvestd.control.kinematics import Joints, Point
from harvestd.drivers import Frame, Intrinsics, Robot, open_robot
from harvestd.errors import DriverError, HarvestdError, ResetRefused, UnreachableError
from harvestd.fsm import ACTIVE_STATES, Event, Fault, Locator, PickLogWriter, PickSession, Stopped
from harvestd.logs import get_logger
from harvestd.motion import Feedback, MotionFault
from harvestd.notify import Notifier, Watchdog
from harvestd.picklog import ThreadedPickLog
from harvestd.records import OUTCOMES, PickRecord, pick_to_dict
from harvestd.safety import make_safe
from harvestd.tasks import OwnedLoop
from harvestd.vision import PerceptionRunner

log = get_logger("harvestd.daemon")

HEARTBEAT_PERIODS = 4  # the heartbeat reads the joints every this many control periods
PROGRESS_WINDOW_S = 0.5  # the watchdog pings only if the heartbeat beat this recently
SIGNALS = (signal.SIGTERM, signal.SIGINT)
_DRAIN_S = 1.0  # at shutdown, longest wait for replies still being written
_STILL_WINDOW_PERIODS = 10  # counter readings this many periods apart show the servos still


class FeedbackHeartbeat(OwnedLoop):
    """An owned loop that reads the joints every ``period_s`` (loop clock); each fresh reading
    is a beat. ``alive()``: whether it beat within the last ``window_s`` (the watchdog's
    progress predicate). ``joints`` is the last reading; ``error`` why the last read failed, or
    None. A loss is logged once it has lasted ``window_s`` (a single late reading is not one)."""

    task_name = "harvestd-heartbeat"

    def __init__(self, feedback: Feedback, period_s: float, window_s: float) -> None:
        self._feedback = feedback
        self.period_s = period_s
        self.window_s = window_s
        self.beats = 0
        self.last_beat_s = -math.inf
        self.joints: Joints | None = None
        self.error: str | None = None

    def alive(self) -> bool:
        return asyncio.get_running_loop().time() - self.last_beat_s <= self.window_s

    async def run(self) -> None:
        loop = asyncio.get_running_loop()
        due = loop.time()
        told = False  # that the feedback is lost
        while True:
            due = max(due + self.period_s, loop.time())  # late: skip, never burst
            await asyncio.sleep(due - loop.time())
            try:
                joints = await self._feedback.joints(loop.time())
            except (MotionFault, DriverError) as exc:
                self.error = f"{type(exc).__name__}: {exc}"
                if not told and not self.alive():
                    log.warning("feedback lost", error=self.error)
                    told = True
                continue
            if told:
                log.info("feedback back", after=self.error)
                told = False
            self.error = None
            self.joints = joints
            self.beats += 1
            self.last_beat_s = loop.time()


Work = Callable[[], Coroutine[Any, Any, dict[str, Any]]]


class Service:
    """The control socket's handler over one ``PickSession``.

    Motions (pick, home, reset) run one at a time as a task this object owns, shielded from the
    request: a client that hangs up does not cancel a pick halfway (that would lose its record).
    ``stop`` and ``estop`` set a halt that cancels the running motion and any motion the session
    starts until the request ends, so nothing slips through between two steps of a pick.
    """

    def __init__(
        self,
        config: HarvestdConfig,
        robot: Robot,
        locate: Locator,
        picklog: PickLogWriter,
        *,
        notifier: Notifier,
        config_source: str,
        socket_path: Path,
        db_path: Path,
    ) -> None:
        self.config = config
        self.robot = robot
        self.notifier = notifier
        self.socket_path = socket_path
        self.db_path = db_path
        self._log = picklog
        self.server: ControlServer | None = None
        self.heartbeat: FeedbackHeartbeat | None = None
        self.watchdog: Watchdog | None = None
        self.stopping = False
        self.outcomes: Counter[str] = Counter()
        self._loop = asyncio.get_running_loop()
        self._started_s = self._loop.time()
        self._motion: asyncio.Task[dict[str, Any]] | None = None
        self._motion_name: str | None = None
        self._halt: tuple[str, str] | None = None  # ("stop" | "estop", reason)
        self._handling = 0
        self._idle = asyncio.Event()
        self._idle.set()
        self._safe = False
        self.session = PickSession(
            config,
            robot,
            locate,
            log_writer=self._log,
            on_event=self._on_event,
            config_source=config_source,
            record_traces=True,
        )

    @property
    def homed(self) -> bool:
        return self.session.homed

    # -- the session's events -------------------------------------------------------------------

    def _on_event(self, event: Event) -> None:
        try:
            self._note(event)
        except Exception:  # a bug here must not break the pick that emitted the event
            log.exception("event handling failed", session_event=event)
        if self.server is not None:
            self.server.publish(event)

    def _note(self, event: Event) -> None:
        kind = event.get("event")
        if kind == "phase":
            if event.get("status") == "start":
                self._apply_halt()
        elif kind == "state":
            log.info("state", state=event.get("state"), fault=event.get("fault"))
            self.notifier.status(self.status_line())
        elif kind == "record":
            self.outcomes[str(event.get("outcome"))] += 1
            self._log.write_session(self.session.session)  # keep the session row current

    def _apply_halt(self) -> None:
        # Called as the session starts a motion task, before it runs one step.
        if self._halt is None:
            return
        kind, reason = self._halt
        if kind == "estop":
            self.session.request_estop(reason)
        else:
            self.session.request_stop(reason)

    def status_line(self) -> str:
        """One line for systemd's ``STATUS=``."""
        s = self.session
        text = s.state
        if s.state == "faulted" and s.fault_reason:
            text += f": {s.fault_reason}"
        pick_id = structlog.contextvars.get_contextvars().get("pick_id")
        if s.state in ACTIVE_STATES and pick_id:
            text += f" (pick {pick_id})"
        return f"{text}; {s.session.picked} of {s.session.picks_attempted} picked"

    # -- requests -------------------------------------------------------------------------------

    async def handle(self, request: Request) -> Mapping[str, Any]:
        self._handling += 1
        self._idle.clear()
        try:
            return await self._dispatch(request)
        finally:
            self._handling -= 1
            if self._handling == 0:
                self._idle.set()

    async def _dispatch(self, request: Request) -> dict[str, Any]:
        if isinstance(request, StatusRequest | WatchRequest):
            return self.status()
        if isinstance(request, PickRequest):
            at = request.at
            if at is None:
                return await self._run_motion("pick", ("idle",), self._pick_seen)
            point = Point(*at)
            return await self._run_motion("pick", ("idle",), lambda: self._pick_at(point))
        if isinstance(request, HomeRequest):
            declare = request.declare
            # Declared, home also leaves faulted: the operator has put the arm home by hand.
            allowed = ("idle", "stopped", "faulted") if declare else ("idle", "stopped")
            return await self._run_motion("home", allowed, lambda: self._home(declare))
        if isinstance(request, ResetRequest):
            return await self._run_motion("reset", ("idle", "stopped", "faulted"), self._reset)
        if isinstance(request, StopRequest):
            return await self._stop("operator stop")
        if isinstance(request, EstopRequest):
            return await self._estop(request.reason or "operator e-stop")
        assert_never(request)

    def _refuse_unless(self, allowed: tuple[str, ...]) -> None:
        if self.stopping:
            raise ApiError(ErrorCode.NOT_READY, "harvestd is stopping")
        if self._motion is not None:
            raise ApiError(
                ErrorCode.BUSY,
                f"a {self._motion_name} is running (state {self.session.state}); "
                "one motion at a time",
            )
        state = self.session.state
        if state in allowed:
            return
        if state == "faulted":
            raise ApiError(
                ErrorCode.NOT_READY, f"faulted ({self.session.fault_reason}): reset first"
            )
        raise ApiError(ErrorCode.NOT_READY, f"state is {state}: reset or home first")

    async def _run_motion(self, name: str, allowed: tuple[str, ...], work: Work) -> dict[str, Any]:
        self._refuse_unless(allowed)
        self._halt = None
        task = asyncio.create_task(self._guarded(work), name=f"harvestd-{name}")
        self._motion, self._motion_name = task, name
        task.add_done_callback(self._motion_done)
        # Shielded: if this request is cancelled (the server closes), the motion goes on until
        # the shutdown stops it the safe way, with its record.
        return await asyncio.shield(task)

    def _motion_done(self, task: asyncio.Task[dict[str, Any]]) -> None:
        if self._motion is task:
            self._motion, self._motion_name = None, None
        if not task.cancelled():
            task.exception()  # retrieved here: its requester may be gone

    async def _guarded(self, work: Work) -> dict[str, Any]:
        """``work`` with the session's outcomes as typed errors of the protocol."""
        try:
            return await work()
        except Fault as exc:
            raise ApiError(ErrorCode.FAULT, exc.reason) from exc
        except Stopped as exc:
            raise ApiError(ErrorCode.STOPPED, str(exc)) from exc
        except (UnreachableError, ApiError):
            raise
        except ResetRefused as exc:  # the supervisor still sees the cause
            raise ApiError(ErrorCode.FAULT, str(exc)) from exc
        except (MotionFault, DriverError) as exc:
            # An error the session let through outside a motion task: it may be left in an
            # active state with nothing running. Fault it, so that reset gets it going again.
            reason = f"{type(exc).__name__}: {exc}"
            if self.session.state in ACTIVE_STATES:
                await self.session.estop(f"unhandled {reason}")
            raise ApiError(ErrorCode.FAULT, reason) from exc
        except HarvestdError as exc:
            if self.session.state == "faulted":  # e.g. the supervisor tripped between steps
                raise ApiError(ErrorCode.FAULT, self.session.fault_reason or str(exc)) from exc
            raise ApiError(ErrorCode.NOT_READY, str(exc)) from exc

    def _records(self, records: list[PickRecord]) -> list[dict[str, object]]:
        return [pick_to_dict(r, include_trace=False) for r in records]

    async def _pick_at(self, point: Point) -> dict[str, Any]:
        record = await self.session.pick_at(point)
        return {"records": self._records([record]), "state": self.session.state}

    async def _pick_seen(self) -> dict[str, Any]:
        """One survey, then every target of its queue in the planner's order; a fault or a
        stop ends the request (the records so far are in the log)."""
        plan = await self.session.survey()
        rejected = [
            {"centre_base_m": list(r.sighting.centre_base_m), "reason": r.reason}
            for r in plan.rejected
        ]
        if not plan.queue and plan.rejected:
            raise ApiError(
                ErrorCode.UNREACHABLE,
                f"{len(plan.rejected)} apple(s) in view, none reachable: {plan.rejected[0].reason}",
            )
        share = self.session.survey_share(len(plan.queue))
        records: list[PickRecord] = []
        for target in plan.queue:
            if self._halt is not None:
                break
            try:
                records.append(
                    await self.session.pick_at(target.point, target=target, shared_s=share)
                )
            except UnreachableError as exc:
                # Refused before anything moved: its record is the session's last one.
                log.info("target unreachable", reason=str(exc))
                last = self.session.records[-1] if self.session.records else None
                if last is not None and (last.outcome, last.fault) == ("unreachable", str(exc)):
                    records.append(last)
        if self._halt is not None:  # halted between two picks, with nothing moving
            kind, reason = self._halt
            code = ErrorCode.FAULT if kind == "estop" else ErrorCode.STOPPED
            raise ApiError(code, f"{kind}: {reason}")
        return {
            "records": self._records(records),
            "rejected": rejected,
            "state": self.session.state,
        }

    def _readiness(self) -> dict[str, Any]:
        s = self.session
        return {"state": s.state, "homed": self.homed, "reference_lost": s.reference_lost}

    async def _home(self, declare: bool) -> dict[str, Any]:
        await self.session.home(declare=declare)
        return self._readiness()

    async def _reset(self) -> dict[str, Any]:
        """Clear a fault or a stop, then home, unless the fault lost the pan/tilt reference:
        then the reply says so and ``home`` with ``declare`` is the operator's next step."""
        if self.session.state in ("faulted", "stopped"):
            await self.session.reset()
        if self.session.state == "idle" and not self.homed and self.session.reference_lost is None:
            await self.session.home()
        return self._readiness()

    async def _await_motion(self, timeout_s: float) -> bool:
        """Wait for the running motion to end; False if it is still running after the timeout."""
        motion = self._motion
        if motion is None:
            return True
        done, _ = await asyncio.wait({motion}, timeout=timeout_s)
        return bool(done)

    async def _stop(self, reason: str) -> dict[str, Any]:
        moving = self._motion is not None
        if moving:
            self._halt = ("stop", reason)
            self.session.request_stop(reason)
            if not await self._await_motion(self.config.daemon.stop_timeout_s):
                await self._safe_beside_motion("stop")
                raise ApiError(ErrorCode.INTERNAL, "the motion did not stop in time")
        return {"state": self.session.state, "was_moving": moving}

    async def _estop(self, reason: str) -> dict[str, Any]:
        moving = self._motion is not None
        self._halt = ("estop", reason)
        self.session.request_estop(reason)
        if not await self._await_motion(self.config.daemon.stop_timeout_s):
            await self._safe_beside_motion("estop")
        elif self.session.state != "faulted":
            await self.session.estop(reason)  # nothing was moving: make safe and fault
        else:
            # Faulted already (by this e-stop's motion, or before it): command the safe state
            # again, so that one which did not complete is retried.
            await self._command_safe()
        return {
            "state": self.session.state,
            "fault": self.session.fault_reason,
            "was_moving": moving,
        }

    async def _command_safe(self) -> bool:
        """``make_safe``, its failures logged; True if every step of it succeeded."""
        failures = await make_safe(self.robot, self.config)
        if failures:
            log.error("safe state incomplete", failures=failures)
        return not failures

    async def _safe_beside_motion(self, request: str) -> None:
        """The running motion did not end within ``daemon.stop_timeout_s`` of a stop or an
        e-stop: make the robot safe beside it (the motion may still be commanding it)."""
        log.error(
            "the motion did not end in time; making safe beside it",
            request=request,
            motion=self._motion_name,
            timeout_s=self.config.daemon.stop_timeout_s,
        )
        await self._command_safe()

    def status(self) -> dict[str, Any]:
        s = self.session
        last = s.records[-1] if s.records else None
        hb = self.heartbeat
        joints: dict[str, float] | None = None
        if hb is not None and hb.joints is not None:
            q = hb.joints
            joints = {
                "pan_deg": math.degrees(q.pan_rad),
                "tilt_deg": math.degrees(q.tilt_rad),
                "prismatic_m": q.prismatic_m,
                "age_s": self._loop.time() - hb.last_beat_s,
            }
        errors = self.server.error_counts if self.server is not None else Counter()
        return {
            "state": s.state,
            "fault": s.fault_reason,
            "homed": self.homed,
            "reference_lost": s.reference_lost,
            "busy": self._motion_name,
            "stopping": self.stopping,
            "session_id": s.session.session_id,
            "uptime_s": self._loop.time() - self._started_s,
            "counts": {
                "attempts": s.session.picks_attempted,
                "picked": s.session.picked,
                "outcomes": {o: self.outcomes.get(o, 0) for o in OUTCOMES},
            },
            "last_record": pick_to_dict(last, include_trace=False) if last is not None else None,
            "joints": joints,
            "feedback": {
                # A heartbeat that crashed or stopped keeps its last joints: not ok.
                "ok": hb is not None and hb.running and hb.alive(),
                "error": hb.error if hb is not None else None,
                "readings": hb.beats if hb is not None else 0,
            },
            "watchdog": {
                "enabled": self.watchdog is not None,
                "pings": self.watchdog.pings if self.watchdog is not None else 0,
                "missed": self.watchdog.missed if self.watchdog is not None else 0,
            },
            "socket_errors": {str(code): errors.get(code, 0) for code in ErrorCode},
            "clients": self.server.clients if self.server is not None else 0,
            "socket": str(self.socket_path),
            "db": str(self.db_path),
            "pid": os.getpid(),
        }

    # -- life -----------------------------------------------------------------------------------

    async def start(self) -> None:
        """Home the arm (the first homing declares the present pose home)."""
        await self.session.home()

    async def shutdown(self, reason: str) -> None:
        """Refuse motions, stop the running one safely, make the robot safe, check the servos
        are still, and let the replies already due go out."""
        await self._end_motion(reason)
        await self._make_safe()
        await self._check_still()
        try:
            await asyncio.wait_for(self._idle.wait(), _DRAIN_S)
        except TimeoutError:
            log.warning("requests still running at shutdown", requests=self._handling)

    async def _end_motion(self, reason: str) -> None:
        """Refuse new motions; stop the running one (its pick records it), and if it has not
        ended within ``daemon.stop_timeout_s``, cancel it."""
        self.stopping = True
        self._halt = ("stop", reason)
        if self._motion is None:
            return
        name = self._motion_name
        log.info("stopping the motion", request=name, reason=reason)
        self.session.request_stop(reason)
        if not await self._await_motion(self.config.daemon.stop_timeout_s):
            motion = self._motion
            log.error("the motion did not stop in time; cancelling it", request=name)
            if motion is not None:
                motion.cancel()
                await asyncio.wait({motion}, timeout=_DRAIN_S)

    async def _make_safe(self) -> None:
        self._safe = await self._command_safe()
        if self._safe:
            vacuum = self.config.pick.vacuum.safe_state
            log.info("safe state", servos="stopped", carriage="holding", vacuum=vacuum)

    async def _check_still(self) -> None:
        """Read the counter twice, ``_STILL_WINDOW_PERIODS`` apart: no step pulse between the
        two readings means the servos are stopped."""
        period = self.config.control.period_s
        window = _STILL_WINDOW_PERIODS * period
        try:
            await asyncio.sleep(3 * period)  # let the stop reach the board
            first = await self.robot.counter.read()
            await asyncio.sleep(window)
            last = await self.robot.counter.read()
        except DriverError as exc:
            log.error("servos not checked: the counter did not answer", error=str(exc))
            return
        pan = last.pan_counts - first.pan_counts
        tilt = last.tilt_counts - first.tilt_counts
        if pan == 0 and tilt == 0:
            log.info("servos stopped", window_ms=window * 1e3, pan_counts=last.pan_counts,
                     tilt_counts=last.tilt_counts)  # fmt: skip
        else:
            log.error("servos still moving", window_ms=window * 1e3, pan_counts_moved=pan,
                      tilt_counts_moved=tilt)  # fmt: skip

    async def close(self) -> None:
        """Last words, whatever ended the daemon: no motion left running, the robot safe (if the
        shutdown did not get there) and the session row closed with its end time."""
        await self._end_motion("daemon closing")
        if not self._safe:
            await self._make_safe()
        self.session.session.ended_wall_time = time.time()
        self._log.write_session(self.session.session)


async def _warm_up(locate: PerceptionRunner) -> None:
    """Run perception once on a blank frame, so the first pick does not wait for the worker
    process to start (about a second) inside its detect time limit."""
    blank = Frame(
        rgb=np.zeros((16, 16, 3), dtype=np.uint8),
        depth_m=np.zeros((16, 16), dtype=np.float32),
        intrinsics=Intrinsics(16, 16, 16.0, 16.0, 8.0, 8.0),
        stamp_s=0.0,
    )
    await locate(blank)


class Daemon:
    """``harvestd run``: ``await Daemon(config, ...).run()`` returns when a signal stopped it
    cleanly; a failed start-up raises (``ControlSocketError``, ``PickLogError``: bad usage or
    configuration; ``DriverError``, ``Fault``: the robot could not be brought up)."""

    def __init__(
        self,
        config: HarvestdConfig,
        *,
        config_source: str = "(built-in)",
        socket_path: str | Path | None = None,
        db_path: str | Path | None = None,
        env: Mapping[str, str] | None = None,
    ) -> None:
        self.config = config
        self.config_source = config_source
        self._env = os.environ if env is None else env
        self.socket_path = (
            Path(socket_path) if socket_path else default_socket_path(config.daemon, self._env)
        )
        self.db_path = Path(db_path) if db_path else default_db_path(config.daemon, self._env)
        self.notifier = Notifier(self._env)
        self.service: Service | None = None
        self._ready = False
        self._stop_reason: str | None = None
        self._stop = asyncio.Event()

    async def run(self) -> None:
        loop = asyncio.get_running_loop()
        main = asyncio.current_task()
        assert main is not None
        for sig in SIGNALS:
            loop.add_signal_handler(sig, self._on_signal, sig, main)
        try:
            await self._run()
        except asyncio.CancelledError:
            if self._stop_reason is None or self._ready:
                raise
            main.uncancel()
            log.info("stopped during start-up", signal=self._stop_reason)
        finally:
            for sig in SIGNALS:
                loop.remove_signal_handler(sig)
            self.notifier.close()

    def _on_signal(self, sig: int, main: asyncio.Task[Any]) -> None:
        name = signal.Signals(sig).name
        if self._stop_reason is not None:
            log.info("already stopping", signal=name)
            return
        self._stop_reason = name
        log.info("signal received; stopping", signal=name)
        if self._ready:
            self._stop.set()
        else:
            main.cancel()  # the start-up unwinds: whatever was opened is closed

    async def _run(self) -> None:
        config = self.config
        log.info(
            "starting",
            config=self.config_source,
            drivers=config.drivers.kind,
            socket=str(self.socket_path),
            db=str(self.db_path),
        )
        async with AsyncExitStack() as stack:
            await prepare_socket_path(self.socket_path)
            locate = await stack.enter_async_context(PerceptionRunner(config))
            await _warm_up(locate)
            picklog = await stack.enter_async_context(
                ThreadedPickLog(self.db_path, synchronous=config.daemon.db_synchronous)
            )
            robot = await stack.enter_async_context(open_robot(config))
            service = self.service = Service(
                config,
                robot,
                locate,
                picklog,
                notifier=self.notifier,
                config_source=self.config_source,
                socket_path=self.socket_path,
                db_path=self.db_path,
            )
            stack.push_async_callback(service.close)
            # The supervisor watches the feedback, the links and the limits in every state.
            await stack.enter_async_context(service.session.supervised())
            await service.start()
            heartbeat = FeedbackHeartbeat(
                service.session.feedback,
                HEARTBEAT_PERIODS * config.control.period_s,
                PROGRESS_WINDOW_S,
            )
            service.heartbeat = await stack.enter_async_context(heartbeat)
            server = ControlServer(
                self.socket_path,
                service,
                max_request_bytes=config.daemon.request_max_bytes,
                max_clients=config.daemon.max_clients,
                client_queue_max=config.daemon.client_queue_max,
            )
            service.server = await stack.enter_async_context(server)
            supervisor = service.session.supervisor
            assert supervisor is not None  # entered above

            def progressing() -> bool:
                return heartbeat.alive() and supervisor.running

            watchdog = Watchdog.from_env(
                self.notifier,
                progressing,
                fraction=config.daemon.watchdog_ping_fraction,
                env=self._env,
            )
            if watchdog is not None:
                service.watchdog = await stack.enter_async_context(watchdog)
            self._ready = True
            self.notifier.ready(service.status_line())
            log.info(
                "ready",
                session=service.session.session.session_id,
                watchdog_interval_s=watchdog.interval_s if watchdog is not None else None,
            )
            await self._stop.wait()
            reason = self._stop_reason or "stop"
            await service.shutdown(reason)
            self.notifier.stopping(f"stopping ({reason})")
        log.info("stopped", signal=self._stop_reason)


def run_daemon(
    config: HarvestdConfig,
    *,
    config_source: str = "(built-in)",
    socket_path: str | None = None,
    db_path: str | None = None,
) -> None:
    """Run the daemon on the wall clock until a signal stops it (see ``Daemon``)."""
    daemon = Daemon(config, config_source=config_source, socket_path=socket_path, db_path=db_path)
    clock.run(daemon.run(), realtime=True)


__all__ = ["HEARTBEAT_PERIODS", "PROGRESS_WINDOW_S", "Daemon", "FeedbackHeartbeat", "Service"]
