"""The pick log: round trips, WAL, schema checks, the threaded writer, and kill -9."""

from __future__ import annotations

import asyncio
import math
import os
import signal
import sqlite3
import stat
import subprocess
import sys
import textwrap
import threading
import zlib
from array import array
from contextlib import closing
from pathlib import Path

import pytest
import structlog

from harvestd.errors import PickLogError
from harvestd.picklog import SCHEMA_VERSION, PickLog, ThreadedPickLog
from harvestd.picklog.schema import LEGACY_TRACE_SERIES
from harvestd.records import OUTCOMES, PHASES, TRACE_SERIES, Miss, PickRecord, SessionRecord

from .conftest import make_record


@pytest.mark.parametrize("outcome", OUTCOMES)
@pytest.mark.parametrize("with_trace", [False, True])
def test_every_field_of_every_outcome_round_trips(
    tmp_path: Path, outcome: str, with_trace: bool
) -> None:
    fault = "LinkLost: servo board silent" if outcome == "fault" else None
    phases = {phase: 0.1 * (i + 1) for i, phase in enumerate(PHASES)}
    record = make_record("p1", outcome, trace=with_trace, phases=phases, fault=fault)  # type: ignore[arg-type]
    with PickLog(tmp_path / "picks.db") as log:
        log.write_pick(record)
        back = log.pick("p1")
        listed = log.picks(with_trace=True)
    assert back == record
    assert listed == [record]
    assert (back.trace is not None) is with_trace


def test_absent_values_stay_absent(tmp_path: Path) -> None:
    # An attempt refused before anything moved has no joints, no error and few phases.
    record = make_record("p1", "unreachable", error_m=None, phases={"detect": 0.3, "plan": 0.01})
    record.target_camera_m = None
    record.joints_target = None
    record.joints_final = None
    record.detection_score = None
    with PickLog(tmp_path / "picks.db") as log:
        log.write_pick(record)
        back = log.pick("p1")
    assert back == record
    assert back.phases_s == {"detect": 0.3, "plan": 0.01}


def test_phases_outside_the_standard_six_are_kept(tmp_path: Path) -> None:
    record = make_record("p1", phases={"detect": 0.3, "homing": 4.5})
    with PickLog(tmp_path / "picks.db") as log:
        log.write_pick(record)
        assert log.pick("p1").phases_s == {"detect": 0.3, "homing": 4.5}
        (cycle,) = log._conn.execute("SELECT cycle_s FROM picks").fetchone()
    assert cycle == pytest.approx(4.8)


def test_sessions_are_inserted_then_updated(tmp_path: Path) -> None:
    session = SessionRecord("s1", 1000.0, "configs/sim.yaml", "lyapunov", seed=7)
    with PickLog(tmp_path / "picks.db") as log:
        log.write_session(session)
        assert log.sessions() == [session]
        session.ended_wall_time, session.picks_attempted, session.picked = 1060.0, 5, 4
        session.fault = "estop: operator"
        log.write_session(session)
        assert log.sessions() == [session]


def test_picks_filter_by_session_and_latest_attempt_wins(tmp_path: Path) -> None:
    with PickLog(tmp_path / "picks.db") as log:
        log.write_pick(make_record("a", "no_seal", session_id="s1", wall_time=1.0))
        log.write_pick(make_record("a", "picked", session_id="s1", wall_time=2.0, attempt=2))
        log.write_pick(make_record("b", "picked", session_id="s2", wall_time=3.0))
        assert [r.pick_id for r in log.picks("s2")] == ["b"]
        assert [(r.pick_id, r.attempt) for r in log.picks()] == [("a", 1), ("a", 2), ("b", 1)]
        assert log.pick("a").attempt == 2
        assert log.pick("a", attempt=1).outcome == "no_seal"
        with pytest.raises(PickLogError, match=r"already|UNIQUE"):
            log.write_pick(make_record("a", "picked", attempt=2))
        with pytest.raises(PickLogError, match="no pick 'zz'"):
            log.pick("zz")


@pytest.mark.parametrize(("synchronous", "level"), [("normal", 1), ("full", 2)])
def test_wal_mode_and_synchronous_level(tmp_path: Path, synchronous: str, level: int) -> None:
    path = tmp_path / "picks.db"
    with PickLog(path, synchronous=synchronous) as log:  # type: ignore[arg-type]
        log.write_pick(make_record("p1"))
        assert log._conn.execute("PRAGMA synchronous").fetchone()[0] == level
        assert (tmp_path / "picks.db-wal").exists()
    other = sqlite3.connect(path)
    try:
        # WAL is a property of the file: every later connection is in WAL too.
        assert other.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
        assert other.execute("SELECT version FROM schema_version").fetchall() == [(SCHEMA_VERSION,)]
    finally:
        other.close()


def test_readonly_open_of_a_missing_file_fails_and_creates_nothing(tmp_path: Path) -> None:
    with pytest.raises(PickLogError, match="no pick log"):
        PickLog(tmp_path / "absent.db", readonly=True)
    assert list(tmp_path.iterdir()) == []


def test_a_sqlite_file_that_is_not_a_pick_log_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "other.db"
    conn = sqlite3.connect(path)
    conn.execute("CREATE TABLE apples (n INTEGER)")
    conn.commit()
    conn.close()
    with pytest.raises(PickLogError, match="not a pick log"):
        PickLog(path)
    with pytest.raises(PickLogError, match="not a pick log"):
        PickLog(path, readonly=True)
    (tmp_path / "text.db").write_text("hello, not a database\n" * 100)
    with pytest.raises(PickLogError, match="not a pick log"):
        PickLog(tmp_path / "text.db")


def test_a_newer_schema_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "picks.db"
    PickLog(path).close()
    conn = sqlite3.connect(path)
    conn.execute("UPDATE schema_version SET version = ?", (SCHEMA_VERSION + 1,))
    conn.commit()
    conn.close()
    with pytest.raises(PickLogError, match=f"schema version {SCHEMA_VERSION + 1}"):
        PickLog(path)


def version_2_log(path: Path, record: PickRecord) -> None:
    """A log as version 2 wrote it: no ``trace_series`` column, traces of their first 7 series."""
    assert record.trace is not None
    with PickLog(path) as log:
        log.write_pick(record)
    values = array("d")
    for name in TRACE_SERIES[:LEGACY_TRACE_SERIES]:
        values.extend(getattr(record.trace, name))
    with closing(sqlite3.connect(path, isolation_level=None)) as conn:
        conn.execute("UPDATE picks SET trace = ?", (zlib.compress(values.tobytes()),))
        conn.execute("ALTER TABLE picks DROP COLUMN trace_series")
        _drop_true_figures(conn)
        conn.execute("UPDATE schema_version SET version = 2")


def _drop_true_figures(conn: sqlite3.Connection) -> None:
    """Take a log's version-4 columns away, the true figures, and the later ones."""
    _drop_marker_figures(conn)
    for name in ("true_error", "tube_to_apple"):
        for part in ("", "_yz", "_x"):
            conn.execute(f"ALTER TABLE picks DROP COLUMN {name}{part}_m")


def _drop_queue_place(conn: sqlite3.Connection) -> None:
    """Take a log's version-6 columns away: the queue's order and the pick's place in it."""
    for column in ("pick_order", "queue_index"):
        conn.execute(f"ALTER TABLE picks DROP COLUMN {column}")


def _drop_marker_figures(conn: sqlite3.Connection) -> None:
    """Take a log's version-5 columns away, the marker's measured error, and the later ones."""
    _drop_queue_place(conn)
    for part in ("", "_yz", "_x"):
        conn.execute(f"ALTER TABLE picks DROP COLUMN marker_error{part}_m")


@pytest.mark.parametrize("readonly", [True, False])
def test_a_version_2_trace_reads_with_the_series_it_lacks_as_nan(
    tmp_path: Path, readonly: bool
) -> None:
    path = tmp_path / "picks.db"
    record = make_record("p1", trace=True)
    assert record.trace is not None
    version_2_log(path, record)
    with PickLog(path, readonly=readonly) as log:
        back = log.pick("p1").trace
    assert back is not None
    for name in TRACE_SERIES:
        if name in TRACE_SERIES[:LEGACY_TRACE_SERIES]:
            assert getattr(back, name) == getattr(record.trace, name), name
        else:
            assert all(math.isnan(v) for v in getattr(back, name)), name
            assert len(getattr(back, name)) == len(record.trace.t_s)
    assert _versions(path) == ([2] if readonly else [2, 3, 4, 5, 6])  # opened for writing


def test_a_migrated_log_writes_whole_traces(tmp_path: Path) -> None:
    path = tmp_path / "picks.db"
    version_2_log(path, make_record("p1", trace=True))
    record = make_record("p2", trace=True)
    with PickLog(path) as log:
        log.write_pick(record)
    with PickLog(path, readonly=True) as log:
        assert log.pick("p2") == record


def older_log(path: Path, record: PickRecord, version: int) -> None:
    """A log of ``record`` as ``version`` (3 to 5) wrote it: without the later columns."""
    drop = {3: _drop_true_figures, 4: _drop_marker_figures, 5: _drop_queue_place}[version]
    with PickLog(path) as log:
        log.write_pick(record)
    with closing(sqlite3.connect(path, isolation_level=None)) as conn:
        drop(conn)
        conn.execute("UPDATE schema_version SET version = ?", (version,))


def _versions(path: Path) -> list[int]:
    """The schema versions a log has recorded, oldest first."""
    with closing(sqlite3.connect(path)) as conn:
        return [v for (v,) in conn.execute("SELECT version FROM schema_version")]


def version_3_log(path: Path, record: PickRecord) -> None:
    """A log as version 3 wrote it: no true-figure columns."""
    older_log(path, record, 3)


@pytest.mark.parametrize("readonly", [True, False])
def test_a_version_3_log_reads_without_true_figures_and_migrates(
    tmp_path: Path, readonly: bool
) -> None:
    path = tmp_path / "picks.db"
    record = make_record("p1", trace=True)
    version_3_log(path, record)
    with PickLog(path, readonly=readonly) as log:
        back = log.pick("p1")
    assert back.true_error is None
    assert back.tube_to_apple is None
    assert back.approach_error_m == record.approach_error_m
    assert back.trace == record.trace
    assert _versions(path) == ([3] if readonly else [3, 4, 5, 6])
    if not readonly:  # migrated: a new attempt keeps its true figures
        fresh = make_record("p2")
        with PickLog(path) as log:
            log.write_pick(fresh)
            assert log.pick("p2") == fresh


@pytest.mark.parametrize("readonly", [True, False])
def test_a_version_4_log_reads_without_the_marker_error_and_migrates(
    tmp_path: Path, readonly: bool
) -> None:
    path = tmp_path / "picks.db"
    record = make_record("p1")
    record.marker_error = Miss(0.003, 0.002, 0.001)
    older_log(path, record, 4)
    with PickLog(path, readonly=readonly) as log:
        back = log.pick("p1")
    assert back.marker_error is None
    assert back.true_error == record.true_error
    assert _versions(path) == ([4] if readonly else [4, 5, 6])
    if not readonly:  # migrated: a new attempt keeps the marker's error
        measured = make_record("p2")
        measured.marker_error = Miss(0.004, 0.003, 0.002)
        with PickLog(path) as log:
            log.write_pick(measured)
        with PickLog(path, readonly=True) as log:
            assert log.pick("p2") == measured


@pytest.mark.parametrize("readonly", [True, False])
def test_a_version_5_log_reads_without_the_queue_order_and_migrates(
    tmp_path: Path, readonly: bool
) -> None:
    path = tmp_path / "picks.db"
    record = make_record("p1")
    older_log(path, record, 5)
    with PickLog(path, readonly=readonly) as log:
        back = log.pick("p1")
    assert (back.pick_order, back.queue_index) == (None, None)
    assert back.true_error == record.true_error
    assert _versions(path) == ([5] if readonly else [5, 6])
    if not readonly:  # migrated: a new attempt keeps its order and place
        fresh = make_record("p2")
        fresh.pick_order, fresh.queue_index = "replanned", 3
        with PickLog(path) as log:
            log.write_pick(fresh)
            assert log.pick("p2") == fresh


def test_a_pick_without_true_figures_stores_null(tmp_path: Path) -> None:
    record = make_record("p1")
    record.true_error = record.tube_to_apple = None  # the real robot: no plant truth
    with PickLog(tmp_path / "picks.db") as log:
        log.write_pick(record)
        assert log.pick("p1") == record
    with closing(sqlite3.connect(tmp_path / "picks.db")) as conn:
        row = conn.execute("SELECT true_error_m, tube_to_apple_x_m FROM picks").fetchone()
    assert row == (None, None)


def test_readonly_log_cannot_write(tmp_path: Path) -> None:
    path = tmp_path / "picks.db"
    PickLog(path).close()
    with PickLog(path, readonly=True) as log, pytest.raises(sqlite3.OperationalError):
        log.write_pick(make_record("p1"))


async def test_threaded_log_writes_in_order_and_snapshots_records(tmp_path: Path) -> None:
    log = await ThreadedPickLog(tmp_path / "picks.db").open()
    log.write_session(SessionRecord("s1", 1.0, "(built-in)", "lyapunov"))
    records = [make_record(f"p{i}", wall_time=float(i), trace=True) for i in range(20)]
    for record in records:
        log.write_pick(record)
    expected = [make_record(f"p{i}", wall_time=float(i), trace=True) for i in range(20)]
    # The session may go on mutating its records: what was handed over is what is stored.
    records[0].outcome = "fault"
    assert records[0].trace is not None
    records[0].trace.y_m[0] = 99.0
    await log.drain()
    await log.aclose()
    await log.aclose()  # idempotent
    with PickLog(tmp_path / "picks.db", readonly=True) as reader:
        assert reader.picks(with_trace=True) == expected
        assert len(reader.sessions()) == 1
    with pytest.raises(PickLogError, match="closed"):
        log.write_pick(make_record("late"))


async def test_threaded_log_counts_and_logs_a_failed_write_and_goes_on(tmp_path: Path) -> None:
    log = await ThreadedPickLog(tmp_path / "picks.db").open()
    with structlog.testing.capture_logs() as logs:
        log.write_pick(make_record("p1"))
        log.write_pick(make_record("p1"))  # same pick and attempt: refused by the schema
        log.write_pick(make_record("p2"))
        await log.drain()
    await log.aclose()
    assert log.failures == 1
    assert [e["event"] for e in logs if e["log_level"] == "error"] == ["pick log write failed"]
    with PickLog(tmp_path / "picks.db", readonly=True) as reader:
        assert [r.pick_id for r in reader.picks()] == ["p1", "p2"]


async def test_threaded_log_opens_while_the_loop_runs(tmp_path: Path) -> None:
    """Another process holds the file locked: the open waits for it on the writer thread (up to
    SQLite's busy timeout), not on the event loop, and succeeds once the lock is released."""
    path = tmp_path / "picks.db"
    PickLog(path).close()  # a pick log, which another process then holds locked
    with closing(sqlite3.connect(path, isolation_level=None)) as holder:
        holder.execute("PRAGMA journal_mode = DELETE")  # out of WAL: the open must wait
        holder.execute("BEGIN EXCLUSIVE")
        log = ThreadedPickLog(path)
        opening = asyncio.create_task(log.open(), name="test-open")
        log.write_session(SessionRecord("s1", 1.0, "(built-in)", "lyapunov"))  # runs after it
        await asyncio.sleep(0.2)  # the loop runs meanwhile
        assert not opening.done()
        holder.execute("ROLLBACK")
    assert await opening is log
    await log.aclose()
    with PickLog(path, readonly=True) as reader:
        assert [s.session_id for s in reader.sessions()] == ["s1"]


async def test_a_threaded_log_that_cannot_open_raises_and_stops_its_thread(
    tmp_path: Path,
) -> None:
    path = tmp_path / "picks.db"
    path.write_text("not a database, " * 100)
    log = ThreadedPickLog(path)
    with pytest.raises(PickLogError, match="not a pick log"):
        async with log:
            pytest.fail("opened a file that is not a pick log")
    assert not [t for t in threading.enumerate() if t.name.startswith("picklog")]
    with pytest.raises(PickLogError, match="closed"):
        log.write_pick(make_record("late"))


_WRITER = textwrap.dedent(
    """
    import sys
    from harvestd.picklog import PickLog
    from harvestd.records import PickRecord, Trace

    log = PickLog(sys.argv[1], synchronous=sys.argv[2])
    trace = Trace()
    for k in range(400):
        trace.append(k * 0.005, mouth=(0.9, 0.1, 0.2), ref_yz=(0.1, 0.2),
                     joints=(0.1, -0.05, 0.3), w_pan=0.3, w_tilt=-0.1)
    i = 0
    while True:
        log.write_pick(PickRecord(f"p{i}", "s", float(i), "picked", trace=trace,
                                  phases_s={"approach": 2.0}))
        i += 1
        print(i, flush=True)  # after the commit: i rows are committed
    """
)


@pytest.mark.parametrize("synchronous", ["normal", "full"])
def test_kill_9_loses_no_committed_row(tmp_path: Path, synchronous: str) -> None:
    path = tmp_path / "picks.db"
    child = subprocess.Popen(
        [sys.executable, "-c", _WRITER, str(path), synchronous],
        stdout=subprocess.PIPE,
        text=True,
    )
    assert child.stdout is not None
    seen = 0
    try:
        for line in child.stdout:
            seen = int(line)
            if seen >= 200:
                break
    finally:
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=10)
    # The child went on committing until the signal: the pipe holds what it reported since.
    # Each "N\n" is one write, so a line is there whole or not at all.
    reported = [int(line) for line in child.stdout.read().split()]
    child.stdout.close()
    committed = max([seen, *reported])
    assert child.returncode == -signal.SIGKILL
    assert seen >= 200
    conn = sqlite3.connect(path)
    try:
        assert conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        (rows,) = conn.execute("SELECT count(*) FROM picks").fetchone()
    finally:
        conn.close()
    # Every row the child reported committed is there; it may have committed one more after
    # its last report.
    assert committed <= rows <= committed + 1
    with PickLog(path, readonly=True) as log:
        assert log.pick(f"p{committed - 1}").trace is not None


def test_one_writer_per_log_a_second_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "picks.db"
    with PickLog(path):
        with pytest.raises(PickLogError, match="another harvestd writes to this pick log"):
            PickLog(path)
        with PickLog(path, readonly=True) as reader:  # readers are welcome
            assert reader.sessions() == []
    with PickLog(path) as again:  # the lock goes with the writer
        again.write_pick(make_record("after"))


def test_an_empty_file_is_refused_not_turned_into_a_log(tmp_path: Path) -> None:
    path = tmp_path / "empty.db"
    path.touch()
    with pytest.raises(PickLogError, match="not a pick log"):
        PickLog(path)
    assert path.stat().st_size == 0


def test_a_new_log_is_not_world_readable_under_a_permissive_umask(tmp_path: Path) -> None:
    path = tmp_path / "state" / "picks.db"
    old = os.umask(0)
    try:
        with PickLog(path) as log:
            log.write_pick(make_record("p1"))
            modes = {p.name: stat.S_IMODE(p.stat().st_mode) for p in path.parent.iterdir()}
    finally:
        os.umask(old)
    assert stat.S_IMODE(path.parent.stat().st_mode) == 0o750
    assert modes == {
        "picks.db": 0o640,
        "picks.db-wal": 0o640,
        "picks.db-shm": 0o640,
        "picks.db.lock": 0o640,
    }


async def test_a_commit_held_up_by_another_process_is_retried(tmp_path: Path) -> None:
    path = tmp_path / "picks.db"
    PickLog(path).close()
    async with ThreadedPickLog(path, busy_timeout_ms=50) as log:
        with closing(sqlite3.connect(path, isolation_level=None)) as holder:
            holder.execute("BEGIN IMMEDIATE")  # the write lock, as a long report might hold it
            committing = asyncio.create_task(log.commit_pick(make_record("p1")), name="commit")
            await asyncio.sleep(0.3)  # past SQLite's own wait: a retry is pending
            assert not committing.done()
            holder.execute("ROLLBACK")
        await committing
    with PickLog(path, readonly=True) as reader:
        assert [r.pick_id for r in reader.picks()] == ["p1"]


async def test_a_commit_that_cannot_be_made_is_an_error_not_an_ok(tmp_path: Path) -> None:
    path = tmp_path / "picks.db"
    PickLog(path).close()
    async with ThreadedPickLog(path, busy_timeout_ms=20) as log:
        with closing(sqlite3.connect(path, isolation_level=None)) as holder:
            holder.execute("BEGIN IMMEDIATE")
            with pytest.raises(PickLogError, match="locked"):
                await log.commit_pick(make_record("p1"))
            holder.execute("ROLLBACK")
