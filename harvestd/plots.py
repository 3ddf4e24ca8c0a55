"""Figures of the pick log as PNG files (matplotlib, the ``plot`` extra; Agg canvas, no display).

Import this module only when a figure is asked for: importing it imports matplotlib.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import BinaryIO

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from harvestd.records import PickRecord
from harvestd.report import Report, moved

Target = str | Path | BinaryIO  # a file name, or a binary file open for writing


def _save(fig: Figure, target: Target) -> None:
    FigureCanvasAgg(fig)  # attaches itself: savefig renders with Agg, whatever the rcParams say
    fig.savefig(target, dpi=100, format="png")


def plot_report(records: Sequence[PickRecord], report: Report, target: Target) -> None:
    """Outcomes, cycle-time histogram, mean phase durations and approach-error histogram."""
    fig = Figure(figsize=(11, 8), layout="constrained")
    (ax_out, ax_cycle), (ax_phase, ax_err) = fig.subplots(2, 2)
    rate = "-" if report.success_rate is None else f"{100 * report.success_rate:.1f} %"
    fig.suptitle(f"{report.picks_attempted} attempts, {report.picked} picked ({rate})")

    kinds = list(report.outcomes)
    ax_out.bar(kinds, [report.outcomes[k] for k in kinds], color="tab:blue")
    ax_out.set_title("outcomes")
    ax_out.set_ylabel("attempts")
    ax_out.tick_params(axis="x", labelrotation=30)

    cycles = [r.cycle_s for r in records if moved(r)]  # the attempts report.cycle_s covers
    if cycles:
        ax_cycle.hist(cycles, bins=min(30, max(5, len(cycles) // 3)), color="tab:green")
        for value, label in ((report.cycle_s.mean, "mean"), (report.cycle_s.p95, "p95")):
            if value is not None:
                ax_cycle.axvline(value, color="k", linestyle="--" if label == "p95" else "-")
                ax_cycle.annotate(f"{label} {value:.2f} s", (value, 0), rotation=90, va="bottom")
    ax_cycle.set_title("cycle time of attempts that moved the arm")
    ax_cycle.set_xlabel("s")
    ax_cycle.set_ylabel("attempts")

    phases = [p for p, v in report.phases_s.items() if v is not None]
    ax_phase.barh(phases, [report.phases_s[p] or 0.0 for p in phases], color="tab:orange")
    ax_phase.invert_yaxis()
    ax_phase.set_title("mean phase duration")
    ax_phase.set_xlabel("s")

    bins = report.approach_error_mm.bins
    if bins:
        ax_err.bar(
            [b.lo_mm for b in bins],
            [b.count for b in bins],
            width=report.approach_error_mm.bin_mm,
            align="edge",
            color="tab:red",
            edgecolor="k",
        )
    ax_err.set_title("approach error")
    ax_err.set_xlabel("mm")
    ax_err.set_ylabel("attempts")
    _save(fig, target)


def plot_trace(record: PickRecord, target: Target) -> None:
    """A pick's tracking: y and z of the tube mouth against the quintic reference (metres, base
    frame) and the pan and tilt velocity commands (rad/s), over the approach's time."""
    trace = record.trace
    if trace is None:
        raise ValueError(f"pick {record.pick_id} has no trace")
    t0 = trace.t_s[0] if trace.t_s else 0.0
    t = [v - t0 for v in trace.t_s]
    fig = Figure(figsize=(8, 9), layout="constrained")
    ax_y, ax_z, ax_w = fig.subplots(3, 1, sharex=True)
    error = "-" if record.approach_error_m is None else f"{1000 * record.approach_error_m:.1f} mm"
    fig.suptitle(f"pick {record.pick_id}: {record.outcome}, approach error {error}")
    ax_y.plot(t, trace.y_m, label="y")
    ax_y.plot(t, trace.y_ref_m, "--", label="y_r")
    ax_y.set_ylabel("y (m)")
    ax_z.plot(t, trace.z_m, label="z")
    ax_z.plot(t, trace.z_ref_m, "--", label="z_r")
    ax_z.set_ylabel("z (m)")
    ax_w.plot(t, trace.pan_rad_s, label="pan")
    ax_w.plot(t, trace.tilt_rad_s, label="tilt")
    ax_w.set_ylabel("joint velocity (rad/s)")
    ax_w.set_xlabel("time since approach start (s)")
    for ax in (ax_y, ax_z, ax_w):
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best")
    _save(fig, target)
