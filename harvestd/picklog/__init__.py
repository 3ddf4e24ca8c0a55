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

from harvestd.errors import PickLogError
from harvestd.picklog.log import PickLog
from harvestd.picklog.schema import (
    SCHEMA_VERSION,
    Synchronous,
    decode_trace,
    encode_trace,
    pick_row,
    record_from_row,
    session_row,
)
from harvestd.picklog.threaded import ThreadedPickLog

__all__ = [
    "SCHEMA_VERSION",
    "PickLog",
    "PickLogError",
    "Synchronous",
    "ThreadedPickLog",
    "decode_trace",
    "encode_trace",
    "pick_row",
    "record_from_row",
    "session_row",
]
