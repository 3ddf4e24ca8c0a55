"""A campaign table's figures against its dimensions, with confidence intervals over seeds.

Pure: rows in (the dicts of ``table.read_table``), numbers out. A point of a dimension is one of
its values: each seed's runs at that value are averaged first (over the other dimensions), and
the point is the mean of those per-seed means with its 95 % confidence interval (Student's t,
n - 1 degrees of freedom, n the seeds that measured it; none for one seed).
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

from scipy import stats as scipy_stats

from harvestd.campaign.table import AXIS_PREFIX

# The figures a report shows, by column: the success rate and the true error (mean, mm).
FIGURES = {"success_rate": "success rate", "true_error_mm.mean": "true error mean (mm)"}
# Columns that are dimensions when they vary: the control law and the fault set.
_OPTIONAL_DIMENSIONS = ("law", "fault_set")


@dataclass(frozen=True, slots=True)
class Estimate:
    """The mean of per-seed means, its 95 % half-width (None for fewer than 2) and n."""

    mean: float | None
    ci95: float | None
    seeds: int


@dataclass(frozen=True, slots=True)
class Point:
    """One value of a dimension: its runs and each figure's estimate."""

    value: Any
    runs: int
    figures: dict[str, Estimate]


def estimate(values: Sequence[float]) -> Estimate:
    """Mean and 95 % confidence half-width of ``values`` (one per seed)."""
    n = len(values)
    if n == 0:
        return Estimate(None, None, 0)
    mean = statistics.fmean(values)
    if n < 2:
        return Estimate(mean, None, 1)
    t = float(scipy_stats.t.ppf(0.975, n - 1))
    return Estimate(mean, t * statistics.stdev(values) / math.sqrt(n), n)


def dimensions(rows: Sequence[dict[str, Any]], axes: Sequence[str]) -> list[str]:
    """The columns the sweep varies: every axis, and the law and fault set if they vary."""
    out = [f"{AXIS_PREFIX}{name}" for name in axes]
    out += [c for c in _OPTIONAL_DIMENSIONS if len({r.get(c) for r in rows}) > 1]
    return out


def label(column: str) -> str:
    """A dimension's name for people: the axis's name, or the column's."""
    return column.removeprefix(AXIS_PREFIX)


def _sorted_values(values: Iterable[Any]) -> list[Any]:
    distinct = list(dict.fromkeys(values))
    try:
        return sorted(distinct)
    except TypeError:  # values of mixed kinds: in the order the sweep ran them
        return distinct


def _seed_means(rows: Iterable[dict[str, Any]], figure: str) -> list[float]:
    """Each seed's mean of ``figure`` over ``rows`` (runs that did not measure it left out)."""
    by_seed: dict[Any, list[float]] = {}
    for r in rows:
        value = r.get(figure)
        if value is not None and math.isfinite(value):
            by_seed.setdefault(r["seed"], []).append(float(value))
    return [statistics.fmean(v) for _, v in sorted(by_seed.items())]


def along(rows: Sequence[dict[str, Any]], column: str) -> list[Point]:
    """Each value of the dimension ``column``, in order, with every figure's estimate."""
    points = []
    for value in _sorted_values(r[column] for r in rows):
        chosen = [r for r in rows if r[column] == value]
        figures = {f: estimate(_seed_means(chosen, f)) for f in FIGURES}
        points.append(Point(value, len(chosen), figures))
    return points


@dataclass(frozen=True, slots=True)
class Grid:
    """A figure over two dimensions: ``means[i][j]`` at ``rows_values[i]``, ``columns_values[j]``
    (None where no run measured it)."""

    row: str
    column: str
    figure: str
    row_values: list[Any]
    column_values: list[Any]
    means: list[list[float | None]]


def grid(rows: Sequence[dict[str, Any]], row: str, column: str, figure: str) -> Grid:
    """``figure``'s mean over seeds at each pair of values of two dimensions."""
    rv = _sorted_values(r[row] for r in rows)
    cv = _sorted_values(r[column] for r in rows)
    means = [
        [
            estimate(_seed_means((r for r in rows if r[row] == a and r[column] == b), figure)).mean
            for b in cv
        ]
        for a in rv
    ]
    return Grid(row, column, figure, rv, cv, means)
