"""Live state for the dashboard's browsers: the session's events and the dashboard's state as
server-sent events, each browser with a bounded queue of its own.

``publish(event)`` runs inside the session's event callback: it appends to every stream's
queue (the oldest line dropped when it is full) and returns; it never waits on a browser. Each
stream's handler writes at its own pace: a slow or gone browser holds only its own handler.
"""

from __future__ import annotations

import asyncio
import time
from collections import deque
from collections.abc import AsyncGenerator, Callable, Mapping
from typing import Any

from harvestd import events
from harvestd.api import encode
from harvestd.events import Event, StateEvent
from harvestd.fsm import HALTED_STATES

FAULTS_KEPT = 20  # the recent faults the dashboard lists


def sse(kind: str, data: Mapping[str, Any]) -> bytes:
    """One server-sent event: its name and one JSON line of data."""
    return b"event: " + kind.encode() + b"\ndata: " + encode(data) + b"\n"


class TooManyStreams(Exception):
    """Every stream slot is taken."""


class _Stream:
    def __init__(self, queue_max: int) -> None:
        self.queue: deque[bytes] = deque(maxlen=queue_max)
        self.wake = asyncio.Event()


class LiveFeed:
    """Fans out the session's events (``session`` events) and ``state()`` (``state`` events, at
    most ``rate_hz`` a second per stream) to at most ``max_streams`` streams at once."""

    def __init__(
        self,
        state: Callable[[], Mapping[str, Any]],
        *,
        rate_hz: float,
        max_streams: int,
        queue_max: int = 256,
    ) -> None:
        self._state = state
        self.period_s = 1.0 / rate_hz
        self.max_streams = max_streams
        self._queue_max = queue_max
        self._streams: set[_Stream] = set()
        self._closed = False
        self.faults: deque[dict[str, Any]] = deque(maxlen=FAULTS_KEPT)  # newest last

    @property
    def streams(self) -> int:
        return len(self._streams)

    def publish(self, event: Event) -> None:
        """Queue ``event`` for every stream; a fault or a stop is kept in ``faults`` too."""
        if isinstance(event, StateEvent) and event.state in HALTED_STATES and event.fault:
            self.faults.append(
                {
                    "wall_time": time.time(),
                    "state": event.state,
                    "fault": event.fault,
                    "fault_kind": event.fault_kind,
                }
            )
        if not self._streams:
            return
        chunk = sse("session", events.to_dict(event))
        for stream in self._streams:
            stream.queue.append(chunk)
            stream.wake.set()

    def close(self) -> None:
        """End every stream (at shutdown); no new one opens."""
        self._closed = True
        for stream in self._streams:
            stream.wake.set()

    async def stream(self) -> AsyncGenerator[bytes, None]:
        """The chunks of one stream: the state at once, then events as they come and the state
        every ``period_s``; ends when the feed closes (at once if it has). ``TooManyStreams``
        if no stream is free."""
        if self._closed:
            return
        if len(self._streams) >= self.max_streams:
            raise TooManyStreams(f"{self.max_streams} live streams already open")
        stream = _Stream(self._queue_max)
        self._streams.add(stream)
        loop = asyncio.get_running_loop()
        try:
            due = loop.time()
            while not self._closed:
                if stream.queue:
                    chunks = b"".join(stream.queue)
                    stream.queue.clear()
                    yield chunks
                if loop.time() >= due:
                    due = loop.time() + self.period_s
                    yield sse("state", self._state())
                stream.wake.clear()
                if stream.queue or self._closed:
                    continue
                try:
                    async with asyncio.timeout(max(0.0, due - loop.time())):
                        await stream.wake.wait()
                except TimeoutError:
                    pass
        finally:
            self._streams.discard(stream)
