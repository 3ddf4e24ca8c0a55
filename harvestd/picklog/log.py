"""``PickLog``: the pick log on one SQLite connection, one writer at a time."""

from __future__ import annotations

import fcntl
import os
import sqlite3
from pathlib import Path
from types import TracebackType
from typing import Any

from harvestd.errors import PickLogError
from harvestd.picklog.schema import (
    _DAMAGED,
    _DIR_MODE,
    _FILE_MODE,
    _MIGRATIONS,
    _PICK_COLUMNS,
    _SCHEMA,
    _SESSION_COLUMNS,
    BUSY_TIMEOUT_MS,
    SCHEMA_VERSION,
    Synchronous,
    pick_row,
    record_from_row,
    session_row,
)
from harvestd.records import (
    PickRecord,
    SessionRecord,
)

# --- the log ----------------------------------------------------------------------------------


class PickLog:
    """The pick log on one SQLite connection. Every write is one committed transaction.

    ``PickLog(path)`` opens the file, creating it unless ``readonly``. Use it from the thread
    that opened it; ``ThreadedPickLog`` offers the same writes without blocking the event loop.
    A writer holds ``<path>.lock`` (an exclusive ``flock``) while open: one writer per log, a
    second is refused. An existing file that is not a pick log (an empty file included) is
    refused, never turned into one. A new log, its WAL and its lock are created 0640 (their
    directory 0750), whatever the umask.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        synchronous: Synchronous = "full",
        readonly: bool = False,
        busy_timeout_ms: int = BUSY_TIMEOUT_MS,
    ) -> None:
        self.path = Path(path)
        self.skipped = 0  # rows passed over as damaged by the reads so far
        self._lock = None if readonly else _writer_lock(self.path)
        try:
            created = not readonly and _create(self.path)
            self._conn = self._connect(self.path, synchronous, readonly, created)
            self._conn.execute(f"PRAGMA busy_timeout = {int(busy_timeout_ms)}")
        except BaseException:
            if self._lock is not None:
                os.close(self._lock)
            raise

    async def commit_pick(self, record: PickRecord) -> None:
        """``write_pick`` for the session, on the calling thread (the simulator's: its clock is
        virtual); ``PickLogError`` if the row cannot be committed."""
        try:
            self.write_pick(record)
        except sqlite3.Error as exc:
            raise PickLogError(f"{self.path}: {exc}") from exc

    @classmethod
    def _connect(
        cls, path: Path, synchronous: Synchronous, readonly: bool, created: bool
    ) -> sqlite3.Connection:
        if readonly and not path.is_file():
            raise PickLogError(f"{path}: no pick log there")
        if not created and (not path.is_file() or path.stat().st_size == 0):
            raise PickLogError(f"{path}: not a pick log (an empty file, or not a file)")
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
            cls._check_schema(conn, path, create=created, writable=not readonly)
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
    def _check_schema(
        cls, conn: sqlite3.Connection, path: Path, *, create: bool, writable: bool
    ) -> None:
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
        if writable and version in _MIGRATIONS:
            version = cls._migrate(conn, version)
        if version not in (SCHEMA_VERSION, *(() if writable else _MIGRATIONS)):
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
        """Every attempt (of one session if given), oldest first. A row that cannot be read
        back (a damaged field or trace) is passed over and counted in ``skipped``."""
        where, args = ("WHERE session_id = ?", (session_id,)) if session_id else ("", ())
        out = []
        for row in self._rows(f"SELECT * FROM picks {where} ORDER BY wall_time, row_id", args):
            try:
                out.append(record_from_row(row, with_trace=with_trace))
            except _DAMAGED:
                self.skipped += 1
        return out

    def pick(self, pick_id: str, attempt: int | None = None) -> PickRecord:
        """One attempt with its trace; the last attempt of ``pick_id`` if ``attempt`` is None."""
        rows = self._rows(
            "SELECT * FROM picks WHERE pick_id = ? AND (? IS NULL OR attempt = ?) "
            "ORDER BY attempt DESC LIMIT 1",
            (pick_id, attempt, attempt),
        )
        if not rows:
            raise PickLogError(f"{self.path}: no pick {pick_id!r}")
        try:
            return record_from_row(rows[0], with_trace=True)
        except _DAMAGED as exc:
            raise PickLogError(f"{self.path}: pick {pick_id!r}: its row is damaged: {exc}") from exc

    def traced(self, session_id: str | None = None) -> list[tuple[str, int]]:
        """(pick id, attempt) of every attempt whose trace is saved, oldest first."""
        where, args = ("AND session_id = ?", (session_id,)) if session_id else ("", ())
        query = f"SELECT pick_id, attempt FROM picks WHERE trace IS NOT NULL {where} "
        rows = self._rows(query + "ORDER BY wall_time, row_id", args)
        return [(str(row["pick_id"]), int(row["attempt"])) for row in rows]

    def sessions(self) -> list[SessionRecord]:
        """Every session, oldest first; a damaged row is passed over and counted."""
        out = []
        for row in self._rows(
            f"SELECT {', '.join(_SESSION_COLUMNS)} FROM sessions ORDER BY wall_time"
        ):
            try:
                out.append(SessionRecord(**dict(row)))
            except _DAMAGED:
                self.skipped += 1
        return out

    def _rows(self, query: str, args: tuple[Any, ...] = ()) -> list[sqlite3.Row]:
        """The rows of ``query``; a file damaged under them is ``PickLogError``."""
        try:
            return list(self._conn.execute(query, args))
        except sqlite3.DatabaseError as exc:
            raise PickLogError(f"{self.path}: the pick log is damaged: {exc}") from exc

    def close(self) -> None:
        self._conn.close()
        if self._lock is not None:
            os.close(self._lock)  # releases the flock
            self._lock = None

    def __enter__(self) -> PickLog:
        return self

    def __exit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


def _create(path: Path) -> bool:
    """Create the log's file 0640 if there is none (SQLite gives its WAL and shared-memory
    files the same mode); whether it did."""
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, _FILE_MODE)
    except FileExistsError:
        return False
    except OSError as exc:
        raise PickLogError(f"{path}: cannot create: {exc.strerror or exc}") from None
    os.fchmod(fd, _FILE_MODE)  # the umask may have taken bits off, never added them
    os.close(fd)
    return True


def _writer_lock(path: Path) -> int:
    """Hold ``<path>.lock`` exclusively (released when the descriptor closes, however the
    process ends); ``PickLogError`` if another writer holds it. Makes the directory 0750."""
    try:
        path.parent.mkdir(mode=_DIR_MODE, parents=True, exist_ok=True)
    except OSError as exc:
        raise PickLogError(f"{path}: cannot make its directory: {exc.strerror or exc}") from None
    lock = Path(f"{path}.lock")
    try:
        fd = os.open(lock, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, _FILE_MODE)
    except OSError as exc:
        raise PickLogError(f"{lock}: cannot open: {exc.strerror or exc}") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise PickLogError(
            f"{path}: another harvestd writes to this pick log (it holds {lock})"
        ) from None
    return fd
