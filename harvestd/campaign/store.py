"""Finished runs, kept by key in SQLite as each one finishes: a campaign stopped at any point
and started again recomputes only the runs that had not finished.

A run's key is the SHA-256 of its whole configuration, its picks and the code version
(``run_key``): the same run of the same code has the same key in any campaign, so campaigns
sharing a results file share their runs too.
"""

from __future__ import annotations

import hashlib
import json
import sqlite3
import time
from collections.abc import Iterable
from pathlib import Path
from types import TracebackType
from typing import Any, Self

_SCHEMA = """
CREATE TABLE IF NOT EXISTS runs (
    key TEXT PRIMARY KEY,
    code_version TEXT NOT NULL,
    picks INTEGER NOT NULL,
    config TEXT NOT NULL,
    summary TEXT NOT NULL,
    finished_utc TEXT NOT NULL
)
"""


def run_key(config_json: str, picks: int, code_version: str) -> str:
    """The run's key: what it runs (configuration, picks) and the code that runs it."""
    canonical = json.dumps(
        {"config": json.loads(config_json), "picks": picks, "code_version": code_version},
        sort_keys=True,
        separators=(",", ":"),
    )
    return hashlib.sha256(canonical.encode()).hexdigest()


class ResultStore:
    """The results file. ``with ResultStore(path) as store``: ``finished(keys)``, ``put(...)``."""

    def __init__(self, path: str | Path) -> None:
        self._db = sqlite3.connect(path)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute(_SCHEMA)
        self._db.commit()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def close(self) -> None:
        self._db.close()

    def finished(self, keys: Iterable[str]) -> dict[str, dict[str, Any]]:
        """The summaries of those of ``keys`` that have finished."""
        wanted = list(dict.fromkeys(keys))
        out: dict[str, dict[str, Any]] = {}
        for start in range(0, len(wanted), 500):  # SQLite's limit on bound parameters
            chunk = wanted[start : start + 500]
            marks = ",".join("?" * len(chunk))
            query = f"SELECT key, summary FROM runs WHERE key IN ({marks})"
            for key, summary in self._db.execute(query, chunk):
                out[key] = json.loads(summary)
        return out

    def put(
        self, key: str, code_version: str, picks: int, config_json: str, summary: dict[str, Any]
    ) -> None:
        """Keep a finished run (committed at once: a crash after this loses nothing)."""
        finished = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
        self._db.execute(
            "INSERT OR REPLACE INTO runs VALUES (?, ?, ?, ?, ?, ?)",
            (key, code_version, picks, config_json, json.dumps(summary), finished),
        )
        self._db.commit()
