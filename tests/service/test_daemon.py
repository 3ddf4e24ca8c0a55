"""``harvestd run`` as a subprocess on the simulated robot (wall clock), driven by the CLI
clients and by raw socket connections: status, picks, refusals, errors, busy, stop and e-stop,
exit codes. One daemon serves the tests of this module; ``test_daemon_lifecycle.py`` starts its
own for signals, the watchdog and ``kill -9``."""

from __future__ import annotations

import json
import os
import signal
import socket
import stat
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any, Self

import pytest

from harvestd.errors import PickLogError
from harvestd.picklog import PickLog
from harvestd.records import PHASES, PickRecord

# Paced by the wall clock: run after the others, among themselves (`make pytest`).
pytestmark = pytest.mark.wallclock

HARVESTD = (sys.executable, "-m", "harvestd.cli")
START_TIMEOUT_S = 60.0  # a loaded 2-core machine: imports, worker processes, bring-up
CLI_TIMEOUT_S = 60.0
REPLY_TIMEOUT_S = 30.0

# No detach retry, short vacuum hold and release, few apples in view; approach and return take
# 1.5 s each, so a test has time to act on a pick while it runs, however loaded the machine. A
# loaded machine also starves the 200 Hz loop now and then, which (rightly) faults it after 5
# missed ticks in a row, and slows perception past its 5 s limit; these tests are not about
# that (tests/control and tests/pick are), so they allow 1 s of missed ticks and 60 s to detect.
CONFIG = """\
control:
  trajectory: {duration_s: 1.5}
  max_overruns_in_row: 200
pick:
  detach: {retries: 0, hold_s: 0.3}
  vacuum: {release_s: 0.1}
  timeouts: {detecting_s: 60.0}
sim:
  scene: {apples: 3}
"""
REACHABLE = (0.9, 0.05, 0.05)  # base frame, m: pan -3.2 deg, tilt 1.1 deg, carriage 0.20 m
OUT_OF_REACH = (1.6, 0.9, 0.9)  # |y - d2| > d3


def logged(db: Path, pick_id: str, timeout_s: float = 30.0) -> PickRecord:
    """The pick log's row of ``pick_id``, once committed: the daemon's reply can outrun the
    commit by a few milliseconds (the log writes on a thread of its own)."""
    deadline = time.monotonic() + timeout_s
    while True:
        with PickLog(db, readonly=True) as picklog:
            try:
                return picklog.pick(pick_id)
            except PickLogError:
                if time.monotonic() > deadline:
                    raise
        time.sleep(0.01)


def wait_committed(db: Path, attempts: int, timeout_s: float = 30.0) -> None:
    """Until the session row of ``db`` counts ``attempts`` (read by another connection)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with PickLog(db, readonly=True) as picklog:
            if [s.picks_attempted for s in picklog.sessions()] == [attempts]:
                return
        time.sleep(0.01)
    pytest.fail(f"{db}: {attempts} attempt(s) not committed within {timeout_s} s")


def log_records(path: Path) -> list[dict[str, Any]]:
    """The daemon's JSON log lines (each after its ``<N>`` journald priority prefix)."""
    out = []
    for line in path.read_text(errors="replace").splitlines():
        text = line[line.index(">") + 1 :] if line.startswith("<") else line
        try:
            out.append(json.loads(text))
        except ValueError:
            continue
    return out


class DaemonProcess:
    """One ``harvestd run`` child, with its config, socket, pick log and stderr log in ``home``
    (and ``args`` after them)."""

    def __init__(
        self,
        home: Path,
        config: str,
        env: dict[str, str] | None = None,
        socket: Path | None = None,
        db: Path | None = None,
        args: tuple[str, ...] = (),
    ) -> None:
        self.home = home
        self.socket = socket or home / "h.sock"
        self.db = db or home / "h.db"
        self.log_path = home / "daemon.log"
        self.config = home / "harvestd.yaml"
        self.config.write_text(config)
        child_env = {
            k: v for k, v in os.environ.items() if k not in ("NOTIFY_SOCKET", "WATCHDOG_USEC")
        }
        child_env.update(env or {})
        self._log: IO[bytes] = open(self.log_path, "ab")  # noqa: SIM115 (closed in close())
        self.proc = subprocess.Popen(
            [
                *HARVESTD,
                "run",
                "--config",
                str(self.config),
                "--socket",
                str(self.socket),
                "--db",
                str(self.db),
                *args,
            ],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=self._log,
            env=child_env,
            cwd=home,
        )

    def wait_listening(self, timeout_s: float = START_TIMEOUT_S) -> None:
        """Until the control socket answers a status request (it listens once homed)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                pytest.fail(f"daemon exited {self.proc.returncode}:\n{self.log_tail()}")
            try:
                with Conn(self.socket, timeout_s=5.0) as conn:
                    if conn.request({"request": "status"})["ok"]:
                        return
            except OSError:
                pass
            time.sleep(0.05)
        pytest.fail(f"daemon not listening after {timeout_s} s:\n{self.log_tail()}")

    def wait_exit(self, timeout_s: float = 30.0) -> int:
        try:
            return self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            pytest.fail(f"daemon still running {timeout_s} s later:\n{self.log_tail()}")

    def log(self) -> list[dict[str, Any]]:
        return log_records(self.log_path)

    def log_tail(self, n: int = 30) -> str:
        return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-n:])

    def __enter__(self) -> Self:
        """Once it listens; closed (SIGTERM, then waited for) on the way out, however left."""
        try:
            self.wait_listening()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(30.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._log.close()


class Conn:
    """A raw control-socket connection: JSON lines out, JSON lines in, with a timeout."""

    def __init__(self, path: Path, timeout_s: float = REPLY_TIMEOUT_S) -> None:
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.sock.settimeout(timeout_s)
        try:
            self.sock.connect(str(path))
        except OSError:
            self.sock.close()
            raise
        self.file = self.sock.makefile("rb")

    def send(self, message: dict[str, Any] | bytes) -> None:
        data = message if isinstance(message, bytes) else json.dumps(message).encode() + b"\n"
        self.sock.sendall(data)

    def recv(self) -> dict[str, Any]:
        line = self.file.readline()
        if not line:
            raise ConnectionError("the daemon closed the connection")
        message: dict[str, Any] = json.loads(line)
        return message

    def until(self, done: Callable[[dict[str, Any]], bool]) -> list[dict[str, Any]]:
        """Messages up to and including the first one ``done`` accepts."""
        seen = []
        while True:
            seen.append(self.recv())
            if done(seen[-1]):
                return seen

    def reply(self) -> dict[str, Any]:
        """The next reply, skipping events."""
        return self.until(lambda m: "event" not in m)[-1]

    def request(self, message: dict[str, Any]) -> dict[str, Any]:
        self.send(message)
        return self.reply()

    def close(self) -> None:
        self.file.close()
        self.sock.close()

    def __enter__(self) -> Conn:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def state_is(state: str) -> Callable[[dict[str, Any]], bool]:
    return lambda m: m.get("event") == "state" and m.get("state") == state


def cli(*args: str, socket_path: Path | None = None) -> subprocess.CompletedProcess[str]:
    extra = ["--socket", str(socket_path)] if socket_path is not None else []
    return subprocess.run(
        [*HARVESTD, *args, *extra],
        capture_output=True,
        text=True,
        timeout=CLI_TIMEOUT_S,
        stdin=subprocess.DEVNULL,
    )


def cli_json(*args: str, socket_path: Path) -> tuple[int, dict[str, Any]]:
    done = cli(*args, "--json", socket_path=socket_path)
    return done.returncode, json.loads(done.stdout)


@contextmanager
def running_cli(*args: str, socket_path: Path) -> Iterator[subprocess.Popen[str]]:
    """A CLI client running in the background; killed (if need be) and reaped on exit."""
    proc = subprocess.Popen(
        [*HARVESTD, *args, "--socket", str(socket_path)],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.communicate()  # closes the pipes


def first_exit(procs: list[subprocess.Popen[str]]) -> subprocess.Popen[str]:
    """The first of ``procs`` to exit."""
    deadline = time.monotonic() + CLI_TIMEOUT_S
    while time.monotonic() < deadline:
        for proc in procs:
            if proc.poll() is not None:
                return proc
        time.sleep(0.02)
    pytest.fail(f"none of {len(procs)} clients exited within {CLI_TIMEOUT_S} s")


def at_args(point: tuple[float, float, float]) -> list[str]:
    return ["--at", *(str(v) for v in point)]


@pytest.fixture(scope="module")
def daemon(tmp_path_factory: pytest.TempPathFactory) -> Iterator[DaemonProcess]:
    with DaemonProcess(tmp_path_factory.mktemp("hd"), CONFIG) as d:
        yield d


@pytest.fixture
def idle(daemon: DaemonProcess) -> DaemonProcess:
    """The shared daemon, idle and homed (a test before may have left it faulted or stopped)."""
    with Conn(daemon.socket) as conn:
        now = conn.request({"request": "status"})
        if now["state"] != "idle" or not now["reference_valid"]:
            reply = conn.request({"request": "reset"})
            assert (reply["ok"], reply.get("state")) == (True, "idle"), reply
    return daemon


def status(d: DaemonProcess) -> dict[str, Any]:
    with Conn(d.socket) as conn:
        reply = conn.request({"request": "status"})
    assert reply["ok"], reply
    return reply


# --- status ---------------------------------------------------------------------------------


def test_status_of_a_ready_daemon(idle: DaemonProcess) -> None:
    code, s = cli_json("status", socket_path=idle.socket)
    assert code == 0
    assert (s["ok"], s["state"], s["reference_valid"], s["fault"], s["busy"]) == (
        True, "idle", True, None, None,
    )  # fmt: skip
    assert s["socket"] == str(idle.socket)
    assert s["db"] == str(idle.db)
    assert s["pid"] == idle.proc.pid
    assert s["uptime_s"] > 0.0
    assert s["feedback"]["ok"]
    assert s["feedback"]["readings"] > 0
    assert s["joints"]["age_s"] < 2.0  # the heartbeat reads every 20 ms
    assert set(s["joints"]) == {"pan_deg", "tilt_deg", "prismatic_m", "age_s"}
    assert set(s["counts"]["outcomes"]) >= {"picked", "unreachable", "fault", "stopped"}
    assert "bad_request" in s["socket_errors"]
    assert s["watchdog"]["enabled"] is False  # no WATCHDOG_USEC: not under a systemd watchdog

    text = cli("status", socket_path=idle.socket)
    assert text.returncode == 0
    assert "idle (reference valid)" in text.stdout
    assert str(idle.db) in text.stdout


def test_control_socket_is_a_socket_of_mode_0660(daemon: DaemonProcess) -> None:
    mode = os.stat(daemon.socket).st_mode
    assert stat.S_ISSOCK(mode)
    assert stat.S_IMODE(mode) == 0o660


# --- picks ----------------------------------------------------------------------------------


def test_pick_at_a_reachable_target_shows_its_phases_and_is_logged(idle: DaemonProcess) -> None:
    before = status(idle)["counts"]["attempts"]
    done = cli("pick", *at_args(REACHABLE), socket_path=idle.socket)
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    # One line per event, as it happened: each phase starts, then ends, in the cycle's order.
    starts = [next(i for i, ln in enumerate(lines) if ln.endswith(f"{p} ...")) for p in PHASES[2:]]
    assert starts == sorted(starts)
    assert any("approach done in" in ln for ln in lines)
    summary = next(ln for ln in lines if ln.startswith("pick "))
    pick_id = summary.split()[1].rstrip(":")

    record = logged(idle.db, pick_id)
    assert record.target_base_m == pytest.approx(REACHABLE)
    assert record.outcome in ("picked", "no_seal", "slipped")  # no apple need be there
    assert set(record.phases_s) == {"approach", "detach", "return", "release"}
    assert record.approach_error_m is not None
    assert record.approach_error_m < 0.02
    assert record.joints_final is not None
    assert record.trace is not None
    assert len(record.trace.t_s) > 10
    # The daemon on the simulated robot logs where the tube truly came to rest, too.
    assert record.true_error is not None
    assert record.true_error.total_m < 0.02
    assert f"{record.outcome}" in summary
    after = status(idle)
    assert after["counts"]["attempts"] == before + 1
    assert after["last_record"]["pick_id"] == pick_id


def test_pick_without_target_picks_what_the_camera_sees(idle: DaemonProcess) -> None:
    code, reply = cli_json("pick", socket_path=idle.socket)
    assert code == 0, reply
    records = reply["records"]
    assert records, reply  # the scene has apples in reach of the camera and the arm
    for r in records:
        assert r["target_camera_m"] is not None
        assert r["detection_score"] > 0.0
        assert {"detect", "plan", "approach"} <= set(r["phases_s"])
    for r in records:
        row = logged(idle.db, r["pick_id"])
        # The survey's time is charged to the picks it served, in the log too.
        assert row.phases_s["detect"] == pytest.approx(r["phases_s"]["detect"])
        assert row.target_camera_m == pytest.approx(r["target_camera_m"])


def test_unreachable_target_is_refused_with_exit_3_and_nothing_moves(idle: DaemonProcess) -> None:
    before = status(idle)
    with Conn(idle.socket) as watcher:
        assert watcher.request({"request": "watch"})["ok"]
        done = cli("pick", *at_args(OUT_OF_REACH), socket_path=idle.socket)
        events = watcher.until(lambda m: m.get("event") == "record")
    assert done.returncode == 3
    assert "unreachable" in done.stderr
    assert "pan" in done.stderr
    assert "0.6985" in done.stderr
    assert events[-1]["outcome"] == "unreachable"
    assert [e for e in events if e["event"] in ("phase", "state")] == []  # no motion, no state

    after = status(idle)
    assert after["state"] == "idle"
    # Pan and tilt from the step counter: not one count moved. The carriage from its
    # transducer, which reads with noise (BTL6 resolution 0.6 mm).
    revolute = ("pan_deg", "tilt_deg")
    assert [after["joints"][k] for k in revolute] == [before["joints"][k] for k in revolute]
    carriage = before["joints"]["prismatic_m"]
    assert after["joints"]["prismatic_m"] == pytest.approx(carriage, abs=2e-3)
    assert (
        after["counts"]["outcomes"]["unreachable"]
        == before["counts"]["outcomes"]["unreachable"] + 1
    )
    record = logged(idle.db, after["last_record"]["pick_id"])
    assert (record.outcome, record.phases_s, record.joints_final) == ("unreachable", {}, None)
    assert record.fault is not None
    assert "out of reach" in record.fault


# --- requests that fail ---------------------------------------------------------------------


def test_malformed_requests_get_errors_and_the_daemon_stays_up(daemon: DaemonProcess) -> None:
    before = status(daemon)["socket_errors"]
    bad: list[tuple[bytes, str]] = [
        (b"this is not json\n", "bad_request"),
        (b"[1, 2, 3]\n", "bad_request"),
        (b'{"request": "fly"}\n', "unknown_request"),
        (b'{"request": "pick", "at": [0.9, 0.0]}\n', "bad_request"),
        (b'{"request": "pick", "at": [0.9, 0.0, 0.0], "speed": 9}\n', "bad_request"),
        (b'{"request": "status", "pad": "' + b"x" * 5000 + b'"}\n', "too_large"),
        (b"\xff\xfe\x00garbage\n", "bad_request"),
    ]
    with Conn(daemon.socket) as conn:
        for line, code in bad:
            conn.send(line)
            reply = conn.reply()
            assert (reply["ok"], reply["error"]["code"]) == (False, code), line[:40]
        # The same connection still works, and nothing moved (status is built at most once a
        # control period: wait one out, so this one is built after the errors).
        time.sleep(0.05)
        reply = conn.request({"request": "status", "id": 7})
    assert (reply["ok"], reply["id"]) == (True, 7)
    assert reply["busy"] is None
    after = reply["socket_errors"]
    assert after["bad_request"] == before["bad_request"] + 5
    assert after["unknown_request"] == before["unknown_request"] + 1
    assert after["too_large"] == before["too_large"] + 1
    assert daemon.proc.poll() is None


def test_second_motion_is_busy_and_estop_ends_the_first_with_exit_4(idle: DaemonProcess) -> None:
    pick = ("pick", *at_args(REACHABLE), "--json")
    with Conn(idle.socket) as watcher, Conn(idle.socket) as other:
        assert watcher.request({"request": "watch"})["ok"]
        # Two clients at once: one pick runs, the other is refused busy (exit 2).
        with (
            running_cli(*pick, socket_path=idle.socket) as a,
            running_cli(*pick, socket_path=idle.socket) as b,
        ):
            watcher.until(state_is("approaching"))
            for request in ({"request": "pick", "at": list(REACHABLE)}, {"request": "home"}):
                reply = other.request(request)
                assert (reply["ok"], reply["error"]["code"]) == (False, "busy"), reply
            assert other.request({"request": "status"})["busy"] == "pick"
            first_out = first_exit([a, b])  # the refused one, while the other still picks
            # The e-stop is not queued behind the running pick.
            estop = other.request({"request": "estop", "reason": "person near the tree"})
            done = [(p.communicate(timeout=CLI_TIMEOUT_S)[0], p.returncode) for p in (a, b)]
        replies = {code: json.loads(out) for out, code in done}
        events = watcher.until(lambda m: m.get("event") == "record")
    assert (estop["ok"], estop["state"], estop["was_moving"]) == (True, "faulted", True)
    assert estop["fault"] == "estop: person near the tree"
    assert sorted(replies) == [2, 4], replies
    assert first_out.returncode == 2
    assert replies[2]["error"]["code"] == "busy"
    assert replies[4]["error"] == {
        "code": "fault",
        "message": "estop: person near the tree",
        "fault_kind": "estop",
    }
    assert events[-1]["outcome"] == "fault"
    assert any(state_is("faulted")(e) for e in events)
    # Faulted: motions are refused until reset (exit 4), status still answers.
    refused = cli("pick", *at_args(REACHABLE), socket_path=idle.socket)
    assert refused.returncode == 4
    assert "not_ready" in refused.stderr
    assert "estop: person near the tree" in refused.stderr
    code, reset = cli_json("reset", socket_path=idle.socket)
    assert (code, reset.get("state"), reset.get("reference_valid")) == (0, "idle", True), reset
    last = logged(idle.db, events[-1]["pick_id"])
    assert (last.outcome, last.fault_kind) == ("fault", "estop")


def test_stop_ends_a_pick_stopped_and_home_goes_on(idle: DaemonProcess) -> None:
    with Conn(idle.socket) as watcher, Conn(idle.socket) as other:
        assert watcher.request({"request": "watch"})["ok"]
        with running_cli("pick", *at_args(REACHABLE), socket_path=idle.socket) as pick:
            watcher.until(state_is("approaching"))
            stop = other.request({"request": "stop"})
            out, err = pick.communicate(timeout=CLI_TIMEOUT_S)
    assert (stop["ok"], stop["state"], stop["was_moving"]) == (True, "stopped", True)
    assert pick.returncode == 4
    assert "stopped: stop: operator stop" in err
    assert "record" in out
    assert ": stopped" in out  # the record event, as it happened
    assert status(idle)["state"] == "stopped"
    assert cli("pick", *at_args(REACHABLE), socket_path=idle.socket).returncode == 4
    home = cli("home", socket_path=idle.socket)
    assert home.returncode == 0
    assert "state idle" in home.stdout
    # Nothing moving: stop is a no-op.
    again = cli("stop", socket_path=idle.socket)
    assert again.returncode == 0
    assert "nothing was moving; state idle" in again.stdout


def test_estop_when_idle_faults_and_reset_recovers(idle: DaemonProcess) -> None:
    code, reply = cli_json("estop", socket_path=idle.socket)
    assert (code, reply["state"], reply["was_moving"]) == (0, "faulted", False)
    assert reply["fault"] == "estop: operator e-stop"
    assert status(idle)["fault"] == "estop: operator e-stop"
    code, reply = cli_json("reset", socket_path=idle.socket)
    assert (code, reply.get("state"), reply.get("reference_valid")) == (0, "idle", True), reply


def test_home_declare_leaves_faulted_and_plain_home_does_not(idle: DaemonProcess) -> None:
    cli_json("estop", socket_path=idle.socket)
    refused = cli("home", socket_path=idle.socket)
    assert refused.returncode == 4
    assert "faulted (estop: operator e-stop): reset first" in refused.stderr
    code, reply = cli_json("home", "--declare", socket_path=idle.socket)
    assert (code, reply.get("state"), reply.get("reference_valid")) == (0, "idle", True), reply
    assert reply["reference_lost"] is None
    assert status(idle)["fault"] is None


# --- no daemon, bad usage -------------------------------------------------------------------


def test_no_daemon_is_exit_5_naming_the_socket(tmp_path: Path) -> None:
    missing = tmp_path / "none.sock"
    done = cli("status", socket_path=missing)
    assert done.returncode == 5
    assert str(missing) in done.stderr
    assert "no control socket" in done.stderr

    dead = tmp_path / "dead.sock"  # a socket file nobody listens on (a killed daemon's)
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    sock.bind(str(dead))
    sock.close()
    code, reply = cli_json("pick", *at_args(REACHABLE), socket_path=dead)
    assert code == 5
    assert reply["error"]["code"] == "no_daemon"
    assert str(dead) in reply["error"]["message"]


def test_bad_usage_is_exit_2(tmp_path: Path) -> None:
    sock = tmp_path / "none.sock"
    assert cli("pick", "--at", "0.9", "0.1", socket_path=sock).returncode == 2
    far = cli("pick", "--at", "11", "0", "0", socket_path=sock)  # beyond the protocol's +-10 m
    assert far.returncode == 2
    assert "at" in far.stderr


def test_the_log_is_one_json_object_per_line(daemon: DaemonProcess) -> None:
    lines = daemon.log_path.read_text().splitlines()
    assert lines
    assert all(ln.startswith(("<6>", "<4>", "<3>")) for ln in lines)
    records = daemon.log()
    assert len(records) == len(lines)
    ready = next(r for r in records if r["event"] == "ready")
    assert ready["level"] == "info"
    assert ready["logger"] == "harvestd.daemon"


def test_the_session_row_follows_the_attempts(idle: DaemonProcess) -> None:
    # A pick of its own: the tests of this module share a daemon per process, and those that
    # pick may have run in another.
    done = cli("pick", *at_args(REACHABLE), socket_path=idle.socket)
    assert done.returncode == 0, done.stderr
    attempts = status(idle)["counts"]["attempts"]
    assert attempts > 0
    wait_committed(idle.db, attempts)  # the log writes on a thread of its own
