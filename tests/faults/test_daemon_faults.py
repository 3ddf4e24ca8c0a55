"""A device fault through the daemon (``harvestd run`` on the simulated robot, wall clock): the
camera delivers no frames. A pick ends faulted with ``device_timeout`` (exit 4); ``status``
still answers with that kind; the pick log has the record; ``reset`` clears the state but does
not hide the cause: the next pick faults with it again. Judged by fault kinds, not text."""

from __future__ import annotations

import time
from collections.abc import Iterator

import pytest

from harvestd.errors import FaultKind
from harvestd.picklog import PickLog
from tests.service.test_daemon import CONFIG, DaemonProcess, cli_json, status

# Paced by the wall clock: run after the others, among themselves (`make pytest`).
pytestmark = pytest.mark.wallclock

DEVICE_TIMEOUT = str(FaultKind.DEVICE_TIMEOUT)
DEAD_CAMERA = CONFIG + "  faults: [{name: camera-timeout}]\ncamera: {capture_timeout_s: 0.5}\n"


@pytest.fixture
def dead_camera_daemon(tmp_path_factory: pytest.TempPathFactory) -> Iterator[DaemonProcess]:
    with DaemonProcess(tmp_path_factory.mktemp("hd-fault"), DEAD_CAMERA) as d:
        yield d


def test_a_dead_camera_faults_the_pick_and_the_daemon_answers(
    dead_camera_daemon: DaemonProcess,
) -> None:
    d = dead_camera_daemon
    assert status(d)["state"] == "idle"
    code, reply = cli_json("pick", socket_path=d.socket)
    assert code == 4, reply
    assert reply["error"]["code"] == "fault"
    assert reply["error"].get("fault_kind") == DEVICE_TIMEOUT, reply
    now = status(d)
    assert now["state"] == "faulted"
    assert now["fault_kind"] == DEVICE_TIMEOUT, now
    # Faulted: a pick is refused until reset, and the fault still holds the session.
    code, refused = cli_json("pick", "--at", "0.9", "0.05", "0.05", socket_path=d.socket)
    assert code == 4, refused
    assert refused["error"]["code"] == "not_ready", refused
    assert status(d)["fault_kind"] == DEVICE_TIMEOUT
    code, reset = cli_json("reset", socket_path=d.socket)
    assert (code, reset.get("state")) == (0, "idle"), reset
    # The camera is still dead: the next pick faults with it again.
    code, again = cli_json("pick", socket_path=d.socket)
    assert code == 4, again
    assert again["error"].get("fault_kind") == DEVICE_TIMEOUT, again
    assert d.proc.poll() is None
    # The pick log has both, each of that kind.
    faults = _logged_faults(d)
    assert faults == [DEVICE_TIMEOUT, DEVICE_TIMEOUT], faults


def _logged_faults(d: DaemonProcess, timeout_s: float = 30.0) -> list[str | None]:
    """The kinds of the fault records in the daemon's pick log, once both are committed (the
    log writes on a thread of its own)."""
    deadline = time.monotonic() + timeout_s
    while True:
        with PickLog(d.db, readonly=True) as picklog:
            faults = [r.fault_kind for r in picklog.picks() if r.outcome == "fault"]
        if len(faults) >= 2 or time.monotonic() > deadline:
            return faults
        time.sleep(0.05)
