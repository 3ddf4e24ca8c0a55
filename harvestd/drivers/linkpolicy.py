"""The host's side of a board's line, as both the serial link and the simulated devices keep it:
the reply budget (``drivers.link.reply_timeout_ms`` per attempt, ``1 + retries`` attempts) and
the keep-alive (a PING whenever nothing was written for ``drivers.link.heartbeat_ms``, so an
idle but healthy host keeps the board's watchdog fed).

No I/O here: the serial link sends its PING as a request over the port, the simulator as a
frame scheduled on the plant's board; each tells ``KeepAlive`` when it wrote.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Awaitable, Callable
from dataclasses import dataclass

import structlog

from harvestd.config.drivers import LinkConfig
from harvestd.errors import DriverError, LinkLost

log = structlog.get_logger(__name__)

# A PING this close to due is due: a wait of a few ulps (``last + period - now`` in floats)
# would return at once on a virtual clock without moving it, for ever.
_DUE_TOLERANCE_S = 1e-9


@dataclass(frozen=True, slots=True)
class ReplyBudget:
    """How long the host waits for a board's reply before the link is lost."""

    timeout_s: float  # per attempt
    attempts: int  # the first send and its retries

    @classmethod
    def of(cls, config: LinkConfig) -> ReplyBudget:
        return cls(config.reply_timeout_ms / 1000.0, 1 + config.retries)

    @property
    def total_s(self) -> float:
        """The whole wait: every attempt timed out."""
        return self.timeout_s * self.attempts

    def attempts_within(self, budget_s: float) -> int:
        """Attempts that fit in ``budget_s`` (the handshake's), at least one."""
        return max(1, round(budget_s / self.timeout_s))

    def lost(self, link: str, request: str) -> LinkLost:
        """The error when ``request`` on ``link`` got no reply through every attempt."""
        return LinkLost(
            f"{link}: no reply to {request} after {self.attempts} attempts "
            f"({self.total_s * 1000.0:.0f} ms)"
        )


class KeepAlive:
    """Calls ``ping`` whenever nothing was written for ``heartbeat_ms`` while ``ready()`` holds.

    The owner calls ``sent(now)`` on every write (the PING's own included) and runs ``run()``
    as a task. A PING that fails (``DriverError``) is logged and counts as written: the next
    one goes a period later, never in a busy loop.
    """

    def __init__(
        self,
        name: str,
        config: LinkConfig,
        ping: Callable[[], Awaitable[None]],
        ready: Callable[[], bool] = lambda: True,
    ) -> None:
        self.name = name
        self.period_s = config.heartbeat_ms / 1000.0
        self.last_sent_s = -math.inf
        self._ping = ping
        self._ready = ready

    def sent(self, now_s: float) -> None:
        """Something was written at ``now_s``."""
        self.last_sent_s = max(self.last_sent_s, now_s)

    def due_in(self, now_s: float) -> float:
        """Seconds until the next PING is due (<= 0: due now)."""
        return self.last_sent_s + self.period_s - now_s

    async def run(self) -> None:
        loop = asyncio.get_running_loop()
        while True:
            if not self._ready():
                await asyncio.sleep(self.period_s)
                continue
            wait = self.due_in(loop.time())
            if wait > _DUE_TOLERANCE_S:
                await asyncio.sleep(wait)
                continue
            started = loop.time()
            try:
                await self._ping()
            except DriverError as exc:
                log.debug("link.keepalive_failed", link=self.name, error=str(exc))
            self.sent(started)
