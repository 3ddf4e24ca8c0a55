"""The pick log's layout: its tables and columns, and records to rows and back (pure)."""

from __future__ import annotations

import json
import math
import sqlite3
import sys
import zlib
from array import array
from typing import Any, Literal, cast

from harvestd.records import (
    OUTCOMES,
    PHASES,
    TRACE_SERIES,
    XYZ,
    Miss,
    Outcome,
    PickRecord,
    SessionRecord,
    Trace,
    miss_fields,
    miss_from,
    trace_from_dict,
)

SCHEMA_VERSION = 5
BUSY_TIMEOUT_MS = 5000  # how long SQLite itself waits for another process's lock
COMMIT_RETRIES = 3
COMMIT_BACKOFF_S = 0.25  # the pause before the first retry, doubled for each next one
_BUSY = (sqlite3.SQLITE_BUSY, sqlite3.SQLITE_LOCKED)
# What a row that cannot be read back raises (a field of the wrong kind, a damaged trace).
_DAMAGED = (ValueError, TypeError, KeyError, zlib.error, OverflowError)
# The series of a trace written by a log of version 2 or older (t, y, z, their references and
# the two velocity commands).
LEGACY_TRACE_SERIES = 7
_FILE_MODE = 0o640
_DIR_MODE = 0o750
# The true figures (simulation only): ``PickRecord.true_error`` and ``tube_to_apple``, metres.
_TRUE_FIGURES = ("true_error", "tube_to_apple")
_TRUE_COLUMNS = tuple(column for name in _TRUE_FIGURES for column in miss_fields(name, None))
# The marker's measured error (``PickRecord.marker_error``, metres).
_MARKER_COLUMNS = tuple(miss_fields("marker_error", None))
# Each step from one version to the next; a log is migrated when it is opened for writing, and
# read as it is when opened read-only.
_MIGRATIONS: dict[int, tuple[str, ...]] = {
    1: ("ALTER TABLE picks ADD COLUMN fault_kind TEXT",),  # 2: faults carry their kind
    # 3: traces carry the mouth's x, the joints and the carriage; a NULL count with a trace is
    # an older trace, of LEGACY_TRACE_SERIES series.
    2: ("ALTER TABLE picks ADD COLUMN trace_series INTEGER",),
    # 4: the true figures of a simulated pick (NULL in an older log, and on the real robot).
    3: tuple(f"ALTER TABLE picks ADD COLUMN {c} REAL" for c in _TRUE_COLUMNS),
    # 5: the error the end-effector's marker measured (NULL in an older log, and unmeasured).
    4: tuple(f"ALTER TABLE picks ADD COLUMN {c} REAL" for c in _MARKER_COLUMNS),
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
    trace_series INTEGER,  -- how many of TRACE_SERIES the trace holds, or NULL (version 3)
    {", ".join(f"{c} REAL" for c in _TRUE_COLUMNS)},  -- the plant's truth, or NULL (version 4)
    {", ".join(f"{c} REAL" for c in _MARKER_COLUMNS)},  -- by the marker, or NULL (version 5)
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
    "trace_series",
    *_TRUE_COLUMNS,
    *_MARKER_COLUMNS,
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


def decode_trace(blob: bytes, series: int = len(TRACE_SERIES)) -> Trace:
    """Inverse of ``encode_trace`` for a blob of the first ``series`` of ``TRACE_SERIES`` (an
    older log's); the series it lacks are NaN. Raises ValueError on a blob that is not one."""
    if not LEGACY_TRACE_SERIES <= series <= len(TRACE_SERIES):
        raise ValueError(f"a trace of {series} series is not one this harvestd reads")
    values = array("d")
    values.frombytes(zlib.decompress(blob))
    if sys.byteorder == "big":
        values.byteswap()
    n, rest = divmod(len(values), series)
    if rest:
        raise ValueError(f"trace blob of {len(values)} values is not {series} series")
    data = {name: values[i * n : (i + 1) * n].tolist() for i, name in enumerate(TRACE_SERIES)}
    return trace_from_dict(data | {name: [math.nan] * n for name in TRACE_SERIES[series:]})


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
        len(TRACE_SERIES) if record.trace is not None else None,
        *miss_fields("true_error", record.true_error).values(),
        *miss_fields("tube_to_apple", record.tube_to_apple).values(),
        *miss_fields("marker_error", record.marker_error).values(),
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
    trace = None
    if with_trace and row["trace"] is not None:
        series = row["trace_series"] if "trace_series" in row.keys() else None  # noqa: SIM118
        trace = decode_trace(row["trace"], series or LEGACY_TRACE_SERIES)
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
        true_error=_miss(row, "true_error"),
        tube_to_apple=_miss(row, "tube_to_apple"),
        marker_error=_miss(row, "marker_error"),
        trace=trace,
    )


def _miss(row: sqlite3.Row, name: str) -> Miss | None:
    """A figure's three columns; None when NULL or absent (a log older than the version that
    added them: 4 for the true figures, 5 for the marker's)."""
    columns = miss_fields(name, None)
    if any(c not in row.keys() for c in columns):  # noqa: SIM118
        return None
    return miss_from(*(row[c] for c in columns))


def session_row(session: SessionRecord) -> tuple[Any, ...]:
    return tuple(getattr(session, name) for name in _SESSION_COLUMNS)
