"""``harvestd pick | status | home | measure | stop | estop | reset``: daemon clients.

Each sends one request over the control socket and prints the reply; ``pick``, ``home`` and
``reset`` also print the state and phase events as they happen. Exit codes: 0 done; 2 bad
usage, or the daemon is busy with another motion; 3 target unreachable (nothing moved); 4 a fault
or a stop ended the work, or the robot is not ready for it (faulted, stopped, stopping); 5 no
daemon on the socket.
"""

from __future__ import annotations

import argparse
import asyncio
import sys
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, TextIO, assert_never

from harvestd import clock
from harvestd.api import (
    ControlClient,
    EstopRequest,
    HomeRequest,
    MeasureRequest,
    PickRequest,
    Request,
    ResetRequest,
    StatusRequest,
    StopRequest,
)
from harvestd.api.protocol import COORDINATE_LIMIT_M
from harvestd.cli.common import (
    EXIT_FAULT,
    EXIT_NO_DAEMON,
    EXIT_OK,
    EXIT_UNREACHABLE,
    EXIT_USAGE,
    add_config_option,
    add_json_option,
    config_from,
    finite_float,
    print_json,
)
from harvestd.config.daemon import SOCKET_ENV, DaemonConfig, socket_path
from harvestd.errors import ApiError, DaemonUnreachable, ReplyCode
from harvestd.events import Event, PhaseEvent, RecordEvent, StateEvent

EXIT_BY_CODE: Mapping[ReplyCode, int] = {
    ReplyCode.BAD_REQUEST: EXIT_USAGE,
    ReplyCode.TOO_LARGE: EXIT_USAGE,
    ReplyCode.UNKNOWN_REQUEST: EXIT_USAGE,
    ReplyCode.BUSY: EXIT_USAGE,
    ReplyCode.UNREACHABLE: EXIT_UNREACHABLE,
    ReplyCode.FAULT: EXIT_FAULT,
    ReplyCode.STOPPED: EXIT_FAULT,
    ReplyCode.NOT_READY: EXIT_FAULT,
    ReplyCode.INTERNAL: EXIT_FAULT,
}

Printer = Callable[[dict[str, Any]], str]

_RETRY_S = 0.2  # status --wait: between tries to connect


def register(sub: Any) -> None:
    pick = _add(
        sub,
        "pick",
        "pick one apple, or what the camera sees",
        "Without --at: detect, then pick every reachable apple in view, in the planner's order "
        "(exit 3 if apples are in view but none is reachable). With --at: the apple whose tube-"
        "mouth target is X Y Z, base frame, metres (x forward, y left, z up). Prints the phases "
        "as they happen, then each attempt's record. The pick goes on if this command is "
        "interrupted: harvestd stop stops it.",
    )
    pick.add_argument(
        "--at",
        nargs=3,
        type=coordinate,
        metavar=("X", "Y", "Z"),
        help=f"target, base frame, metres (each within +-{COORDINATE_LIMIT_M:g} m)",
    )
    status = _add(
        sub,
        "status",
        "the daemon's state, joints, counters and last record",
        "The daemon's state, whether the pan/tilt reference is valid, the joints, the counters, "
        "the last record and the socket's errors. With --wait, wait up to SECONDS for the "
        "daemon to answer (it listens once the arm is homed, a few seconds after harvestd run "
        "starts): exit 5 if it has not by then.",
    )
    status.add_argument(
        "--wait",
        type=non_negative,
        default=0.0,
        metavar="SECONDS",
        help="wait this long for the daemon to answer (default 0: ask once)",
    )
    home = _add(
        sub,
        "home",
        "bring the arm home",
        "Drive the arm home (from unhomed, idle or stopped). With --declare, pan and tilt do "
        "not move: they are at their home pose (put there by hand) and that pose becomes home, "
        "and the carriage (which has its own position reading) goes home; needed after a fault "
        "that lost the pan/tilt reference (the step counter has no absolute zero). --declare "
        "also leaves faulted, for a fault that left the counts past a joint limit, which no "
        "reset clears.",
    )
    home.add_argument(
        "--declare", action="store_true", help="pan and tilt are at home: declare that pose home"
    )
    _add(
        sub,
        "measure",
        "the tube mouth by the marker, beside the counters'",
        "With the arm at rest (idle), find the end-effector's marker in pick.marker_check.frames "
        "frames and print the tube mouth it gives, the mouth by the counters' forward "
        "kinematics and the difference (total, (y, z), x); on the simulated robot the plant's "
        "true mouth too. Nothing moves. Exit 4 if not idle, no marker is fitted, or none is seen.",
    )
    _add(
        sub,
        "stop",
        "stop the current motion safely",
        "Stop the motion at once, servos at zero, carriage holding, vacuum in its safe state; "
        "the state becomes stopped (harvestd reset or home to go on). Nothing moving: no-op.",
    )
    estop = _add(
        sub,
        "estop",
        "e-stop: cancel any motion, make safe, fault",
        "Cancel the motion at once, make the robot safe and enter faulted, whatever runs; "
        "works while another request is running. harvestd reset to go on.",
    )
    estop.add_argument("--reason", metavar="TEXT", help="recorded with the fault (200 chars)")
    _add(
        sub,
        "reset",
        "from faulted or stopped back to idle, and home",
        "Clear a fault or a stop, then home the arm; in idle and homed it does nothing.",
    )


def _add(sub: Any, name: str, help: str, description: str | None) -> argparse.ArgumentParser:
    p: argparse.ArgumentParser = sub.add_parser(name, help=help, description=description or help)
    p.add_argument(
        "--socket",
        metavar="PATH",
        help=f"the daemon's control socket (default: ${SOCKET_ENV}, else daemon.socket_path of "
        "--config, else $RUNTIME_DIRECTORY/control.sock, else /run/harvestd/control.sock)",
    )
    add_config_option(p)
    add_json_option(p)
    p.set_defaults(func=_client)
    return p


def _request(args: argparse.Namespace) -> Request:
    command = args.command
    if command == "pick":
        return PickRequest(at=tuple(args.at) if args.at is not None else None)
    if command == "home":
        return HomeRequest(declare=args.declare)
    if command == "measure":
        return MeasureRequest()
    if command == "stop":
        return StopRequest()
    if command == "estop":
        return EstopRequest(reason=args.reason[:200] if args.reason else None)
    if command == "reset":
        return ResetRequest()
    return StatusRequest()


def coordinate(text: str) -> float:
    """An argparse type: a target coordinate, metres, within what the protocol takes."""
    value = finite_float(text)
    if abs(value) > COORDINATE_LIMIT_M:
        raise argparse.ArgumentTypeError(f"{value:g} m is beyond +-{COORDINATE_LIMIT_M:g} m")
    return value


def non_negative(text: str) -> float:
    """An argparse type: a finite number of seconds, >= 0."""
    value = finite_float(text)
    if value < 0.0:
        raise argparse.ArgumentTypeError(f"must be at least 0, got {value:g}")
    return value


def _socket(args: argparse.Namespace) -> Path:
    """``--socket``, else the path the daemon section gives: of ``--config``, or the built-in
    one (``DaemonConfig``'s defaults, with no other section loaded: ``estop`` is on its way)."""
    if args.socket:
        return Path(args.socket)
    return socket_path(config_from(args).daemon if args.config else DaemonConfig())


def _client(args: argparse.Namespace) -> int:
    path = _socket(args)
    wait_s = getattr(args, "wait", 0.0)
    return clock.run(_talk(path, _request(args), args.json, wait_s), realtime=True)


async def _connect(path: Path, wait_s: float) -> ControlClient:
    """A connection to the daemon, tried again every ``_RETRY_S`` for ``wait_s`` seconds;
    ``DaemonUnreachable`` with the last reason after that."""
    deadline = time.monotonic() + wait_s
    while True:
        try:
            return await ControlClient.connect(path)
        except DaemonUnreachable:
            if time.monotonic() + _RETRY_S > deadline:
                raise
        await asyncio.sleep(_RETRY_S)


async def _talk(path: Path, request: Request, as_json: bool, wait_s: float = 0.0) -> int:
    progress = None if as_json or not request.streams_events else Progress(sys.stdout)
    try:
        async with await _connect(path, wait_s) as client:
            reply = await client.request(request, on_event=progress)
    except DaemonUnreachable as exc:
        message = str(exc) if str(exc).startswith(str(path)) else f"{path}: {exc}"
        return _fail(request, "no_daemon", message, EXIT_NO_DAEMON, as_json)
    except ApiError as exc:
        # A fault's exit code is its kind's; other errors go by their reply code.
        code = exc.fault_kind.exit_code if exc.fault_kind else EXIT_BY_CODE[exc.code]
        return _fail(request, str(exc.code), exc.message, code, as_json, exc.fault_kind)
    if as_json:
        print_json({"ok": True, **reply})
    else:
        print(PRINTERS[request.request](reply))
    if request.request == "pick" and not reply.get("records") and reply.get("rejected"):
        return EXIT_UNREACHABLE
    if request.request in ("home", "reset") and not reply.get("reference_valid"):
        return EXIT_FAULT  # cleared, but not ready to pick: the reference must be declared
    return EXIT_OK


def _fail(
    request: Request,
    code: str,
    message: str,
    exit_code: int,
    as_json: bool,
    fault_kind: str | None = None,
) -> int:
    if as_json:
        error = {"code": code, "message": message}
        print_json(
            {"ok": False, "error": error | ({"fault_kind": fault_kind} if fault_kind else {})}
        )
    print(f"harvestd {request.request}: {code}: {message}", file=sys.stderr)
    return exit_code


class Progress:
    """Prints one line per state, phase or record event: seconds since the request, what."""

    def __init__(self, out: TextIO) -> None:
        self._out = out
        self._t0 = time.monotonic()
        self._started: dict[str, float] = {}

    def __call__(self, event: Event) -> None:
        now = time.monotonic() - self._t0
        if isinstance(event, StateEvent):
            line = f"state {event.state}"
            if event.fault:
                line += f": {event.fault}"
        elif isinstance(event, PhaseEvent):
            if event.status == "start":
                self._started[event.phase] = now
                line = f"{event.phase} ..."
            else:
                line = f"{event.phase} done in {now - self._started.get(event.phase, now):.2f} s"
        elif isinstance(event, RecordEvent):
            line = f"record {event.pick_id}: {event.outcome}"
        else:
            assert_never(event)
        print(f"{now:6.2f} s  {line}", file=self._out, flush=True)


def _mm(value: Any) -> str:
    return "-" if value is None else f"{1000.0 * float(value):.1f} mm"


def _record_line(r: Mapping[str, Any]) -> str:
    target = r.get("target_base_m")
    where = "-" if target is None else "(" + ", ".join(f"{v:.3f}" for v in target) + ") m"
    line = (
        f"pick {r['pick_id']}: {r['outcome']}   target {where}   "
        f"approach error {_mm(r.get('approach_error_m'))}   cycle {r['cycle_s']:.2f} s"
    )
    if r.get("fault"):
        line += f"\n  {r['fault']}"
    return line


def _print_pick(reply: dict[str, Any]) -> str:
    records = reply.get("records", [])
    lines = [_record_line(r) for r in records]
    rejected = reply.get("rejected", [])
    if rejected:
        lines.append(f"{len(rejected)} apple(s) in view left out:")
        lines += [f"  {reason}" for reason in rejected]
    if not records and not rejected:
        lines.append("no apple in view")
    lines.append(f"state {reply.get('state')}")
    return "\n".join(lines)


def _reference(r: Mapping[str, Any]) -> str:
    """Whether the pan/tilt counts are referenced to home (not whether the arm is there)."""
    if r.get("reference_valid"):
        return "reference valid"
    if r.get("reference_lost"):
        return "reference lost"
    return "not homed since start"


def _print_status(r: dict[str, Any]) -> str:
    state = f"{r['state']} ({_reference(r)})"
    joints = r.get("joints")
    counts = r["counts"]
    outcomes = ", ".join(f"{k} {v}" for k, v in counts["outcomes"].items() if v) or "-"
    feedback = r["feedback"]
    errors = ", ".join(f"{k} {v}" for k, v in r["socket_errors"].items() if v) or "none"
    watchdog = r["watchdog"]
    last = r.get("last_record")
    rows = [
        ("harvestd", f"pid {r['pid']}, up {r['uptime_s']:.1f} s, session {r['session_id']}"),
        ("state", state + ("; stopping" if r.get("stopping") else "")),
        ("fault", r.get("fault") or "-"),
        (
            "reference",
            f"lost ({r['reference_lost']}): put the arm at its home pose, then harvestd home "
            "--declare"
            if r.get("reference_lost")
            else "valid"
            if r.get("reference_valid")
            else "not homed since start: harvestd home",
        ),
        ("busy", r.get("busy") or "-"),
        (
            "joints",
            "-"
            if joints is None
            else f"pan {joints['pan_deg']:.2f} deg, tilt {joints['tilt_deg']:.2f} deg, "
            f"carriage {joints['prismatic_m']:.4f} m",
        ),
        (
            "feedback",
            (f"ok, {feedback['readings']} readings" if feedback["ok"] else feedback["error"]),
        ),
        ("attempts", f"{counts['attempts']}, picked {counts['picked']} ({outcomes})"),
        ("last pick", "-" if last is None else _record_line(last)),
        ("socket errors", errors),
        (
            "watchdog",
            f"{watchdog['pings']} pings, {watchdog['missed']} withheld"
            if watchdog["enabled"]
            else "off (not under a systemd watchdog)",
        ),
        ("socket", r["socket"]),
        ("pick log", r["db"]),
    ]
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k.ljust(width)}  {v}" for k, v in rows)


def _print_motion(r: dict[str, Any]) -> str:
    text = f"state {r['state']}, {_reference(r)}"
    if r.get("reference_lost"):
        text += (
            f"\npan/tilt reference lost ({r['reference_lost']}): put the arm at its home pose, "
            "then harvestd home --declare"
        )
    return text


def _xyz(value: Any) -> str:
    return "-" if value is None else "(" + ", ".join(f"{v:.4f}" for v in value) + ") m"


def _print_measure(r: dict[str, Any]) -> str:
    d = r["difference_m"]
    lines = [
        f"tube mouth by the marker   {_xyz(r['by_marker_m'])}   "
        f"({r['seen']} of {r['frames']} frames, spread {_mm(r['spread_m'])})",
        f"tube mouth by the counters {_xyz(r['by_counters_m'])}",
        f"difference {_mm(d['total'])}   (y, z) {_mm(d['yz'])}   x {_mm(d['x'])}",
    ]
    if r.get("true_m") is not None:
        lines.append(f"true tube mouth (simulation) {_xyz(r['true_m'])}")
    lines.append(f"state {r['state']}")
    return "\n".join(lines)


def _print_stop(r: dict[str, Any]) -> str:
    did = "stopped the motion" if r.get("was_moving") else "nothing was moving"
    return f"{did}; state {r['state']}"


def _print_estop(r: dict[str, Any]) -> str:
    return f"e-stop: state {r['state']}" + (f" ({r['fault']})" if r.get("fault") else "")


PRINTERS: Mapping[str, Printer] = {
    "pick": _print_pick,
    "status": _print_status,
    "home": _print_motion,
    "reset": _print_motion,
    "measure": _print_measure,
    "stop": _print_stop,
    "estop": _print_estop,
}
