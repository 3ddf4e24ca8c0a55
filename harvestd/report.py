"""Figures of a set of pick attempts: success rate, cycle time, phases, approach error, outcomes.

Pure functions over ``PickRecord`` lists (from the pick log, or a simulated harvest in memory).
This is the one implementation: ``harvestd report`` prints it, ``harvestd sim --json`` gives a
compact view of it (``harvestd.summary``). Definitions, so the numbers mean one thing everywhere:

- ``success_rate`` = picked / attempts, over every attempt row (refused targets included); None
  when there is no attempt.
- ``cycle_s``: over every attempt that moved (an approach began), whatever its outcome, retries
  included (a record's phases add up all its tries): the honest time the harvest spent on each
  attempt. Refused targets did not move and are left out. Percentiles interpolate linearly
  between order statistics (numpy's default).
- ``harvest_s_per_picked``: the sum of those cycle times / picked (None when nothing was picked):
  what one apple in the bin cost, failures paid for.
- ``phases_s``: each phase's mean over the attempts that ran it, whatever their outcome (a
  harvest detects once per survey, so not every attempt has a detect phase).
- ``detach_s``: the detach phase's distribution over the attempts that ran it (all its tries
  added), whatever their outcome: a pressure detach ends when the apple comes off, so its
  spread is the stems'.
- ``faults``: the reasons of the attempts that ended in a fault or a state timeout, by count (a
  refused target or an operator's stop is an outcome, not a fault).
- ``approach_error_mm``, measured (the robot's belief): the tube mouth by forward kinematics of
  the counted pulses (backlash-corrected) and the carriage's reading, against the target, at
  the end of the approach; over every attempt that measured one, whatever its outcome; the
  histogram has half-open bins ``[lo, hi)`` of ``bin_mm`` from 0 mm.
- ``true_error_mm`` and ``tube_to_apple_mm``, true (the plant; simulation only, ``truth.py``
  defines them): over every attempt that has them, whatever its outcome, each in all and split
  into ``yz`` (pan and tilt) and ``x`` (the carriage). A log of the real robot has none (n 0).
- ``marker_error_mm``, measured by the end-effector's marker (``pick.measure``: check or
  correct; the real robot's as the simulator's): the tube mouth by the camera to the target
  after the approach, before any correction; over every attempt that has it, in all, ``yz``
  and ``x``.
- ``phases_s`` also has ``home_check`` (the marker seen at home before a pick, where the arm
  has moved since the last check) and ``marker`` (the marker check, and the correction move)
  when any attempt ran them.
- ``picked_within_20mm``: the share of picked attempts within the tube's ~2 cm tolerance: by
  their tube-to-apple error where it is known, else by their measured approach error.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np

from harvestd.records import OPTIONAL_PHASES, OUTCOMES, PHASES, Miss, PickRecord

# Outcomes whose ``fault`` is a fault's reason (a refused target's or a stop's is not).
FAULT_OUTCOMES = ("fault", "timeout")
# The vacuum tube tolerates about 2 cm of approach error (paper, Section II).
TUBE_TOLERANCE_M = 0.02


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
class MissFigures:
    """A true figure over the attempts that have it, millimetres: in all, (y, z) and x."""

    total: Distribution
    yz: Distribution
    x: Distribution

    @classmethod
    def of(cls, misses: Sequence[Miss]) -> MissFigures:
        def mm(values: Sequence[float]) -> Distribution:
            return Distribution.of([v * 1000.0 for v in values])

        return cls(
            mm([m.total_m for m in misses]),
            mm([m.yz_m for m in misses]),
            mm([m.x_m for m in misses]),
        )


@dataclass(frozen=True, slots=True)
class Report:
    picks_attempted: int
    picked: int
    success_rate: float | None
    outcomes: dict[str, int]
    faults: dict[str, int]
    cycle_s: Distribution
    harvest_s_per_picked: float | None
    phases_s: dict[str, float | None]
    detach_s: Distribution
    approach_error_mm: ErrorHistogram
    true_error_mm: MissFigures
    tube_to_apple_mm: MissFigures
    marker_error_mm: MissFigures
    picked_within_20mm: float | None = None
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


def moved(record: PickRecord) -> bool:
    """Whether the attempt moved the arm (its approach began): it counts in ``cycle_s``."""
    return "approach" in record.phases_s


def pick_error_m(record: PickRecord) -> float | None:
    """The error a pick is judged by against the tube's tolerance: the true tube-to-apple error
    where the plant told it, else the measured approach error (None: neither)."""
    if record.tube_to_apple is not None:
        return record.tube_to_apple.total_m
    return record.approach_error_m


def summarize(records: Sequence[PickRecord], *, bin_mm: float = 2.0, sessions: int = 0) -> Report:
    """The figures of ``records`` (see the module docstring for what each one covers)."""
    picked = [r for r in records if r.outcome == "picked"]
    cycles = [r.cycle_s for r in records if moved(r)]
    picked_errors = [e for e in map(pick_error_m, picked) if e is not None]
    by_outcome = Counter(r.outcome for r in records)
    faults = Counter(r.fault for r in records if r.fault and r.outcome in FAULT_OUTCOMES)
    phases: dict[str, float | None] = {}
    extra = [p for p in OPTIONAL_PHASES if any(p in r.phases_s for r in records)]  # when run
    for phase in (*PHASES, *extra):
        durations = [r.phases_s[phase] for r in records if phase in r.phases_s]
        phases[phase] = float(np.mean(durations)) if durations else None
    errors_mm = [r.approach_error_m * 1000.0 for r in records if r.approach_error_m is not None]
    times = [r.wall_time for r in records]
    return Report(
        picks_attempted=len(records),
        picked=len(picked),
        success_rate=len(picked) / len(records) if records else None,
        outcomes={outcome: by_outcome.get(outcome, 0) for outcome in OUTCOMES},
        faults=dict(faults.most_common()),
        cycle_s=Distribution.of(cycles),
        harvest_s_per_picked=sum(cycles) / len(picked) if picked else None,
        phases_s=phases,
        detach_s=Distribution.of([r.phases_s["detach"] for r in records if "detach" in r.phases_s]),
        approach_error_mm=ErrorHistogram(
            Distribution.of(errors_mm), bin_mm, histogram(errors_mm, bin_mm)
        ),
        true_error_mm=MissFigures.of([r.true_error for r in records if r.true_error]),
        tube_to_apple_mm=MissFigures.of([r.tube_to_apple for r in records if r.tube_to_apple]),
        marker_error_mm=MissFigures.of([r.marker_error for r in records if r.marker_error]),
        picked_within_20mm=(
            sum(e < TUBE_TOLERANCE_M for e in picked_errors) / len(picked_errors)
            if picked_errors
            else None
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


def _mm(d: Distribution) -> str:
    return (
        f"mean {_fmt(d.mean, 'mm', digits=1)}   p95 {_fmt(d.p95, 'mm', digits=1)}   "
        f"max {_fmt(d.max, 'mm', digits=1)}"
    )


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
        f"cycle (attempts that moved, n={c.n})   mean {_fmt(c.mean, 's')}   "
        f"p50 {_fmt(c.p50, 's')}   p95 {_fmt(c.p95, 's')}   max {_fmt(c.max, 's')}"
    )
    lines.append(f"harvest time per picked apple   {_fmt(report.harvest_s_per_picked, 's')}")
    lines.append("phases (mean over the attempts that ran them)")
    for phase, mean in report.phases_s.items():
        lines.append(f"  {phase:<9}{_fmt(mean, 's', digits=3):>10}")
    d = report.detach_s
    lines.append(
        f"detach (n={d.n})   mean {_fmt(d.mean, 's')}   p50 {_fmt(d.p50, 's')}   "
        f"p95 {_fmt(d.p95, 's')}   max {_fmt(d.max, 's')}"
    )
    e = report.approach_error_mm
    lines.append(f"approach error, measured: the robot's belief (n={e.stats.n})   {_mm(e.stats)}")
    for name, figure in (
        ("true error, the plant's: mouth at rest to target", report.true_error_mm),
        ("tube to apple, the plant's: at the detach", report.tube_to_apple_mm),
        ("marker error, by the camera: mouth to target", report.marker_error_mm),
    ):
        if figure.total.n:
            lines.append(
                f"{name} (n={figure.total.n})   {_mm(figure.total)}   "
                f"yz max {_fmt(figure.yz.max, 'mm', digits=1)}   "
                f"x max {_fmt(figure.x.max, 'mm', digits=1)}"
            )
    lines.append(
        f"picked within 20 mm {_fmt(report.picked_within_20mm, '%', 100.0, 1)} (of the apple "
        "where the plant's truth is known, else of the target as measured)"
    )
    top = max((b.count for b in e.bins), default=0)
    for b in e.bins:
        bar = "#" * (round(width * b.count / top) if top else 0)
        lines.append(f"  [{b.lo_mm:5.1f}, {b.hi_mm:5.1f}) mm {b.count:5d} {bar}")
    return "\n".join(lines)
