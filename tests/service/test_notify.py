"""sd_notify datagrams on a fake NOTIFY_SOCKET, and the watchdog that pings only on progress."""

from __future__ import annotations

import asyncio
import os
import socket
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest
import structlog

from harvestd.notify import Notifier, Watchdog, watchdog_interval_s


@pytest.fixture
def systemd(tmp_path: Path) -> Iterator[socket.socket]:
    """What systemd listens on: a datagram socket; the test reads what the service sent."""
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(tmp_path / "notify.sock"))
    sock.setblocking(False)
    yield sock
    sock.close()


def received(sock: socket.socket) -> list[str]:
    out = []
    while True:
        try:
            out.append(sock.recv(4096).decode())
        except BlockingIOError:
            return out


def test_each_notification_is_one_datagram(systemd: socket.socket) -> None:
    notifier = Notifier({"NOTIFY_SOCKET": systemd.getsockname()})
    assert notifier.enabled
    assert notifier.ready("homed, idle")
    assert notifier.status("approaching\napple 3")  # one line, whatever the text
    assert notifier.watchdog()
    assert notifier.stopping("SIGTERM")
    notifier.close()
    assert received(systemd) == [
        "READY=1\nSTATUS=homed, idle",
        "STATUS=approaching apple 3",
        "WATCHDOG=1",
        "STOPPING=1\nSTATUS=SIGTERM",
    ]


def test_abstract_socket_names_are_supported() -> None:
    name = f"harvestd-test-{uuid.uuid4().hex}"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    try:
        sock.bind(b"\0" + name.encode())
        notifier = Notifier({"NOTIFY_SOCKET": "@" + name})
        assert notifier.ready()
        notifier.close()
        assert sock.recv(100) == b"READY=1"
    finally:
        sock.close()


def test_without_notify_socket_nothing_is_sent(tmp_path: Path) -> None:
    notifier = Notifier({})
    assert not notifier.enabled
    assert notifier.ready("x")
    assert notifier.watchdog()
    assert notifier._sock is None  # not even a socket was made
    assert notifier.failures == 0


def test_a_failed_send_is_logged_and_counted_not_raised(tmp_path: Path) -> None:
    notifier = Notifier({"NOTIFY_SOCKET": str(tmp_path / "nobody-listens.sock")})
    with structlog.testing.capture_logs() as logs:
        assert notifier.ready() is False
        assert notifier.watchdog() is False
    notifier.close()
    assert notifier.failures == 2
    assert [e["event"] for e in logs] == ["sd_notify failed", "sd_notify failed"]
    assert "No such file" in logs[0]["error"]


def test_watchdog_interval_from_the_environment() -> None:
    me = str(os.getpid())
    assert watchdog_interval_s({"WATCHDOG_USEC": "10000000"}) == pytest.approx(5.0)
    assert watchdog_interval_s({"WATCHDOG_USEC": "4000000", "WATCHDOG_PID": me}, 0.25) == 1.0
    assert watchdog_interval_s({"WATCHDOG_USEC": "4000000", "WATCHDOG_PID": "1"}) is None
    assert watchdog_interval_s({}) is None
    assert watchdog_interval_s({"WATCHDOG_USEC": "0"}) is None
    assert watchdog_interval_s({"WATCHDOG_USEC": "soon"}) is None


def test_watchdog_from_env_only_when_systemd_asks(systemd: socket.socket) -> None:
    env = {"NOTIFY_SOCKET": systemd.getsockname(), "WATCHDOG_USEC": "4000000"}
    notifier = Notifier(env)
    watchdog = Watchdog.from_env(notifier, lambda: True, fraction=0.25, env=env)
    assert watchdog is not None
    assert watchdog.interval_s == pytest.approx(1.0)
    assert Watchdog.from_env(notifier, lambda: True, env={"NOTIFY_SOCKET": "x"}) is None
    assert Watchdog.from_env(Notifier({}), lambda: True, env={"WATCHDOG_USEC": "1000"}) is None
    notifier.close()


async def test_watchdog_pings_only_while_the_loop_progresses(systemd: socket.socket) -> None:
    interval = 0.02
    notifier = Notifier({"NOTIFY_SOCKET": systemd.getsockname()})
    running = True  # whether the watched loop progresses
    try:
        async with Watchdog(notifier, interval, lambda: running) as watchdog:
            await asyncio.sleep(10 * interval)
            progressing = received(systemd)
            assert len(progressing) >= 5
            assert set(progressing) == {"WATCHDOG=1"}

            running = False  # the loop stalls
            await asyncio.sleep(2 * interval)  # one ping may be on its way
            received(systemd)
            await asyncio.sleep(8 * interval)
            assert received(systemd) == []
            assert watchdog.missed >= 5

            running = True  # and recovers
            await asyncio.sleep(6 * interval)
            assert len(received(systemd)) >= 2
        pings = watchdog.pings
        await asyncio.sleep(3 * interval)
        assert watchdog.pings == pings  # the watchdog's task ended with the block
        assert received(systemd) == []
    finally:
        notifier.close()


async def test_a_failing_progress_check_counts_as_no_progress(systemd: socket.socket) -> None:
    notifier = Notifier({"NOTIFY_SOCKET": systemd.getsockname()})

    def broken() -> bool:
        raise RuntimeError("counter gone")

    with structlog.testing.capture_logs() as logs:
        async with Watchdog(notifier, 0.01, broken) as watchdog:
            await asyncio.sleep(0.06)
    notifier.close()
    assert received(systemd) == []
    assert watchdog.missed >= 2
    assert "watchdog progress check failed; counted as no progress" in [e["event"] for e in logs]


def test_watchdog_interval_must_be_positive() -> None:
    with pytest.raises(ValueError, match="positive"):
        Watchdog(Notifier({}), 0.0, lambda: True)
