"""The service, ``harvestd run``: owns the robot, serves the control socket, talks to systemd.

Lifecycle (``Daemon.run``), always on the wall clock, the simulated robot included:

1. the control socket's path is checked before anything is opened (a path too long for
   ``AF_UNIX``, a directory that cannot be made, another daemon listening there: an error; a
   stale socket is removed), the perception worker is started and warmed up, the pick log is
   opened;
2. the drivers come up as one transaction (``open_robot`` closes what it opened if a device
   fails), the session is entered (its supervisor starts), the arm is homed, the control socket
   listens, and ``READY=1`` goes to systemd; ``STATUS=`` follows the state;
3. SIGTERM or SIGINT: commands are refused, the running one is stopped (the session writes the
   interrupted pick's record, outcome ``stopped``), the robot is made safe (servos at zero,
   carriage holding, vacuum in its safe state) and the servos are checked to be still on the
   counter, ``STOPPING=1``, then the socket, the devices and the log are closed.

The watchdog (``WATCHDOG=1``) pings only while the supervisor runs and read fresh feedback in
its last two rounds (``Supervisor.seeing``): the event loop runs its timers on time (a blocked
loop reads no more), the daemon's own tasks are alive, and the pulse counter answers with
readings within the one staleness bound (and the carriage transducer, when fitted). A
supervisor that broke has faulted the session, and only a restart brings it back; a tripped
one goes on reading, so the pings say whether the daemon can see its robot, faulted or not.

``Service`` maps requests to session calls and the session's errors to replies, and keeps the
metrics. With ``--http`` (``daemon.http``) its port is bound before the bring-up and the
dashboard serves it once the daemon is ready, beside the control socket; its commands go
through ``Service.handle`` as the socket's do.
"""

from __future__ import annotations

import asyncio
import math
import os
import signal
import time
from collections import Counter
from collections.abc import Awaitable, Callable, Mapping
from contextlib import AsyncExitStack
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar, assert_never

import numpy as np
import structlog

from harvestd import clock
from harvestd.api import (
    ControlServer,
    EstopRequest,
    HomeRequest,
    MeasureRequest,
    PickRequest,
    Request,
    ResetRequest,
    StatusRequest,
    StopRequest,
    WatchRequest,
    prepare_socket_path,
)
from harvestd.config import HarvestdConfig
from harvestd.config.daemon import HttpAddress
from harvestd.config.daemon import db_path as default_db_path
from harvestd.config.daemon import socket_path as default_socket_path
from harvestd.control.kinematics import Point
from harvestd.cycle import HarvestSummary
from harvestd.drivers import Frame, Intrinsics, Robot, open_robot
from harvestd.errors import (
    ApiError,
    Busy,
    DriverError,
    Fault,
    Refusal,
    ReplyCode,
    ResetRefused,
    UnreachableError,
)
from harvestd.events import Event, RecordEvent, StateEvent
from harvestd.fsm import ACTIVE_STATES
from harvestd.logs import get_logger
from harvestd.measure import measurement_to_dict
from harvestd.metrics import LiveReadings, ServiceMetrics
from harvestd.notify import Notifier, Watchdog
from harvestd.picklog import ThreadedPickLog
from harvestd.ports import Locator, MarkerFinder, PickLogWriter, PlantTruth
from harvestd.records import OUTCOMES, PickRecord, pick_to_dict
from harvestd.session import PickSession
from harvestd.vision import LastSight, PerceptionRunner

if TYPE_CHECKING:
    from harvestd.web import DashboardServer

log = get_logger("harvestd.daemon")

SIGNALS = (signal.SIGTERM, signal.SIGINT)
_DRAIN_S = 1.0  # at shutdown, longest wait for replies still being written
_STILL_WINDOW_PERIODS = 10  # counter readings this many periods apart show the servos still
T = TypeVar("T")


def _plant_truth(config: HarvestdConfig, robot: Robot) -> PlantTruth | None:
    """The simulated plant's truth, for the true figures of each pick; None on the robot (its
    daemon never imports the simulator)."""
    if config.drivers.kind == "serial":
        return None
    from harvestd.drivers.sim.truth import plant_truth

    return plant_truth(robot)


class Service:
    """The control socket's handler over one ``PickSession``: requests become session calls,
    the session's errors become replies; ``status``, the metrics and the lifecycle. The session
    admits each command (one at a time, by its state) and owns its motions. ``last_sight``: the
    last frame perception was given, for the dashboard and the metrics."""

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
        last_sight: Callable[[], LastSight | None] = lambda: None,
        truth: PlantTruth | None = None,
        find_marker: MarkerFinder | None = None,
    ) -> None:
        self.config = config
        self.robot = robot
        self.notifier = notifier
        self.socket_path = socket_path
        self.db_path = db_path
        self.last_sight = last_sight
        self.metrics = ServiceMetrics(self._readings)
        self._log = self.metrics.timed(picklog)
        self.server: ControlServer | None = None
        self.web: DashboardServer | None = None
        self.watchdog: Watchdog | None = None
        self.outcomes: Counter[str] = Counter()
        self._loop = asyncio.get_running_loop()
        self._started_s = self._loop.time()
        self._status: dict[str, Any] | None = None
        self._status_at = -math.inf
        self._handling = 0
        self._idle = asyncio.Event()
        self._idle.set()
        self.session = PickSession(
            config,
            robot,
            locate,
            log_writer=self._log,
            on_event=self._on_event,
            config_source=config_source,
            record_traces=True,
            truth=truth,
            find_marker=find_marker,
        )

    def _on_event(self, event: Event) -> None:
        try:
            if isinstance(event, StateEvent):
                log.info("state", state=event.state, fault=event.fault)
                self.notifier.status(self.status_line())
            elif isinstance(event, RecordEvent):
                self.outcomes[event.outcome] += 1
                self._log.write_session(self.session.session)  # keep the session row current
            self.metrics.observe(event, self._record(event))
        except Exception:  # a bug here must not break the pick that emitted the event
            log.exception("event handling failed", session_event=event)
        if self.server is not None:
            self.server.publish(event)
        if self.web is not None:
            self.web.publish(event)

    def _record(self, event: Event) -> PickRecord | None:
        """The pick record a record event tells of (the newest kept with its id)."""
        if isinstance(event, RecordEvent):
            for record in reversed(self.session.records):
                if record.pick_id == event.pick_id:
                    return record
        return None

    def loop_time(self) -> float:
        """The event loop's clock (s): the clock of frame stamps and feedback ages."""
        return self._loop.time()

    def _readings(self) -> LiveReadings:
        s = self.session
        return LiveReadings(
            now_s=self._loop.time(),
            state=s.state,
            loop_ticks=s.cycle.loop_counts.ticks,
            loop_overruns=s.cycle.loop_counts.overruns,
            loop_timing=s.cycle.loop_timing,
            link_stats=self.robot.link_stats,
            last_sight=self.last_sight(),
        )

    def status_line(self) -> str:
        """One line for systemd's ``STATUS=``."""
        s = self.session
        text = s.state + (f": {s.fault_reason}" if s.fault_reason else "")
        pick_id = structlog.contextvars.get_contextvars().get("pick_id")
        if s.state in ACTIVE_STATES and pick_id:
            text += f" (pick {pick_id})"
        return f"{text}; {s.session.picked} of {s.session.picks_attempted} picked"

    # -- requests -------------------------------------------------------------------------------

    async def handle(self, request: Request) -> Mapping[str, Any]:
        self._handling += 1
        self._idle.clear()
        try:
            return await _replying(self._dispatch(request))
        finally:
            self._handling -= 1
            if self._handling == 0:
                self._idle.set()

    async def _dispatch(self, request: Request) -> dict[str, Any]:
        s = self.session
        if isinstance(request, StatusRequest | WatchRequest):
            return self.status()
        if isinstance(request, PickRequest):
            if request.at is None:
                return self._picked(await s.pick_seen())
            record = await s.pick_at(Point(*request.at))
            return {"records": [pick_to_dict(record, include_trace=False)], "state": s.state}
        if isinstance(request, HomeRequest):
            await s.home(declare=request.declare)
            return self._readiness()
        if isinstance(request, MeasureRequest):
            return measurement_to_dict(await s.measure()) | {"state": s.state}
        if isinstance(request, ResetRequest):
            await s.reset(then_home=True)
            return self._readiness()
        if isinstance(request, StopRequest):
            moving = await s.stop("operator stop")
            return {"state": s.state, "was_moving": moving}
        if isinstance(request, EstopRequest):
            moving = await s.estop(request.reason or "operator e-stop")
            return {"state": s.state, "fault": s.fault_reason, "was_moving": moving}
        assert_never(request)

    def _picked(self, summary: HarvestSummary) -> dict[str, Any]:
        return {
            "records": [pick_to_dict(r, include_trace=False) for r in summary.records],
            "rejected": summary.rejected,
            "state": self.session.state,
        }

    def _readiness(self) -> dict[str, Any]:
        """The state, and whether the pan/tilt counts are referenced to home: homed (or home
        declared) since the session began, and no fault has cost counts since. It says nothing
        of where the arm is now."""
        s = self.session
        lost = s.reference_lost.reason if s.reference_lost is not None else None
        valid = s.counter_zeroed and s.reference_kept
        return {"state": s.state, "reference_valid": valid, "reference_lost": lost}

    def status(self) -> dict[str, Any]:
        """What ``status`` answers; built at most once a control period, however many ask."""
        now = self._loop.time()
        if self._status is None or now - self._status_at >= self.config.control.period_s:
            self._status, self._status_at = self._build_status(), now
        return self._status

    def _build_status(self) -> dict[str, Any]:
        s = self.session
        last = s.records[-1] if s.records else None
        q = s.feedback.joints
        joints = None
        if q is not None:
            joints = {
                "pan_deg": math.degrees(q.pan_rad),
                "tilt_deg": math.degrees(q.tilt_rad),
                "prismatic_m": q.prismatic_m,
                "age_s": self._loop.time() - s.feedback.last_good_s,
            }
        errors = self.server.error_counts if self.server is not None else Counter()
        return {
            "state": s.state,
            "fault": s.fault_reason,
            "fault_kind": str(s.fault.kind) if s.fault_reason and s.fault else None,
            **{k: v for k, v in self._readiness().items() if k != "state"},
            "busy": s.command_name,
            "stopping": s.closed is not None,
            "session_id": s.session.session_id,
            "uptime_s": self._loop.time() - self._started_s,
            "counts": {
                "attempts": s.session.picks_attempted,
                "picked": s.session.picked,
                "outcomes": {o: self.outcomes.get(o, 0) for o in OUTCOMES},
            },
            "last_record": pick_to_dict(last, include_trace=False) if last is not None else None,
            "unlogged": len(s.unlogged),  # records the pick log has not taken yet
            "control_loop": s.cycle.loop_timing,  # tick timing over the last move, ms
            "joints": joints,
            "feedback": {
                "ok": s.supervisor.seeing(),
                "error": s.feedback.error,
                "readings": s.feedback.readings,
            },
            "watchdog": {
                "enabled": self.watchdog is not None,
                "pings": self.watchdog.pings if self.watchdog is not None else 0,
                "missed": self.watchdog.missed if self.watchdog is not None else 0,
            },
            "socket_errors": {str(code): errors.get(code, 0) for code in ReplyCode},
            "clients": self.server.clients if self.server is not None else 0,
            "socket": str(self.socket_path),
            "dashboard": self.web.url if self.web is not None else None,
            "db": str(self.db_path),
            "pid": os.getpid(),
        }

    # -- life -----------------------------------------------------------------------------------

    async def shutdown(self, reason: str) -> None:
        """Refuse commands, stop the running one safely, make the robot safe, check the servos
        are still, and let the replies already due go out."""
        await self.session.close(reason)
        if await self.session.command_safe():
            vacuum = self.config.pick.vacuum.safe_state
            log.info("safe state", servos="stopped", carriage="holding", vacuum=vacuum)
        await self._check_still()
        try:
            await asyncio.wait_for(self._idle.wait(), _DRAIN_S)
        except TimeoutError:
            log.warning("requests still running at shutdown", requests=self._handling)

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
        """Last words, whatever ended the daemon: no command left running, the robot safe and
        the session row closed with its end time."""
        await self.session.close("daemon closing")
        await self.session.command_safe()
        self.session.session.ended_wall_time = time.time()
        self._log.write_session(self.session.session)


async def _replying(work: Awaitable[T]) -> T:
    """``work`` with the session's errors as the protocol's typed errors."""
    try:
        return await work
    except Fault as exc:
        code = ReplyCode.STOPPED if exc.kind.ends_stopped else ReplyCode.FAULT
        raise ApiError(code, exc.reason, exc.kind) from exc
    except Busy as exc:
        raise ApiError(ReplyCode.BUSY, str(exc)) from exc
    except UnreachableError as exc:
        raise ApiError(ReplyCode.UNREACHABLE, str(exc)) from exc
    except Refusal as exc:  # nothing moved; a fault that holds the session goes with it
        code = ReplyCode.FAULT if isinstance(exc, ResetRefused) else ReplyCode.NOT_READY
        raise ApiError(code, str(exc), exc.fault.kind if exc.fault else None) from exc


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
        http: HttpAddress | None = None,
        env: Mapping[str, str] | None = None,
    ) -> None:
        self.config = config
        self.config_source = config_source
        self.http = http if http is not None else config.daemon.http_address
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
            http_socket = None
            if self.http is not None:
                from harvestd import web  # aiohttp: imported only when the dashboard is on

                http_socket = web.listen(self.http)
                stack.callback(http_socket.close)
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
                last_sight=lambda: locate.last,
                truth=_plant_truth(config, robot),
                find_marker=locate.find_marker,
            )
            stack.push_async_callback(service.close)
            # The session's supervisor watches the feedback, the links and the limits in every
            # state, for as long as the session is entered.
            session = await stack.enter_async_context(service.session)
            await session.home()  # the first homing declares the present pose home
            server = ControlServer(
                self.socket_path,
                service,
                max_request_bytes=config.daemon.request_max_bytes,
                max_clients=config.daemon.max_clients,
                client_queue_max=config.daemon.client_queue_max,
                idle_timeout_s=config.daemon.idle_timeout_s,
                client_rate_hz=config.daemon.client_rate_hz,
                total_rate_hz=config.daemon.total_rate_hz,
            )
            service.server = await stack.enter_async_context(server)
            if http_socket is not None and self.http is not None:
                dashboard = web.DashboardServer(
                    service, http_socket, self.http, web.token_path(self.socket_path)
                )
                service.web = await stack.enter_async_context(dashboard)
            watchdog = Watchdog.from_env(
                self.notifier,
                session.supervisor.seeing,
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
    http: HttpAddress | None = None,
) -> None:
    """Run the daemon on the wall clock until a signal stops it (see ``Daemon``); ``http``
    (else ``daemon.http``) serves the dashboard."""
    daemon = Daemon(
        config, config_source=config_source, socket_path=socket_path, db_path=db_path, http=http
    )
    clock.run(daemon.run(), realtime=True)


__all__ = ["Daemon", "Service"]
