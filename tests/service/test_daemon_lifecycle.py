"""``harvestd run`` as systemd sees it, each test with a daemon of its own: ``READY=1``,
``STATUS=`` and ``STOPPING=1`` on a fake ``NOTIFY_SOCKET``; ``WATCHDOG=1`` only while the
feedback flows (a ``link-loss`` of the counter board, scheduled in the sim's config, really
stalls it); SIGTERM in the middle of an approach; ``kill -9`` (its perception workers go with
it) and a new daemon after it."""

from __future__ import annotations

import itertools
import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from harvestd.picklog import PickLog

from .test_daemon import (
    CONFIG,
    REACHABLE,
    START_TIMEOUT_S,
    Conn,
    DaemonProcess,
    cli,
    cli_json,
    state_is,
)

# Paced by the wall clock: run after the others, among themselves (`make pytest`).
pytestmark = pytest.mark.wallclock

# Fixed 2 s trajectories: an approach long enough to be interrupted in its middle.
SLOW = CONFIG.replace("duration_s: 1.5", "duration_s: 2.0")
# The counter board's link is lost from 6 s to 8.5 s after the robot came up.
STALL_START_S, STALL_S = 6.0, 2.5
STALLED = CONFIG.replace(
    "  scene: {apples: 3}\n",
    "  scene: {apples: 3}\n  faults:\n"
    f"    - {{name: link-loss, board: counter, start_s: {STALL_START_S}, "
    f"duration_s: {STALL_S}}}\n",
)
WATCHDOG_USEC = 200_000  # pings every 0.1 s (daemon.watchdog_ping_fraction 0.5)
# The most READY may come after the robot came up (homing, its home frames): 2.5 s seen with
# another daemon's test beside it on 2 cores.
READY_LAG_S = 5.0


@pytest.fixture
def systemd(tmp_path: Path) -> Iterator[socket.socket]:
    """What systemd listens on: a datagram socket; the test reads what the daemon sent."""
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(tmp_path / "n.sock"))
    yield sock
    sock.close()


def receive(sock: socket.socket, timeout_s: float) -> str | None:
    """One datagram, or None after ``timeout_s``."""
    sock.settimeout(timeout_s)
    try:
        return sock.recv(4096).decode()
    except TimeoutError:
        return None


def wait_ready(sock: socket.socket, d: DaemonProcess) -> str:
    deadline = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < deadline:
        message = receive(sock, 0.5)
        if message is not None and message.startswith("READY=1"):
            return message
        if d.proc.poll() is not None:
            pytest.fail(f"daemon exited {d.proc.returncode}:\n{d.log_tail()}")
    pytest.fail(f"no READY=1 after {START_TIMEOUT_S} s:\n{d.log_tail()}")


def test_sigterm_in_the_middle_of_an_approach_stops_safely_and_exits_0(
    tmp_path: Path, systemd: socket.socket
) -> None:
    d = DaemonProcess(tmp_path, SLOW, env={"NOTIFY_SOCKET": systemd.getsockname()})
    try:
        ready = wait_ready(systemd, d)
        with Conn(d.socket) as conn:
            conn.send({"request": "pick", "at": list(REACHABLE), "id": 1})
            conn.until(state_is("approaching"))
            d.proc.terminate()  # SIGTERM
            rest = conn.until(lambda m: "event" not in m)
        code = d.wait_exit()
        notes = []
        while (message := receive(systemd, 0.2)) is not None:
            notes.append(message)
    finally:
        d.close()
    assert ready.startswith("READY=1\nSTATUS=idle")
    assert rest[-1] == {
        "ok": False,
        "id": 1,
        "error": {"code": "stopped", "message": "stop: SIGTERM", "fault_kind": "stop"},
    }
    assert [m["outcome"] for m in rest if m.get("event") == "record"] == ["stopped"]
    assert code == 0
    assert any(n.startswith("STATUS=approaching (pick ") for n in notes)
    assert any(n.startswith("STOPPING=1") for n in notes)

    # What the daemon reports of its shutdown, in order; the counter shows the servos still.
    log = d.log()
    events = [r["event"] for r in log]
    order = ["signal received; stopping", "stopping the work", "safe state", "servos stopped"]
    assert [events.index(e) for e in order] == sorted(events.index(e) for e in order)
    assert events[-1] == "stopped"
    assert "servos still moving" not in events
    safe = next(r for r in log if r["event"] == "safe state")
    assert (safe["servos"], safe["carriage"], safe["vacuum"]) == ("stopped", "holding", "off")

    with PickLog(d.db, readonly=True) as picklog:
        (record,) = picklog.picks()
        (session,) = picklog.sessions()
    assert (record.outcome, record.fault_kind) == ("stopped", "stop")
    assert "approach" in record.phases_s
    assert "detach" not in record.phases_s
    assert session.ended_wall_time is not None
    assert session.picks_attempted == 1
    assert not d.socket.exists()


def test_watchdog_pings_only_while_the_feedback_flows(
    tmp_path: Path, systemd: socket.socket
) -> None:
    env = {"NOTIFY_SOCKET": systemd.getsockname(), "WATCHDOG_USEC": str(WATCHDOG_USEC)}
    d = DaemonProcess(tmp_path, STALLED, env=env)
    pings: list[float] = []
    stalled_status = None
    try:
        wait_ready(systemd, d)
        t_ready = time.monotonic()
        deadline = t_ready + STALL_START_S + STALL_S + 30.0
        while time.monotonic() < deadline:
            message = receive(systemd, 0.1)
            now = time.monotonic()
            if message == "WATCHDOG=1":
                pings.append(now)
            # Since READY, a little less than since the robot came up: homing (its marker
            # frames among them) comes between.
            stall_began = pings and pings[-1] - t_ready > STALL_START_S - READY_LAG_S
            if stalled_status is None and stall_began and now - pings[-1] > 0.8:
                with Conn(d.socket) as conn:  # in the middle of the stall
                    stalled_status = conn.request({"request": "status"})
            gaps = [b - a for a, b in itertools.pairwise(pings)]
            long_gap = next(
                (
                    i
                    for i, g in enumerate(gaps)
                    if g > 1.5 and pings[i] - t_ready > STALL_START_S - READY_LAG_S
                ),
                None,
            )
            if long_gap is not None and len(pings) - (long_gap + 1) >= 5:
                break
        else:
            pytest.fail(f"no stall and recovery in the pings {pings}:\n{d.log_tail()}")
        with Conn(d.socket) as conn:
            recovered = conn.request({"request": "status"})
            reset = conn.request({"request": "reset"})  # the cause has cleared
            # Counts may have been missed while the counter was cut off: nothing moves until
            # the operator declares the home pose.
            pick = conn.request({"request": "pick", "at": list(REACHABLE)})
            declared = conn.request({"request": "home", "declare": True})
    finally:
        d.close()
    assert long_gap >= 5  # pings flowed before the stall
    assert stalled_status is not None
    assert stalled_status["feedback"]["ok"] is False
    # The read gives up within the feedback bound, or the link says it is lost.
    assert stalled_status["feedback"]["error"] is not None
    # The control socket still answers; the supervisor faulted the session on the lost link.
    assert stalled_status["state"] == "faulted"
    assert stalled_status["fault_kind"] in ("stale_feedback", "counter_lost"), stalled_status
    fault = stalled_status["fault"]
    assert recovered["feedback"]["ok"] is True
    assert recovered["watchdog"]["missed"] > 0
    assert (reset["ok"], reset.get("state"), reset.get("reference_valid")) == (
        True,
        "unhomed",
        False,
    ), reset
    assert reset["reference_lost"] == fault
    assert (pick["ok"], pick["error"]["code"]) == (False, "not_ready")
    assert "home with declare" in pick["error"]["message"]
    assert (declared["ok"], declared["state"], declared["reference_valid"]) == (True, "idle", True)
    assert declared["reference_lost"] is None
    events = [r["event"] for r in d.log()]
    for event in (
        "feedback lost",
        "control loop made no progress; withholding watchdog pings",
        "feedback back",
        "control loop progressing again; watchdog pings resume",
    ):
        assert event in events


def _stat(pid: int) -> tuple[str, int] | None:
    """(state, parent pid) of a process, or None once it is gone."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = stat.rsplit(")", 1)[1].split()
    return fields[0], int(fields[1])


def descendants(root: int) -> list[int]:
    """Every live process below ``root`` (children, their children, ...)."""
    parents: dict[int, int] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit() and (stat := _stat(int(entry.name))) is not None:
            parents[int(entry.name)] = stat[1]
    found, frontier = [], [root]
    while frontier:
        below = [pid for pid, ppid in parents.items() if ppid in frontier]
        found += below
        frontier = below
    return found


def wait_gone(pids: list[int], timeout_s: float = 10.0) -> list[int]:
    """The processes of ``pids`` still running (not exited, not zombies) after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while True:
        alive = [p for p in pids if (stat := _stat(p)) is not None and stat[0] != "Z"]
        if not alive or time.monotonic() > deadline:
            return alive
        time.sleep(0.05)


def test_kill_9_loses_no_logged_pick_and_a_new_daemon_takes_over(tmp_path: Path) -> None:
    d = DaemonProcess(tmp_path, CONFIG)
    try:
        d.wait_listening()
        with Conn(d.socket) as conn:
            done = conn.request({"request": "pick", "at": list(REACHABLE)})
            assert done["ok"], done  # replied only once committed: no wait for the row
            conn.send({"request": "pick", "at": list(REACHABLE)})
            conn.until(state_is("approaching"))
            helpers = descendants(d.proc.pid)  # the forkserver and the perception workers
            d.proc.kill()  # SIGKILL, in the middle of the next approach
            assert d.wait_exit() == -9
        left = wait_gone(helpers)
    finally:
        d.close()
    assert len(helpers) >= 2, helpers
    assert left == [], f"outlived the daemon: {left}"
    (first,) = done["records"]
    with PickLog(d.db, readonly=True) as picklog:
        (logged,) = picklog.picks()  # the killed attempt never reached its end: no row
        (killed,) = picklog.sessions()
    assert (logged.pick_id, logged.outcome) == (first["pick_id"], first["outcome"])
    assert logged.phases_s == pytest.approx(first["phases_s"])
    assert killed.picks_attempted == 1
    assert killed.ended_wall_time is None

    # The dead daemon's socket is still there, and nobody listens on it.
    assert d.socket.exists()
    refused = cli("status", socket_path=d.socket)
    assert refused.returncode == 5
    assert "nobody listening" in refused.stderr

    again = DaemonProcess(tmp_path, CONFIG)  # the same socket and log
    try:
        again.wait_listening()
        code, status = cli_json("status", socket_path=again.socket)
    finally:
        again.close()
    assert (code, status["state"], status["counts"]["attempts"]) == (0, "idle", 0)
    with PickLog(d.db, readonly=True) as picklog:
        sessions = picklog.sessions()
        assert len(picklog.picks()) == 1
    assert [s.session_id for s in sessions] == [killed.session_id, status["session_id"]]


def test_start_up_failures_exit_2_for_the_socket_path_and_4_for_the_robot(tmp_path: Path) -> None:
    taken = tmp_path / "taken"
    taken.mkdir()
    (taken / "h.sock").write_text("not a socket")  # the daemon must not touch it
    d = DaemonProcess(taken, CONFIG)
    try:
        assert d.wait_exit() == 2
    finally:
        d.close()
    assert (taken / "h.sock").read_text() == "not a socket"
    assert any(r["event"] == "cannot start" and "not a socket" in r["error"] for r in d.log())

    # A socket path too long for AF_UNIX: refused before anything is opened, in one line.
    long = tmp_path / "long"
    long.mkdir()
    d = DaemonProcess(long, CONFIG, socket=long / ("x" * 120 + ".sock"))
    try:
        assert d.wait_exit() == 2
    finally:
        d.close()
    assert "Traceback" not in d.log_path.read_text()
    (refused,) = [r for r in d.log() if r["level"] == "error"]
    assert refused["event"] == "cannot start"
    assert refused["error"].startswith(f"{d.socket}: cannot listen: path of ")
    assert [r["event"] for r in d.log()] == ["starting", "cannot start"]
    assert sorted(p.name for p in long.iterdir()) == ["daemon.log", "harvestd.yaml"]  # no db

    # The counter board never answers: the bring-up fails, nothing listens, exit 4.
    dead = tmp_path / "dead"
    dead.mkdir()
    scene = "  scene: {apples: 3}\n"
    lost = CONFIG.replace(scene, scene + "  faults: [{name: link-loss}]\n")
    d = DaemonProcess(dead, lost)
    try:
        assert d.wait_exit() == 4
    finally:
        d.close()
    failure = next(r for r in d.log() if r["event"] == "cannot bring the robot up")
    assert "LinkLost" in failure["error"]
    assert not d.socket.exists()
    events = [r["event"] for r in d.log()]
    assert "ready" not in events


@pytest.mark.parametrize("after_s", [0.3, 1.0, 2.0])
def test_sigterm_at_any_moment_of_bring_up_exits_0_with_nothing_pending(
    tmp_path: Path, after_s: float
) -> None:
    """Importing, reading the configuration, starting the worker, homing: whenever SIGTERM
    comes, the daemon exits 0 and leaves no task pending."""
    d = DaemonProcess(tmp_path, CONFIG)
    try:
        time.sleep(after_s)
        d.proc.terminate()
        code = d.wait_exit()
        tail = d.log_tail()
    finally:
        d.close()
    assert code == 0, tail
    assert "was destroyed but it is pending" not in tail
    assert "Traceback" not in tail


# SIGTERM delivered while Python runs a weakref's callback, as it can land in the import lock's
# during ``harvestd run``'s imports; "went on" is printed only if the daemon would have started.
SIGTERM_IN_A_CALLBACK = """
import os, signal, sys, weakref
from harvestd.cli import _stop_cleanly_until_the_loop_runs
_stop_cleanly_until_the_loop_runs(["run"])
class Module: pass
held = Module()
watch = weakref.ref(held, lambda ref: os.kill(os.getpid(), signal.SIGTERM))
del held
print("went on", flush=True)
sys.exit(3)
"""


def test_sigterm_that_lands_in_a_callback_still_stops_before_start() -> None:
    """A SIGTERM before the daemon's loop runs exits 0 wherever it lands: not an exception that
    a callback swallows and the bring-up outlives."""
    done = subprocess.run(
        [sys.executable, "-c", SIGTERM_IN_A_CALLBACK],
        capture_output=True,
        text=True,
        timeout=30,
        check=False,
    )
    assert (done.returncode, done.stdout) == (0, ""), done.stderr
    assert "Exception ignored" not in done.stderr


KILL_RUNS = int(os.environ.get("HARVESTD_KILL_RUNS", "5"))  # 50 for the full campaign


def test_kill_9_the_instant_a_pick_is_replied_loses_no_replied_pick(tmp_path: Path) -> None:
    """The reply to a pick goes out only after its row is committed: killed the moment the reply
    is read, the daemon has logged every pick it replied to (``HARVESTD_KILL_RUNS`` lives)."""
    replied: list[str] = []
    for run in range(KILL_RUNS):
        home = tmp_path / f"run{run}"
        home.mkdir()
        d = DaemonProcess(home, CONFIG, socket=tmp_path / f"s{run}.sock")
        try:
            d.wait_listening()
            with Conn(d.socket) as conn:
                reply = conn.request({"request": "pick", "at": list(REACHABLE)})
                d.proc.kill()  # the instant the reply is read
            assert reply["ok"], reply
            replied.append(reply["records"][-1]["pick_id"])
            d.wait_exit()
        finally:
            d.close()
        with PickLog(d.db, readonly=True) as picklog:
            assert replied[-1] in {r.pick_id for r in picklog.picks()}, f"run {run}"


def test_a_second_daemon_on_the_same_pick_log_is_refused_with_exit_2(tmp_path: Path) -> None:
    first = DaemonProcess(tmp_path, CONFIG)
    try:
        first.wait_listening()
        second_home = tmp_path / "second"
        second_home.mkdir()
        again = DaemonProcess(second_home, CONFIG, socket=tmp_path / "again.sock", db=first.db)
        try:
            code = again.wait_exit()
            events = [r["event"] for r in again.log()]
            refusal = next(r for r in again.log() if r["event"] == "cannot start")
        finally:
            again.close()
    finally:
        first.close()
    assert code == 2
    assert "another harvestd writes to this pick log" in refusal["error"]
    assert "ready" not in events
