"""``ThreadedPickLog``: the pick log's writes on a thread of their own, for the daemon's loop."""

from __future__ import annotations

import asyncio
import sqlite3
import threading
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import replace
from functools import partial
from pathlib import Path
from types import TracebackType
from typing import Any, Self

from harvestd.errors import PickLogError
from harvestd.logs import get_logger
from harvestd.picklog.log import PickLog
from harvestd.picklog.schema import (
    _BUSY,
    BUSY_TIMEOUT_MS,
    COMMIT_BACKOFF_S,
    COMMIT_RETRIES,
    Synchronous,
)
from harvestd.records import TRACE_SERIES, PickRecord, SessionRecord, Trace

log = get_logger("harvestd.picklog")


def _snapshot(record: PickRecord) -> PickRecord:
    """A copy the event loop may keep mutating while the writer thread encodes this one."""
    trace = record.trace
    if trace is not None:
        trace = Trace(*(list(getattr(trace, name)) for name in TRACE_SERIES))
    return replace(record, phases_s=dict(record.phases_s), trace=trace)


class ThreadedPickLog:
    """``PickLog``'s writes on one dedicated thread, for the daemon's event loop.

    ``ThreadedPickLog(path)`` starts opening the file on that thread and returns at once;
    ``await open()`` (or ``async with``) waits until it is open, with the loop running meanwhile
    (SQLite may wait up to its 5 s busy timeout for another process's lock), and raises the
    open's error (``PickLogError``). ``write_pick`` and ``write_session`` copy the record, queue
    the write and return at once (a few microseconds), so neither SQLite nor an fsync ever holds
    the loop. Writes run in order, after the open; a failed one is logged and counted in
    ``failures``. ``drain()`` awaits every queued write; ``aclose()`` finishes them and closes
    the file. A row is committed once its write has run: a ``kill -9`` loses only writes still
    queued (queued for microseconds), never a committed row.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        synchronous: Synchronous = "full",
        busy_timeout_ms: int = BUSY_TIMEOUT_MS,
    ) -> None:
        self.path = Path(path)
        self.failures = 0
        self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="picklog")
        self._pending: set[Future[None]] = set()
        self._pending_lock = threading.Lock()  # the set is touched on both threads
        self._closed = False
        # Opened on the writer thread: sqlite3 connections belong to the thread that made them.
        self._opened = self._executor.submit(
            PickLog, self.path, synchronous=synchronous, busy_timeout_ms=busy_timeout_ms
        )

    async def open(self) -> Self:
        """Wait until the file is open; on an error (``PickLogError``), close and raise it."""
        try:
            await asyncio.wrap_future(self._opened)
        except BaseException:
            await self.aclose()
            raise
        return self

    def _run(self, method: Callable[[PickLog, Any], None], arg: Any) -> None:
        method(self._opened.result(), arg)  # the open's error, if it failed

    def _submit(self, what: str, method: Callable[[PickLog, Any], None], arg: Any) -> Future[None]:
        if self._closed:
            raise PickLogError(f"{self.path}: pick log is closed; {what} not written")
        future = self._executor.submit(self._run, method, arg)
        with self._pending_lock:
            self._pending.add(future)
        future.add_done_callback(partial(self._done, what))
        return future

    def _done(self, what: str, future: Future[None]) -> None:
        with self._pending_lock:
            self._pending.discard(future)
        exc = future.exception()
        if exc is not None:
            self.failures += 1
            log.error("pick log write failed", what=what, path=str(self.path), error=str(exc))

    def write_pick(self, record: PickRecord) -> None:
        self._submit(f"pick {record.pick_id}", PickLog.write_pick, _snapshot(record))

    async def commit_pick(self, record: PickRecord) -> None:
        """Write the record on the writer thread and return once its row is committed (with
        ``synchronous=full``, fsync'd). A database busy past SQLite's own wait (another
        process holding its lock) is tried again ``COMMIT_RETRIES`` times with a growing
        pause; then, or on any other error, ``PickLogError``."""
        snapshot = _snapshot(record)
        for attempt in range(COMMIT_RETRIES + 1):
            try:
                await asyncio.wrap_future(
                    self._submit(f"pick {record.pick_id}", PickLog.write_pick, snapshot)
                )
                return
            except sqlite3.OperationalError as exc:
                if exc.sqlite_errorcode not in _BUSY or attempt == COMMIT_RETRIES:
                    raise PickLogError(f"{self.path}: {exc}") from exc
                await asyncio.sleep(COMMIT_BACKOFF_S * 2**attempt)
            except sqlite3.Error as exc:
                raise PickLogError(f"{self.path}: {exc}") from exc

    def write_session(self, session: SessionRecord) -> None:
        self._submit(f"session {session.session_id}", PickLog.write_session, replace(session))

    async def drain(self) -> None:
        """Wait until every write queued so far has run (committed, or failed and logged)."""
        with self._pending_lock:
            pending = [asyncio.wrap_future(f) for f in self._pending]
        if pending:
            await asyncio.wait(pending)

    def _close_log(self) -> None:
        # On the writer thread, where the open has run before any later job.
        if not self._opened.cancelled() and self._opened.exception() is None:
            self._opened.result().close()

    async def aclose(self) -> None:
        """Finish the queued writes, close the file, stop the thread. Idempotent."""
        if self._closed:
            return
        self._closed = True
        await asyncio.wrap_future(self._executor.submit(self._close_log))
        self._executor.shutdown(wait=True)  # the thread is idle now: returns at once

    async def __aenter__(self) -> Self:
        return await self.open()

    async def __aexit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        await self.aclose()
