"""The campaign's table: one row per run, written as Parquet (pyarrow).

A row holds the run's place in the sweep (``run``, ``axis.NAME`` for each axis, ``fault_set``,
``picks``), every figure of its ``harvestd sim --json`` summary flattened with dots
(``true_error_mm.yz.p95``, ``outcomes.picked``; ``faults`` stays a list) and the run's ``key``
and ``code_version``. The file's metadata names the axes, so a report can tell the sweep's
dimensions from its figures.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from harvestd.campaign.spec import Run

AXIS_PREFIX = "axis."
_META_KEY = b"harvestd.campaign"


def flatten(value: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """A nested summary as one level: ``{"a": {"b": 1}}`` -> ``{"a.b": 1}``; lists kept."""
    out: dict[str, Any] = {}
    for key, item in value.items():
        name = f"{prefix}{key}"
        if isinstance(item, Mapping):
            out.update(flatten(item, f"{name}."))
        else:
            out[name] = item
    return out


def row(run: Run, key: str, code_version: str, summary: Mapping[str, Any]) -> dict[str, Any]:
    """The table's row of one finished run."""
    return {
        "run": run.index,
        **{f"{AXIS_PREFIX}{name}": value for name, value in run.axes},
        "fault_set": run.fault_label,
        "picks": run.picks,
        **flatten(summary),
        "key": key,
        "code_version": code_version,
    }


@dataclass(frozen=True, slots=True)
class CampaignTable:
    """A table read back: its rows (in run order), the axes' names and the spec it came from."""

    rows: list[dict[str, Any]]
    axes: tuple[str, ...]
    spec: str


def _column(values: list[Any]) -> pa.Array[Any]:
    try:
        array: pa.Array[Any] = pa.array(values)
    except (pa.ArrowInvalid, pa.ArrowTypeError):  # an axis of mixed kinds: its values as text
        return pa.array([None if v is None else json.dumps(v) for v in values], pa.string())
    if pa.types.is_null(array.type):  # a figure with nothing to be computed in every run
        nulls: pa.Array[Any] = pa.nulls(len(values), pa.float64())
        return nulls
    return array


def write_table(
    path: str | Path, rows: Sequence[Mapping[str, Any]], axes: Sequence[str], spec: str
) -> None:
    """Write ``rows`` (every row with the same columns) to the Parquet file ``path``."""
    names = list(rows[0]) if rows else ["run"]
    columns = {name: _column([r.get(name) for r in rows]) for name in names}
    meta = {"axes": list(axes), "spec": spec}
    table = pa.table(columns).replace_schema_metadata({_META_KEY: json.dumps(meta).encode()})
    pq.write_table(table, path)


def read_table(path: str | Path) -> CampaignTable:
    """A campaign table written by ``write_table``; ValueError if the file is not one."""
    table = pq.read_table(path)
    raw = (table.schema.metadata or {}).get(_META_KEY)
    if raw is None:
        raise ValueError(f"{path}: not a campaign table (no {_META_KEY.decode()} metadata)")
    meta = json.loads(raw)
    rows = sorted(table.to_pylist(), key=lambda r: int(r["run"]))
    return CampaignTable(rows, tuple(meta["axes"]), str(meta["spec"]))
