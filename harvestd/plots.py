"""Figures of the pick log as PNG files (matplotlib, the ``plot`` extra; Agg canvas, no display).

Import this module only when a figure is asked for: importing it imports matplotlib. Units are
the operator's: millimetres, degrees, degrees per second, seconds. A figure of nothing raises
``NothingToPlot`` before any file is written.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import BinaryIO

from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from harvestd.errors import NothingToPlot
from harvestd.records import PickRecord, Trace
from harvestd.report import TUBE_TOLERANCE_M, Report, moved

Target = str | Path | BinaryIO  # a file name, or a binary file open for writing

TOLERANCE_MM = 1000.0 * TUBE_TOLERANCE_M
# Outcome colours: picked, the apple's fault (seal, slip), the robot's, and no attempt at all.
_OUTCOME_COLOUR = {
    "picked": "tab:green",
    "no_seal": "tab:orange",
    "slipped": "tab:orange",
    "timeout": "tab:red",
    "fault": "tab:red",
    "unreachable": "tab:gray",
    "stopped": "tab:gray",
}
_EDGE, _EDGE_WIDTH = "black", 0.6  # every bar is outlined
_MEASURED, _REFERENCE, _TARGET = "-", "--", ":"


def _save(fig: Figure, target: Target) -> None:
    FigureCanvasAgg(fig)  # attaches itself: savefig renders with Agg, whatever the rcParams say
    fig.savefig(target, dpi=100, format="png")


def _titled(ax: Axes, title: str) -> None:
    """The panel's title on the left, so a legend can sit above its right corner."""
    ax.set_title(title, loc="left", fontsize="medium")


def _legend(ax: Axes) -> None:
    """The legend in a row above the panel, off the data, under the panel's title."""
    handles, _ = ax.get_legend_handles_labels()
    ax.set_title(ax.get_title(loc="left"), loc="left", fontsize="medium", pad=17)
    ax.legend(
        loc="lower right",
        bbox_to_anchor=(1.0, 1.0),
        ncols=len(handles),
        frameon=False,
        fontsize="small",
        borderaxespad=0.1,
        handlelength=1.6,
    )


def _counts(ax: Axes, label: str = "attempts") -> None:
    """A count axis: whole numbers only."""
    ax.yaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_ylabel(label)


def _empty(ax: Axes, message: str, *, shared_x: bool = False) -> None:
    """A panel with nothing to draw says why. A panel on the trace's shared time axis keeps its
    time ticks (tick_params is the panel's own; the shared axis's ticks are every panel's)."""
    ax.text(0.5, 0.5, message, transform=ax.transAxes, ha="center", va="center", color="0.4")
    ax.tick_params(left=False, labelleft=False)
    if not shared_x:
        ax.tick_params(bottom=False, labelbottom=False)


def _when(report: Report) -> str:
    if report.first_wall_time is None or report.last_wall_time is None:
        return ""
    first, last = (
        time.strftime("%Y-%m-%d %H:%M", time.localtime(t))
        for t in (report.first_wall_time, report.last_wall_time)
    )
    if first == last:
        return f", {first}"
    return f", {first} to {last[11:] if first[:10] == last[:10] else last}"


def plot_report(records: Sequence[PickRecord], report: Report, target: Target) -> None:
    """Draw ``report_figure`` to ``target`` as a PNG."""
    _save(report_figure(records, report), target)


def report_figure(records: Sequence[PickRecord], report: Report) -> Figure:
    """Outcomes, cycle-time histogram, mean phase durations and approach-error histogram of
    ``records`` (``report`` = ``summarize(records)``); ``NothingToPlot`` if there is none."""
    if not records:
        raise NothingToPlot("no attempts to draw, so no figure is written")
    fig = Figure(figsize=(12, 8.5), layout="constrained")
    (ax_out, ax_cycle), (ax_phase, ax_err) = fig.subplots(2, 2)
    rate = "-" if report.success_rate is None else f"{100 * report.success_rate:.1f} %"
    sessions = f" in {report.sessions} sessions" if report.sessions > 1 else ""
    fig.suptitle(
        f"{report.picks_attempted} attempts{sessions}, {report.picked} picked ({rate})"
        f"{_when(report)}",
        fontsize="large",
    )
    _outcomes(ax_out, report)
    _cycles(ax_cycle, records, report)
    _phases(ax_phase, report)
    _errors(ax_err, report)
    return fig


def _outcomes(ax: Axes, report: Report) -> None:
    kinds = list(report.outcomes)
    bars = ax.bar(
        kinds,
        [report.outcomes[k] for k in kinds],
        color=[_OUTCOME_COLOUR.get(k, "tab:blue") for k in kinds],
        edgecolor=_EDGE,
        linewidth=_EDGE_WIDTH,
    )
    ax.bar_label(bars, padding=2)
    ax.margins(y=0.12)  # room for the labels above the tallest bar
    _titled(ax, "outcomes")
    _counts(ax)
    ax.tick_params(axis="x", labelrotation=25)


def _cycles(ax: Axes, records: Sequence[PickRecord], report: Report) -> None:
    cycles = [r.cycle_s for r in records if moved(r)]  # the attempts report.cycle_s covers
    _titled(ax, f"cycle time ({len(cycles)} attempts moved the arm)")
    if not cycles:
        _empty(ax, "no attempt moved the arm")
        return
    ax.hist(
        cycles,
        bins=min(30, max(5, len(cycles) // 3)),
        color="tab:blue",
        edgecolor=_EDGE,
        linewidth=_EDGE_WIDTH,
    )
    for value, label, style in (
        (report.cycle_s.p50, "p50", "-"),
        (report.cycle_s.p95, "p95", "--"),
    ):
        if value is not None:
            ax.axvline(value, color="black", linestyle=style, label=f"{label} {value:.2f} s")
    _legend(ax)
    ax.set_xlabel("s, from detect to release")
    _counts(ax)


def _phases(ax: Axes, report: Report) -> None:
    phases = [p for p, v in report.phases_s.items() if v is not None]
    _titled(ax, "mean phase duration (over the attempts that ran it)")
    if not phases:
        _empty(ax, "no phase ran")
        return
    values = [report.phases_s[p] or 0.0 for p in phases]
    bars = ax.barh(phases, values, color="tab:purple", edgecolor=_EDGE, linewidth=_EDGE_WIDTH)
    ax.bar_label(
        bars, labels=[f"{v:.3f} s" if v < 0.1 else f"{v:.2f} s" for v in values], padding=3
    )
    ax.invert_yaxis()
    ax.margins(x=0.15)  # room for the labels past the longest bar
    ax.set_xlabel("s")


def _errors(ax: Axes, report: Report) -> None:
    err = report.approach_error_mm
    within = report.picked_within_20mm
    share = (
        "" if within is None else f"; {100 * within:.1f} % of picked within {TOLERANCE_MM:.0f} mm"
    )
    _titled(ax, f"approach error ({err.stats.n} attempts measured it{share})")
    if not err.bins:
        _empty(ax, "no attempt measured an approach error")
        return
    ax.bar(
        [b.lo_mm for b in err.bins],
        [b.count for b in err.bins],
        width=err.bin_mm,
        align="edge",
        color="tab:blue",
        edgecolor=_EDGE,
        linewidth=_EDGE_WIDTH,
    )
    ax.axvline(
        TOLERANCE_MM,
        color="tab:red",
        linestyle="--",
        label=f"tube's tolerance {TOLERANCE_MM:.0f} mm",
    )
    if err.stats.p95 is not None:
        ax.axvline(err.stats.p95, color="black", linestyle=":", label=f"p95 {err.stats.p95:.1f} mm")
    ax.set_xlim(0.0, max(err.bins[-1].hi_mm, TOLERANCE_MM + err.bin_mm))
    _legend(ax)
    ax.set_xlabel(f"mm, tube mouth to target at the approach's end ({err.bin_mm:g} mm bins)")
    _counts(ax)


# --- one pick's tracking --------------------------------------------------------------------


def _recorded(values: Sequence[float]) -> bool:
    """Whether a series was recorded (an older log's trace has NaN for the series it lacks)."""
    return any(not math.isnan(v) for v in values)


def _mm(values: Sequence[float]) -> list[float]:
    return [1000.0 * v for v in values]


def _deg(values: Sequence[float]) -> list[float]:
    return [math.degrees(v) for v in values]


def _not_recorded(ax: Axes) -> None:
    _empty(ax, "not in this trace (written before pick log version 3)", shared_x=True)


def _target_error_mm(
    trace: Trace, target: tuple[float, float, float]
) -> tuple[list[float], list[float], list[float]]:
    """The tube mouth's distance to ``target`` (base frame) each tick, mm: the whole, its (y, z)
    part (pan and tilt) and its x part (along the carriage)."""
    tx, ty, tz = target
    yz = [1000.0 * math.hypot(y - ty, z - tz) for y, z in zip(trace.y_m, trace.z_m, strict=True)]
    x = [1000.0 * abs(v - tx) for v in trace.x_m]
    return [math.hypot(a, b) for a, b in zip(x, yz, strict=True)], yz, x


def plot_trace(record: PickRecord, target: Target) -> None:
    """Draw ``trace_figure`` to ``target`` as a PNG."""
    _save(trace_figure(record), target)


def trace_figure(record: PickRecord) -> Figure:
    """A pick's approach, tick by tick: the tube mouth's y and z against the quintic reference
    (mm), its distance to the target (mm), pan and tilt (deg), the carriage (mm) and the pan and
    tilt velocity commands (deg/s); ``NothingToPlot`` if the record has no trace."""
    trace = record.trace
    if trace is None or not trace.t_s:
        raise NothingToPlot(f"pick {record.pick_id!r} has no trace saved")
    t0 = trace.t_s[0]
    t = [v - t0 for v in trace.t_s]
    fig = Figure(figsize=(13, 9.5), layout="constrained")
    axes = fig.subplots(3, 2, sharex=True)
    (ax_y, ax_joint), (ax_z, ax_carriage), (ax_err, ax_w) = axes
    error = "-" if record.approach_error_m is None else f"{1000 * record.approach_error_m:.1f} mm"
    fig.suptitle(
        f"pick {record.pick_id}, attempt {record.attempt}: {record.outcome}, "
        f"approach error {error}  ({record.law}, {len(t)} ticks)",
        fontsize="large",
    )
    targets = record.joints_target  # pan_deg, tilt_deg, prismatic_m
    goal = record.target_base_m

    for ax, name, measured, reference, index in (
        (ax_y, "y", trace.y_m, trace.y_ref_m, 1),
        (ax_z, "z", trace.z_m, trace.z_ref_m, 2),
    ):
        _titled(ax, f"tube mouth {name}")
        ax.plot(t, _mm(measured), _MEASURED, color="tab:blue", label=name)
        ax.plot(t, _mm(reference), _REFERENCE, color="black", label="reference")
        if goal is not None:
            ax.axhline(1000.0 * goal[index], linestyle=_TARGET, color="tab:red", label="target")
        ax.set_ylabel(f"{name} (mm, base frame)")
        _legend(ax)

    _titled(ax_err, "tube mouth to target")
    if goal is None:
        _empty(ax_err, "no target in the record", shared_x=True)
    elif not _recorded(trace.x_m):
        _not_recorded(ax_err)
    else:
        whole, yz, x = _target_error_mm(trace, goal)
        # The whole wide and pale beneath its parts, which it follows where one dominates.
        ax_err.plot(
            t,
            whole,
            color="black",
            linewidth=3,
            alpha=0.3,
            label=f"all, {whole[-1]:.1f} mm at the end",
        )
        ax_err.plot(t, x, color="tab:green", label="x (carriage)")
        ax_err.plot(t, yz, color="tab:blue", label="y, z (pan, tilt)")
        ax_err.axhline(
            TOLERANCE_MM, linestyle="--", color="tab:red", label=f"tolerance {TOLERANCE_MM:.0f} mm"
        )
        ax_err.set_yscale("log")
        ax_err.set_ylabel("mm (log scale)")
        _legend(ax_err)

    _titled(ax_joint, "pan and tilt")
    if _recorded(trace.pan_rad):
        for name, values, colour, index in (
            ("pan", trace.pan_rad, "tab:blue", 0),
            ("tilt", trace.tilt_rad, "tab:orange", 1),
        ):
            ax_joint.plot(t, _deg(values), _MEASURED, color=colour, label=name)
            if targets is not None:
                ax_joint.axhline(targets[index], linestyle=_TARGET, color=colour)
        if targets is not None:
            ax_joint.plot([], [], _TARGET, color="0.3", label="targets")
        ax_joint.set_ylabel("deg")
        _legend(ax_joint)
    else:
        _not_recorded(ax_joint)

    _titled(ax_carriage, "carriage")
    if _recorded(trace.carriage_m):
        ax_carriage.plot(t, _mm(trace.carriage_m), _MEASURED, color="tab:green", label="carriage")
        if targets is not None:
            ax_carriage.axhline(
                1000.0 * targets[2], linestyle=_TARGET, color="tab:red", label="target"
            )
        ax_carriage.set_ylabel("mm")
        _legend(ax_carriage)
    else:
        _not_recorded(ax_carriage)

    _titled(ax_w, "velocity commands")
    ax_w.plot(t, _deg(trace.pan_rad_s), color="tab:blue", label="pan")
    ax_w.plot(t, _deg(trace.tilt_rad_s), color="tab:orange", label="tilt")
    ax_w.axhline(0.0, color="0.6", linewidth=0.8)
    ax_w.set_ylabel("deg/s")
    _legend(ax_w)

    for ax in axes.flat:
        ax.grid(True, alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("time since the approach began (s)")
    return fig
