"""The pick log: every attempt and every session, in one SQLite file.

One row per attempt in ``picks`` (written whatever the outcome, faults included) and one per
session in ``sessions``; ``schema_version`` holds the layout's version. Units are those of
``PickRecord``: metres in the frame the column names, pan and tilt in degrees, seconds.

Durability: the file is in WAL mode and every write is its own single-row transaction. In WAL a
commit appends the transaction to the ``-wal`` file with ``write()`` before returning, so it is in
the kernel's page cache and a ``kill -9`` of the process loses no committed row at either
synchronous level. ``synchronous=FULL`` (the default) also fsyncs the WAL at every commit, so a
power cut (a real event on a robot in an orchard) loses nothing committed either; ``NORMAL`` may
lose the last commits since a checkpoint on a power cut. The fsync can take tens of milliseconds
on an SD card, longer than a control period: the daemon writes through ``ThreadedPickLog``,
which runs every statement on one dedicated thread. The simulator on virtual time writes inline with
``PickLog`` (a thread would take wall time the virtual clock cannot see).
"""

from __future__ import annotations

import asyncio
import json
import sqlite3
import sys
import threading
import zlib
from array import array
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import replace
from functools import partial
from pathlib import Path
from types import TracebackType
from typing import Any, Literal, Self, cast

from harvestd.errors import PickLogError
from harvestd.logs import get_logger
from harvestd.records import (
    OUTCOMES,
    PHASES,
    TRACE_SERIES,
    XYZ,
    Outcome,
    PickRecord,
    SessionRecord,
    Trace,
    trace_from_dict,
)

log = get_logger("harvestd.picklog")

SCHEMA_VERSION = 2
# Each step from one version to the next; a log is migrated when it is opened for writing, and
# read as it is when opened read-only.
_MIGRATIONS: dict[int, tuple[str, ...]] = {
    1: ("ALTER TABLE picks ADD COLUMN fault_kind TEXT",),  # 2: faults carry their kind
}
Synchronous = Literal["normal", "full"]

_OUTCOME_CHECK = ", ".join(f"'{o}'" for o in OUTCOMES)
_PHASE_COLUMNS = tuple(f"{phase}_s" for phase in PHASES)

_SCHEMA = (
    "CREATE TABLE schema_version (version INTEGER NOT NULL)",
    """CREATE TABLE sessions (
    session_id TEXT PRIMARY KEY,
    wall_time REAL NOT NULL,
    ended_wall_time REAL,
    config_source TEXT NOT NULL,
    law TEXT NOT NULL,
    seed INTEGER,
    picks_attempted INTEGER NOT NULL,
    picked INTEGER NOT NULL,
    fault TEXT
)""",
    f"""CREATE TABLE picks (
    row_id INTEGER PRIMARY KEY,
    pick_id TEXT NOT NULL,
    attempt INTEGER NOT NULL,
    session_id TEXT NOT NULL,
    wall_time REAL NOT NULL,
    outcome TEXT NOT NULL CHECK (outcome IN ({_OUTCOME_CHECK})),
    law TEXT NOT NULL,
    target_camera_x_m REAL, target_camera_y_m REAL, target_camera_z_m REAL,
    target_base_x_m REAL, target_base_y_m REAL, target_base_z_m REAL,
    detection_score REAL,
    pan_target_deg REAL, tilt_target_deg REAL, prismatic_target_m REAL,
    pan_final_deg REAL, tilt_final_deg REAL, prismatic_final_m REAL,
    approach_error_m REAL,
    {", ".join(f"{c} REAL" for c in _PHASE_COLUMNS)},
    phases_other TEXT,  -- JSON object of phases not in the columns above, or NULL
    cycle_s REAL NOT NULL,  -- sum of the phases (derived, for queries)
    fault TEXT,
    trace BLOB,  -- see encode_trace, or NULL
    fault_kind TEXT,  -- a FaultKind value, or NULL (version 2)
    UNIQUE (pick_id, attempt)
)""",
    "CREATE INDEX picks_by_session ON picks (session_id, wall_time)",
)

_PICK_COLUMNS = (
    "pick_id",
    "attempt",
    "session_id",
    "wall_time",
    "outcome",
    "law",
    "target_camera_x_m",
    "target_camera_y_m",
    "target_camera_z_m",
    "target_base_x_m",
    "target_base_y_m",
    "target_base_z_m",
    "detection_score",
    "pan_target_deg",
    "tilt_target_deg",
    "prismatic_target_m",
    "pan_final_deg",
    "tilt_final_deg",
    "prismatic_final_m",
    "approach_error_m",
    *_PHASE_COLUMNS,
    "phases_other",
    "cycle_s",
    "fault",
    "trace",
    "fault_kind",
)
_SESSION_COLUMNS = (
    "session_id",
    "wall_time",
    "ended_wall_time",
    "config_source",
    "law",
    "seed",
    "picks_attempted",
    "picked",
    "fault",
)


# --- rows <-> records (pure) ------------------------------------------------------------------


def _triple(value: XYZ | None) -> tuple[float | None, float | None, float | None]:
    return (None, None, None) if value is None else value


def encode_trace(trace: Trace) -> bytes:
    """A trace as the ``trace`` column stores it: zlib over little-endian float64, the series of
    ``TRACE_SERIES`` one after another (all of one length). Exact, and cheap to encode."""
    values = array("d")
    for name in TRACE_SERIES:
        values.extend(getattr(trace, name))
    if sys.byteorder == "big":
        values.byteswap()
    return zlib.compress(values.tobytes(), 1)


def decode_trace(blob: bytes) -> Trace:
    """Inverse of ``encode_trace``; raises ValueError on a blob that is not a trace."""
    values = array("d")
    values.frombytes(zlib.decompress(blob))
    if sys.byteorder == "big":
        values.byteswap()
    n, rest = divmod(len(values), len(TRACE_SERIES))
    if rest:
        raise ValueError(f"trace blob of {len(values)} values is not {len(TRACE_SERIES)} series")
    return trace_from_dict(
        {name: values[i * n : (i + 1) * n].tolist() for i, name in enumerate(TRACE_SERIES)}
    )


def pick_row(record: PickRecord) -> tuple[Any, ...]:
    """``record`` as the values of ``_PICK_COLUMNS``."""
    other = {k: v for k, v in record.phases_s.items() if k not in PHASES}
    return (
        record.pick_id,
        record.attempt,
        record.session_id,
        record.wall_time,
        record.outcome,
        record.law,
        *_triple(record.target_camera_m),
        *_triple(record.target_base_m),
        record.detection_score,
        *_triple(record.joints_target),
        *_triple(record.joints_final),
        record.approach_error_m,
        *(record.phases_s.get(phase) for phase in PHASES),
        json.dumps(other) if other else None,
        record.cycle_s,
        record.fault,
        encode_trace(record.trace) if record.trace is not None else None,
        record.fault_kind,
    )


def _xyz(row: sqlite3.Row, columns: tuple[str, str, str]) -> XYZ | None:
    values = [row[name] for name in columns]
    if any(v is None for v in values):
        return None
    return (float(values[0]), float(values[1]), float(values[2]))


def record_from_row(row: sqlite3.Row, *, with_trace: bool) -> PickRecord:
    """A ``picks`` row as a ``PickRecord``; the trace only if asked for and saved."""
    phases = {p: float(row[f"{p}_s"]) for p in PHASES if row[f"{p}_s"] is not None}
    if row["phases_other"] is not None:
        phases.update({str(k): float(v) for k, v in json.loads(row["phases_other"]).items()})
    trace = decode_trace(row["trace"]) if with_trace and row["trace"] is not None else None
    return PickRecord(
        pick_id=row["pick_id"],
        session_id=row["session_id"],
        wall_time=row["wall_time"],
        outcome=cast(Outcome, row["outcome"]),
        attempt=row["attempt"],
        law=row["law"],
        target_camera_m=_xyz(row, ("target_camera_x_m", "target_camera_y_m", "target_camera_z_m")),
        target_base_m=_xyz(row, ("target_base_x_m", "target_base_y_m", "target_base_z_m")),
        detection_score=row["detection_score"],
        joints_target=_xyz(row, ("pan_target_deg", "tilt_target_deg", "prismatic_target_m")),
        joints_final=_xyz(row, ("pan_final_deg", "tilt_final_deg", "prismatic_final_m")),
        approach_error_m=row["approach_error_m"],
        phases_s=phases,
        fault=row["fault"],
        fault_kind=row["fault_kind"] if "fault_kind" in row.keys() else None,  # noqa: SIM118
        trace=trace,
    )


def session_row(session: SessionRecord) -> tuple[Any, ...]:
    return tuple(getattr(session, name) for name in _SESSION_COLUMNS)


# --- the log ----------------------------------------------------------------------------------


class PickLog:
    """The pick log on one SQLite connection. Every write is one committed transaction.

    ``PickLog(path)`` opens the file, creating it unless ``readonly``. Use it from the thread
    that opened it; ``ThreadedPickLog`` offers the same writes without blocking the event loop.
    """

    def __init__(
        self, path: str | Path, *, synchronous: Synchronous = "full", readonly: bool = False
    ) -> None:
        self.path = Path(path)
        self._conn = self._connect(self.path, synchronous, readonly)

    @classmethod
    def _connect(cls, path: Path, synchronous: Synchronous, readonly: bool) -> sqlite3.Connection:
        if readonly and not path.is_file():
            raise PickLogError(f"{path}: no pick log there")
        if synchronous not in ("normal", "full"):
            raise ValueError(f"synchronous must be 'normal' or 'full', got {synchronous!r}")
        try:
            if readonly:
                conn = sqlite3.connect(f"{path.resolve().as_uri()}?mode=ro", uri=True)
            else:
                conn = sqlite3.connect(path)
        except sqlite3.Error as exc:
            raise PickLogError(f"{path}: cannot open: {exc}") from None
        conn.isolation_level = None  # autocommit: each statement commits; BEGIN where needed
        conn.row_factory = sqlite3.Row
        try:
            conn.execute("PRAGMA busy_timeout = 5000")
            if not readonly:
                mode = conn.execute("PRAGMA journal_mode = WAL").fetchone()[0]
                if mode != "wal":
                    raise PickLogError(f"{path}: cannot use WAL mode (journal_mode is {mode})")
                conn.execute(f"PRAGMA synchronous = {synchronous.upper()}")
            cls._check_schema(conn, path, create=not readonly)
        except (sqlite3.Error, PickLogError) as exc:
            conn.close()
            if isinstance(exc, PickLogError):
                raise
            raise PickLogError(f"{path}: not a pick log: {exc}") from None
        return conn

    @staticmethod
    def _tables(conn: sqlite3.Connection) -> set[str]:
        return {r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type='table'")}

    @classmethod
    def _check_schema(cls, conn: sqlite3.Connection, path: Path, *, create: bool) -> None:
        if create and not cls._tables(conn):
            conn.execute("BEGIN IMMEDIATE")  # then look again: another process may have won
            try:
                if not cls._tables(conn):
                    for statement in _SCHEMA:
                        conn.execute(statement)
                    conn.execute("INSERT INTO schema_version VALUES (?)", (SCHEMA_VERSION,))
                conn.execute("COMMIT")
            except BaseException:
                conn.execute("ROLLBACK")
                raise
        if "schema_version" not in cls._tables(conn):
            raise PickLogError(f"{path}: not a pick log (no schema_version table)")
        version = conn.execute("SELECT max(version) FROM schema_version").fetchone()[0]
        if create and version in _MIGRATIONS:
            version = cls._migrate(conn, version)
        if version not in (SCHEMA_VERSION, *(() if create else _MIGRATIONS)):
            raise PickLogError(
                f"{path}: pick log schema version {version}, this harvestd reads {SCHEMA_VERSION}"
            )

    @staticmethod
    def _migrate(conn: sqlite3.Connection, version: int) -> int:
        """Bring a log of an older ``version`` to this one, in one transaction."""
        conn.execute("BEGIN IMMEDIATE")
        try:
            while version in _MIGRATIONS:
                for statement in _MIGRATIONS[version]:
                    conn.execute(statement)
                version += 1
                conn.execute("INSERT INTO schema_version VALUES (?)", (version,))
            conn.execute("COMMIT")
        except BaseException:
            conn.execute("ROLLBACK")
            raise
        return version

    # writes

    def write_pick(self, record: PickRecord) -> None:
        """Append one attempt (committed when this returns)."""
        row = pick_row(record)
        marks = ", ".join("?" * len(_PICK_COLUMNS))
        try:
            self._conn.execute(
                f"INSERT INTO picks ({', '.join(_PICK_COLUMNS)}) VALUES ({marks})", row
            )
        except sqlite3.IntegrityError as exc:
            raise PickLogError(f"pick {row[0]} attempt {row[1]} not logged: {exc}") from None

    def write_session(self, session: SessionRecord) -> None:
        """Insert the session, or update it (at its end) if already there."""
        marks = ", ".join("?" * len(_SESSION_COLUMNS))
        updates = ", ".join(f"{c} = excluded.{c}" for c in _SESSION_COLUMNS[1:])
        self._conn.execute(
            f"INSERT INTO sessions ({', '.join(_SESSION_COLUMNS)}) VALUES ({marks}) "
            f"ON CONFLICT (session_id) DO UPDATE SET {updates}",
            session_row(session),
        )

    # reads

    def picks(self, session_id: str | None = None, *, with_trace: bool = False) -> list[PickRecord]:
        """Every attempt (of one session if given), oldest first."""
        where, args = ("WHERE session_id = ?", (session_id,)) if session_id else ("", ())
        rows = self._conn.execute(f"SELECT * FROM picks {where} ORDER BY wall_time, row_id", args)
        return [record_from_row(row, with_trace=with_trace) for row in rows]

    def pick(self, pick_id: str, attempt: int | None = None) -> PickRecord:
        """One attempt with its trace; the last attempt of ``pick_id`` if ``attempt`` is None."""
        row = self._conn.execute(
            "SELECT * FROM picks WHERE pick_id = ? AND (? IS NULL OR attempt = ?) "
            "ORDER BY attempt DESC LIMIT 1",
            (pick_id, attempt, attempt),
        ).fetchone()
        if row is None:
            raise PickLogError(f"{self.path}: no pick {pick_id!r}")
        return record_from_row(row, with_trace=True)

    def sessions(self) -> list[SessionRecord]:
        rows = self._conn.execute(
            f"SELECT {', '.join(_SESSION_COLUMNS)} FROM sessions ORDER BY wall_time"
        )
        return [SessionRecord(**dict(row)) for row in rows]

    def close(self) -> None:
        self._conn.close()

    def __enter__(self) -> PickLog:
        return self

    def __exit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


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

    def __init__(self, path: str | Path, *, synchronous: Synchronous = "full") -> None:
        self.path = Path(path)
        self.failures = 0
        self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="picklog")
        self._pending: set[Future[None]] = set()
        self._pending_lock = threading.Lock()  # the set is touched on both threads
        self._closed = False
        # Opened on the writer thread: sqlite3 connections belong to the thread that made them.
        self._opened = self._executor.submit(PickLog, self.path, synchronous=synchronous)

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

    def _submit(self, what: str, method: Callable[[PickLog, Any], None], arg: Any) -> None:
        if self._closed:
            raise PickLogError(f"{self.path}: pick log is closed; {what} not written")
        future = self._executor.submit(self._run, method, arg)
        with self._pending_lock:
            self._pending.add(future)
        future.add_done_callback(partial(self._done, what))

    def _done(self, what: str, future: Future[None]) -> None:
        with self._pending_lock:
            self._pending.discard(future)
        exc = future.exception()
        if exc is not None:
            self.failures += 1
            log.error("pick log write failed", what=what, path=str(self.path), error=str(exc))

    def write_pick(self, record: PickRecord) -> None:
        self._submit(f"pick {record.pick_id}", PickLog.write_pick, _snapshot(record))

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
