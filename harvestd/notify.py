"""systemd's notify protocol, spoken directly: ``READY=1``, ``STATUS=``, ``WATCHDOG=1``,
``STOPPING=1`` as datagrams to ``$NOTIFY_SOCKET``; and the watchdog that pings only while the
control loop makes progress.

Without ``$NOTIFY_SOCKET`` (not under systemd) every call is a no-op. A failed send is logged
with its error and reported by the return value; it never raises, since losing a notification
must not stop the robot's work (systemd's watchdog then restarts the service, as it should).
The watchdog can only restart the process: the firmware's own comms timeout is what stops the
arm if the host hangs.
"""

from __future__ import annotations

import asyncio
import os
import socket
from collections.abc import Callable, Mapping

from harvestd.logs import get_logger
from harvestd.tasks import OwnedLoop

log = get_logger("harvestd.notify")


def _address(value: str) -> str | bytes:
    # "@name" is a Linux abstract socket: a leading NUL byte, no file.
    if value.startswith("@"):
        return b"\0" + value[1:].encode()
    return value


class Notifier:
    """Sends notifications to the socket named by ``NOTIFY_SOCKET`` in ``env``."""

    def __init__(self, env: Mapping[str, str] | None = None) -> None:
        env = os.environ if env is None else env
        target = env.get("NOTIFY_SOCKET") or None
        self.address: str | bytes | None = _address(target) if target else None
        self._sock: socket.socket | None = None
        self.failures = 0

    @property
    def enabled(self) -> bool:
        return self.address is not None

    def send(self, *fields: str) -> bool:
        """Send ``KEY=VALUE`` fields in one datagram; True if it was sent (or not wanted)."""
        if self.address is None:
            return True
        message = "\n".join(fields).encode()
        try:
            if self._sock is None:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
                self._sock.setblocking(False)  # never stall the loop on a full receive queue
            self._sock.sendto(message, self.address)
        except OSError as exc:
            self.failures += 1
            log.warning("sd_notify failed", fields=list(fields), error=str(exc))
            return False
        return True

    def ready(self, status: str | None = None) -> bool:
        return self.send("READY=1", *([_status(status)] if status is not None else []))

    def status(self, text: str) -> bool:
        return self.send(_status(text))

    def watchdog(self) -> bool:
        return self.send("WATCHDOG=1")

    def stopping(self, status: str | None = None) -> bool:
        return self.send("STOPPING=1", *([_status(status)] if status is not None else []))

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


def _status(text: str) -> str:
    # One line: the protocol separates fields with newlines.
    return "STATUS=" + " ".join(text.split())


def watchdog_interval_s(
    env: Mapping[str, str] | None = None, fraction: float = 0.5
) -> float | None:
    """Seconds between pings: ``fraction`` of ``WATCHDOG_USEC``; None when systemd wants none
    (unset, zero, invalid, or meant for another process by ``WATCHDOG_PID``)."""
    env = os.environ if env is None else env
    pid = env.get("WATCHDOG_PID")
    if pid and pid != str(os.getpid()):
        return None
    try:
        usec = int(env.get("WATCHDOG_USEC", "0"))
    except ValueError:
        log.warning("WATCHDOG_USEC is not a number", value=env.get("WATCHDOG_USEC"))
        return None
    return usec * 1e-6 * fraction if usec > 0 else None


class Watchdog(OwnedLoop):
    """Sends ``WATCHDOG=1`` every ``interval_s`` while ``progress()`` is true.

    ``progress`` is asked once per interval; when it says the loop is stuck, no ping is sent (and
    one warning is logged until it recovers), so systemd restarts the service. Owns one task,
    started by ``async with`` and cancelled on exit.
    """

    task_name = "harvestd-watchdog"

    def __init__(self, notifier: Notifier, interval_s: float, progress: Callable[[], bool]) -> None:
        if not interval_s > 0.0:
            raise ValueError(f"watchdog interval must be positive, got {interval_s} s")
        self.notifier = notifier
        self.interval_s = interval_s
        self.progress = progress
        self.pings = 0
        self.missed = 0

    async def run(self) -> None:
        stalled = False
        while True:
            await asyncio.sleep(self.interval_s)
            if self._advanced():
                if stalled:
                    log.info("control loop progressing again; watchdog pings resume")
                stalled = False
                if self.notifier.watchdog():
                    self.pings += 1
            else:
                self.missed += 1
                if not stalled:
                    log.warning("control loop made no progress; withholding watchdog pings")
                stalled = True

    @classmethod
    def from_env(
        cls,
        notifier: Notifier,
        progress: Callable[[], bool],
        *,
        fraction: float = 0.5,
        env: Mapping[str, str] | None = None,
    ) -> Watchdog | None:
        """The watchdog systemd asked for (``WATCHDOG_USEC``), or None if it asked for none or
        there is no ``NOTIFY_SOCKET`` to ping."""
        interval = watchdog_interval_s(env, fraction)
        if interval is None or not notifier.enabled:
            return None
        return cls(notifier, interval, progress)

    def _advanced(self) -> bool:
        try:
            return self.progress()
        except Exception:
            log.exception("watchdog progress check failed; counted as no progress")
            return False
