"""The daemon's clients as a newcomer runs them: started and waited for with ``status --wait``,
the socket from ``$HARVESTD_SOCKET``, the pan/tilt reference in ``status``, ``pick`` of what the
camera sees, a pipe closed early, and every field of their JSON in docs/cli.md. One daemon (the
simulated robot, wall clock) serves the module."""

from __future__ import annotations

import json
import math
import os
import subprocess
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from harvestd.cli import EXIT_PIPE_CLOSED
from tests.cli.json_docs import PICK_RECORD, emitted, undocumented
from tests.service.test_daemon import (
    CLI_TIMEOUT_S,
    CONFIG,
    HARVESTD,
    OUT_OF_REACH,
    REACHABLE,
    DaemonProcess,
    at_args,
)

# Paced by the wall clock: run after the others, among themselves (`make pytest`).
pytestmark = pytest.mark.wallclock

# Seed 6, three apples: two in reach, one past the pan limit.
SCENE = CONFIG + "  seed: 6\n"


def client(
    *args: str, socket: Path | str | None = None, env_socket: Path | str | None = None
) -> subprocess.CompletedProcess[str]:
    """A client command, with the socket from ``$HARVESTD_SOCKET`` and/or ``--socket``."""
    env = {k: v for k, v in os.environ.items() if k != "HARVESTD_SOCKET"}
    if env_socket is not None:
        env["HARVESTD_SOCKET"] = str(env_socket)
    extra = ["--socket", str(socket)] if socket is not None else []
    return subprocess.run(
        [*HARVESTD, *args, *extra],
        capture_output=True,
        text=True,
        timeout=CLI_TIMEOUT_S + 60,
        stdin=subprocess.DEVNULL,
        env=env,
        check=False,
    )


def as_json(done: subprocess.CompletedProcess[str]) -> dict[str, Any]:
    reply: dict[str, Any] = json.loads(done.stdout)
    return reply


@dataclass
class Started:
    daemon: DaemonProcess
    waited: subprocess.CompletedProcess[str]  # ``status --wait`` run as the daemon started
    waited_s: float


@pytest.fixture(scope="module")
def started(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Started]:
    d = DaemonProcess(tmp_path_factory.mktemp("hd"), SCENE)
    try:
        t0 = time.monotonic()
        waited = client("status", "--wait", "90", "--json", env_socket=d.socket)
        yield Started(d, waited, time.monotonic() - t0)
    finally:
        d.close()


@pytest.fixture
def daemon(started: Started) -> DaemonProcess:
    """The daemon, idle with its reference valid (a test before may have faulted it)."""
    d = started.daemon
    status = as_json(client("status", "--json", socket=d.socket))
    if status["state"] != "idle" or not status["reference_valid"]:
        assert client("reset", socket=d.socket).returncode == 0
    return d


def test_status_wait_returns_once_the_daemon_answers(started: Started) -> None:
    assert started.waited.returncode == 0, started.waited.stderr
    status = as_json(started.waited)
    assert (status["ok"], status["state"], status["reference_valid"]) == (True, "idle", True)
    assert status["socket"] == str(started.daemon.socket)  # found through $HARVESTD_SOCKET


def test_status_wait_gives_up_after_its_time_with_exit_5(tmp_path: Path) -> None:
    nowhere = tmp_path / "none.sock"
    t0 = time.monotonic()
    done = client("status", "--wait", "1", socket=nowhere)
    assert done.returncode == 5
    assert time.monotonic() - t0 >= 1.0
    assert (
        done.stderr
        == f"harvestd status: no_daemon: {nowhere}: no control socket (is harvestd running?)\n"
    )


def test_the_socket_option_wins_over_the_environment(daemon: DaemonProcess, tmp_path: Path) -> None:
    elsewhere = tmp_path / "elsewhere.sock"
    assert client("status", env_socket=daemon.socket).returncode == 0
    assert client("status", socket=daemon.socket, env_socket=elsewhere).returncode == 0
    lost = client("status", env_socket=elsewhere)
    assert lost.returncode == 5
    assert str(elsewhere) in lost.stderr


def test_faulted_with_the_reference_valid_says_so(daemon: DaemonProcess) -> None:
    """An e-stop costs no counts: the reference stays valid while faulted, wherever the arm."""
    assert client("estop", "--reason", "test", socket=daemon.socket).returncode == 0
    status = as_json(client("status", "--json", socket=daemon.socket))
    assert (status["state"], status["reference_valid"], status["reference_lost"]) == (
        "faulted",
        True,
        None,
    )
    text = client("status", socket=daemon.socket).stdout
    assert "state          faulted (reference valid)" in text
    assert "homed" not in text
    reset = client("reset", socket=daemon.socket)
    assert reset.returncode == 0, reset.stderr
    assert reset.stdout.splitlines()[-1] == "state idle, reference valid"


def test_pick_of_what_it_sees_lists_the_apples_it_left_out(daemon: DaemonProcess) -> None:
    done = client("pick", socket=daemon.socket)
    assert done.returncode == 0, done.stderr
    assert done.stderr == ""
    lines = done.stdout.splitlines()
    picks = [line for line in lines if line.startswith("pick ")]
    assert len(picks) == 2
    left = lines.index("1 apple(s) in view left out:")
    assert lines[left + 1].startswith("  pan needs ")
    assert lines[-1] == "state idle"
    # What is left in view is out of reach: exit 3, one line naming the joint.
    again = client("pick", socket=daemon.socket)
    assert again.returncode == 3
    assert again.stderr.count("\n") == 1
    assert "pan needs " in again.stderr


def test_status_json_into_a_closed_pipe_ends_quietly(daemon: DaemonProcess) -> None:
    proc = subprocess.Popen(
        [*HARVESTD, "status", "--json", "--socket", str(daemon.socket)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    assert proc.stdout is not None
    proc.stdout.close()  # as ``| head`` that has gone: nobody reads
    _, err = proc.communicate(timeout=CLI_TIMEOUT_S)
    assert (proc.returncode, err) == (EXIT_PIPE_CLOSED, b"")


def test_measure_prints_the_mouth_by_the_marker_and_is_refused_when_not_idle(
    daemon: DaemonProcess,
) -> None:
    s = daemon.socket
    done = client("measure", "--json", socket=s)
    assert done.returncode == 0, done.stderr
    m = as_json(done)
    assert m["seen"] >= 1
    marker, counters, true = m["by_marker_m"], m["by_counters_m"], m["true_m"]
    # The marker sees the true mouth (the camera's seeded extrinsics error aside); the
    # difference is the marker's against the counters'.
    assert math.dist(marker, true) < 0.012
    assert abs(m["difference_m"]["total"] - math.dist(marker, counters)) < 1e-9
    text = client("measure", socket=s)
    assert text.returncode == 0
    assert "by the marker" in text.stdout
    assert "true tube mouth" in text.stdout
    assert client("estop", socket=s).returncode == 0
    refused = client("measure", socket=s)
    assert refused.returncode == 4
    assert refused.stderr.startswith("harvestd measure: not_ready: ")
    assert len(refused.stderr.strip().splitlines()) == 1


def test_every_field_the_clients_print_is_documented(daemon: DaemonProcess) -> None:
    s = daemon.socket
    outputs = {
        "`harvestd measure --json`": [client("measure", "--json", socket=s)],
        "`harvestd status --json`": [client("status", "--json", socket=s)],
        "`harvestd pick --json`": [client("pick", *at_args(REACHABLE), "--json", socket=s)],
        "`harvestd home --json`, `harvestd reset --json`": [client("home", "--json", socket=s)],
        "`harvestd stop --json`": [client("stop", "--json", socket=s)],
        "`harvestd estop --json`": [client("estop", "--json", socket=s)],
    }
    refused = client("pick", *at_args(REACHABLE), "--json", socket=s)  # faulted: not ready
    outputs["`harvestd home --json`, `harvestd reset --json`"].append(
        client("reset", "--json", socket=s)
    )
    unreachable = client("pick", *at_args(OUT_OF_REACH), "--json", socket=s)
    outputs["An error of a client command"] = [refused, unreachable]
    outputs["`harvestd status --json`"].append(client("status", "--json", socket=s))
    assert refused.returncode == 4
    assert as_json(refused)["error"]["fault_kind"] == "estop"
    assert unreachable.returncode == 3
    nested = {"records[]": PICK_RECORD, "last_record": PICK_RECORD}
    for heading, runs in outputs.items():
        fields = set().union(*(emitted(as_json(run)) for run in runs))
        assert undocumented(fields, heading, nested) == [], heading
