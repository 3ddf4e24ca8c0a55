"""Figures of a set of pick attempts: success rate, cycle time, phases, approach error, outcomes.

Pure functions over ``PickRecord`` lists (from the pick log, or a simulated harvest in memory).
Definitions, so the numbers mean one thing everywhere:

- ``success_rate`` = picked / attempts, over every attempt row (refused targets included).
- ``cycle_s`` and ``phases_s``: over the attempts that ended ``picked`` (a successful cycle), so
  the phase means add up to the mean cycle. Percentiles interpolate linearly between order
  statistics (numpy's default).
- ``approach_error_mm``: over every attempt that measured one, whatever its outcome; the histogram
  has half-open bins ``[lo, hi)`` of ``bin_mm`` from 0 mm.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np

from harvestd.records import OUTCOMES, PHASES, PickRecord


@dataclass(frozen=True, slots=True)
class Distribution:
    """Summary of a sample, in the unit of the field that holds it."""

    n: int
    mean: float | None
    p50: float | None
    p95: float | None
    min: float | None
    max: float | None

    @classmethod
    def of(cls, values: Sequence[float]) -> Distribution:
        if not values:
            return cls(0, None, None, None, None, None)
        a = np.asarray(values, dtype=float)
        p50, p95 = np.percentile(a, [50.0, 95.0])
        return cls(len(a), float(a.mean()), float(p50), float(p95), float(a.min()), float(a.max()))


@dataclass(frozen=True, slots=True)
class Bin:
    lo_mm: float
    hi_mm: float
    count: int


@dataclass(frozen=True, slots=True)
class ErrorHistogram:
    """Approach error of the tube mouth to the target, millimetres."""

    stats: Distribution
    bin_mm: float
    bins: tuple[Bin, ...]


@dataclass(frozen=True, slots=True)
class Report:
    picks_attempted: int
    picked: int
    success_rate: float | None
    outcomes: dict[str, int]
    faults: dict[str, int]
    cycle_s: Distribution
    phases_s: dict[str, float | None]
    approach_error_mm: ErrorHistogram
    sessions: int = 0
    first_wall_time: float | None = None
    last_wall_time: float | None = None


def histogram(values_mm: Sequence[float], bin_mm: float) -> tuple[Bin, ...]:
    """Counts in ``[k*bin_mm, (k+1)*bin_mm)`` from 0 up to the bin holding the largest value."""
    if bin_mm <= 0.0 or not math.isfinite(bin_mm):
        raise ValueError(f"bin width must be a positive number of mm, got {bin_mm}")
    if not values_mm:
        return ()
    counts = Counter(int(max(v, 0.0) // bin_mm) for v in values_mm)
    return tuple(
        Bin(k * bin_mm, (k + 1) * bin_mm, counts.get(k, 0)) for k in range(max(counts) + 1)
    )


def summarize(records: Sequence[PickRecord], *, bin_mm: float = 2.0, sessions: int = 0) -> Report:
    """The figures of ``records`` (see the module docstring for what each one covers)."""
    picked = [r for r in records if r.outcome == "picked"]
    by_outcome = Counter(r.outcome for r in records)
    faults = Counter(r.fault for r in records if r.fault)
    phases: dict[str, float | None] = {}
    for phase in PHASES:
        durations = [r.phases_s[phase] for r in picked if phase in r.phases_s]
        phases[phase] = float(np.mean(durations)) if durations else None
    errors_mm = [r.approach_error_m * 1000.0 for r in records if r.approach_error_m is not None]
    times = [r.wall_time for r in records]
    return Report(
        picks_attempted=len(records),
        picked=len(picked),
        success_rate=len(picked) / len(records) if records else None,
        outcomes={outcome: by_outcome.get(outcome, 0) for outcome in OUTCOMES},
        faults=dict(faults.most_common()),
        cycle_s=Distribution.of([r.cycle_s for r in picked]),
        phases_s=phases,
        approach_error_mm=ErrorHistogram(
            Distribution.of(errors_mm), bin_mm, histogram(errors_mm, bin_mm)
        ),
        sessions=sessions,
        first_wall_time=min(times) if times else None,
        last_wall_time=max(times) if times else None,
    )


def to_json(report: Report) -> dict[str, object]:
    """The report as one JSON-ready object."""
    return asdict(report)


def _fmt(value: float | None, unit: str, scale: float = 1.0, digits: int = 2) -> str:
    return "-" if value is None else f"{value * scale:.{digits}f} {unit}"


def format_text(report: Report, *, width: int = 40) -> str:
    """The report as a few aligned lines for a terminal."""
    lines: list[str] = []
    rate = _fmt(report.success_rate, "%", 100.0, 1)
    lines.append(
        f"attempts {report.picks_attempted}   picked {report.picked}   success {rate}"
        + (f"   sessions {report.sessions}" if report.sessions else "")
    )
    lines.append("outcomes   " + "  ".join(f"{k} {v}" for k, v in report.outcomes.items()))
    if report.faults:
        lines.append("faults     " + "  ".join(f"{k} {v}" for k, v in report.faults.items()))
    c = report.cycle_s
    lines.append(
        f"cycle (picked, n={c.n})   mean {_fmt(c.mean, 's')}   p50 {_fmt(c.p50, 's')}   "
        f"p95 {_fmt(c.p95, 's')}   max {_fmt(c.max, 's')}"
    )
    lines.append("phases (mean, picked)")
    for phase, mean in report.phases_s.items():
        lines.append(f"  {phase:<9}{_fmt(mean, 's', digits=3):>10}")
    e = report.approach_error_mm
    lines.append(
        f"approach error (n={e.stats.n})   mean {_fmt(e.stats.mean, 'mm', digits=1)}   "
        f"p95 {_fmt(e.stats.p95, 'mm', digits=1)}   max {_fmt(e.stats.max, 'mm', digits=1)}"
    )
    top = max((b.count for b in e.bins), default=0)
    for b in e.bins:
        bar = "#" * (round(width * b.count / top) if top else 0)
        lines.append(f"  [{b.lo_mm:5.1f}, {b.hi_mm:5.1f}) mm {b.count:5d} {bar}")
    return "\n".join(lines)
