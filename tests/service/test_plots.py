"""The figures of ``harvestd report --plot`` and ``--trace``: what a person reads off them (the
panels and their units, whole counts, outlined bars, the tube's tolerance, the values on the
bars, legends clear of the data), checked on the figure's objects, not on its pixels."""

from __future__ import annotations

import math
import zlib
from array import array
from dataclasses import replace

import pytest
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Rectangle

from harvestd.errors import NothingToPlot
from harvestd.picklog import decode_trace
from harvestd.picklog.schema import LEGACY_TRACE_SERIES
from harvestd.plots import TOLERANCE_MM, report_figure, trace_figure
from harvestd.records import TRACE_SERIES, PickRecord, Trace
from harvestd.report import summarize

from .conftest import make_record
from .test_report import known_records

pytestmark = pytest.mark.usefixtures("fonts_loaded")


def drawn(fig: Figure) -> Figure:
    """The figure laid out and drawn (extents and ticks are known after a draw)."""
    FigureCanvasAgg(fig).draw()
    return fig


def panels(fig: Figure) -> dict[str, Axes]:
    """The panels by the start of their title (the words before a parenthesis)."""
    return {ax.get_title(loc="left").split(" (")[0]: ax for ax in fig.axes}


def texts(ax: Axes) -> list[str]:
    return [t.get_text() for t in ax.texts]


def line(ax: Axes, label_start: str) -> Line2D:
    (found,) = [li for li in ax.get_lines() if str(li.get_label()).startswith(label_start)]
    return found


def report_panels(records: list[PickRecord]) -> dict[str, Axes]:
    return panels(drawn(report_figure(records, summarize(records))))


def test_the_report_has_its_four_panels_with_their_units() -> None:
    p = report_panels(known_records())
    assert set(p) == {"outcomes", "cycle time", "mean phase duration", "approach error"}
    assert p["outcomes"].get_ylabel() == "attempts"
    assert p["cycle time"].get_title(loc="left") == "cycle time (6 attempts moved the arm)"
    assert p["cycle time"].get_xlabel().startswith("s")
    assert p["approach error"].get_xlabel().startswith("mm")
    # 4 picked, all measured within 20 mm (the 25 mm one did not seal), but one met its apple
    # 25 mm off by the plant's truth.
    assert "75.0 % of picked within 20 mm" in p["approach error"].get_title(loc="left")


def test_count_axes_tick_whole_numbers() -> None:
    # At most 4 attempts a bar: left to itself, matplotlib ticks 0.5 steps.
    p = report_panels(known_records())
    for name in ("outcomes", "cycle time", "approach error"):
        ticks = p[name].get_yticks()
        assert len(ticks) >= 3, name
        assert all(float(v).is_integer() for v in ticks), (name, ticks)


def test_every_bar_is_outlined() -> None:
    p = report_panels(known_records())
    for name in ("outcomes", "cycle time", "mean phase duration", "approach error"):
        bars = [patch for patch in p[name].patches if isinstance(patch, Rectangle)]
        assert bars, name
        for bar in bars:
            assert bar.get_linewidth() > 0, name
            assert bar.get_edgecolor()[3] == 1.0, name  # opaque


def test_the_error_histogram_marks_the_tube_tolerance_even_when_every_error_is_under_it() -> None:
    small = [r for r in known_records() if (r.approach_error_m or 0.0) < 0.01]
    ax = report_panels(small)["approach error"]
    tolerance = line(ax, "tube's tolerance 20 mm")
    assert list(tolerance.get_xdata()) == [TOLERANCE_MM, TOLERANCE_MM] == [20.0, 20.0]
    assert ax.get_xlim()[1] > TOLERANCE_MM


def test_phase_bars_carry_their_values() -> None:
    ax = report_panels(known_records())["mean phase duration"]
    # approach: (2.0 + 2.2 + 2.4 + 3.0 + 9.0 + 0.5) / 6 = 3.18 s
    assert texts(ax) == ["0.30 s", "0.10 s", "3.18 s", "1.00 s", "1.00 s", "0.50 s"]
    assert [t.get_text() for t in ax.get_yticklabels()] == [
        "detect", "plan", "approach", "detach", "return", "release"
    ]  # fmt: skip


def test_the_cycle_histogram_gives_p50_and_p95_in_its_legend() -> None:
    ax = report_panels(known_records())["cycle time"]
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["p50 5.20 s", "p95 8.45 s"]
    assert texts(ax) == []  # nothing written over the bars and lines


def assert_legends_off_the_data(fig: Figure) -> None:
    with_legend = [ax for ax in fig.axes if ax.get_legend() is not None]
    assert with_legend
    for ax in with_legend:
        legend, frame = ax.get_legend().get_window_extent(), ax.get_window_extent()
        assert legend.y0 >= frame.y1 - 1.0, ax.get_title(loc="left")


def test_legends_sit_above_the_panels_not_on_the_data() -> None:
    records = known_records()
    assert_legends_off_the_data(drawn(report_figure(records, summarize(records))))
    assert_legends_off_the_data(drawn(trace_figure(make_record("p0", trace=True))))


def test_an_empty_log_is_nothing_to_plot() -> None:
    with pytest.raises(NothingToPlot, match="no attempts to draw"):
        report_figure([], summarize([]))


def test_panels_of_attempts_that_never_moved_say_so() -> None:
    refused = [make_record(f"u{i}", "unreachable", phases={}, error_m=None) for i in range(3)]
    p = report_panels(refused)
    assert texts(p["cycle time"]) == ["no attempt moved the arm"]
    assert texts(p["approach error"]) == ["no attempt measured an approach error"]
    assert texts(p["outcomes"])[4] == "3"  # the unreachable bar's value


# --- one pick's tracking --------------------------------------------------------------------


def trace_panels(record: PickRecord) -> tuple[Figure, dict[str, Axes]]:
    fig = drawn(trace_figure(record))
    return fig, panels(fig)


def test_the_trace_names_the_pick_and_attempt_and_gives_operator_units() -> None:
    fig, p = trace_panels(make_record("p7", trace=True, attempt=2))
    assert fig.get_suptitle().startswith("pick p7, attempt 2: picked, approach error 4.0 mm")
    assert set(p) == {
        "tube mouth y", "tube mouth z", "tube mouth to target", "pan and tilt", "carriage",
        "velocity commands",
    }  # fmt: skip
    units = {name: ax.get_ylabel() for name, ax in p.items()}
    assert units["tube mouth y"] == "y (mm, base frame)"
    assert units["pan and tilt"] == "deg"
    assert units["carriage"] == "mm"
    assert units["velocity commands"] == "deg/s"
    assert units["tube mouth to target"].startswith("mm")


def test_the_trace_carriage_panel_spans_the_recorded_carriage() -> None:
    record = make_record("p0", trace=True)
    assert record.trace is not None
    assert record.joints_target is not None
    ax = trace_panels(record)[1]["carriage"]
    drawn_mm = list(line(ax, "carriage").get_ydata())
    assert drawn_mm == pytest.approx([1000.0 * d for d in record.trace.carriage_m])
    assert (min(drawn_mm), max(drawn_mm)) == pytest.approx((200.0, 310.0))
    low, high = ax.get_ylim()
    assert low <= 200.0
    assert high >= 310.0
    assert list(line(ax, "target").get_ydata()) == pytest.approx([310.0, 310.0])


def test_the_trace_joints_are_in_degrees_and_velocities_in_degrees_per_second() -> None:
    record = make_record("p0", trace=True)
    assert record.trace is not None
    p = trace_panels(record)[1]
    pan = line(p["pan and tilt"], "pan").get_ydata()
    assert list(pan) == pytest.approx([math.degrees(v) for v in record.trace.pan_rad])
    assert pan[-1] == pytest.approx(math.degrees(0.002 * 49))
    tilt_rate = line(p["velocity commands"], "tilt").get_ydata()
    assert tilt_rate[-1] == pytest.approx(math.degrees(-0.02 * 49))


def test_the_trace_error_panel_ends_at_the_hand_computed_distance_to_the_target() -> None:
    # Last tick of make_trace: mouth (0.95, 0.148, 0.1765); target (0.95, 0.12, 0.18).
    expected_mm = 1000.0 * math.hypot(0.148 - 0.12, 0.1765 - 0.18)  # 28.2 mm, all in (y, z)
    ax = trace_panels(make_record("p0", trace=True))[1]["tube mouth to target"]
    whole = line(ax, "all")
    assert whole.get_ydata()[-1] == pytest.approx(expected_mm)
    assert whole.get_label() == "all, 28.2 mm at the end"
    assert line(ax, "y, z").get_ydata()[-1] == pytest.approx(expected_mm)
    assert line(ax, "x").get_ydata()[-1] == pytest.approx(0.0, abs=1e-9)
    assert list(line(ax, "tolerance").get_ydata()) == [TOLERANCE_MM, TOLERANCE_MM]


def legacy(trace: Trace) -> Trace:
    """``trace`` as a log of version 2 stored it (its first 7 series), read back."""
    values = array("d")
    for name in TRACE_SERIES[:LEGACY_TRACE_SERIES]:
        values.extend(getattr(trace, name))
    return decode_trace(zlib.compress(values.tobytes()), LEGACY_TRACE_SERIES)


def test_a_trace_from_an_older_log_draws_what_it_has_and_says_what_it_lacks() -> None:
    record = make_record("p0", trace=True)
    assert record.trace is not None
    old = replace(record, trace=legacy(record.trace))
    p = trace_panels(old)[1]
    lacking = "not in this trace (written before pick log version 3)"
    for name in ("pan and tilt", "carriage", "tube mouth to target"):
        assert texts(p[name]) == [lacking], name
    # The panels left empty keep the shared time axis ticked for the ones that are drawn.
    assert len(p["velocity commands"].get_xticks()) >= 3
    assert list(line(p["tube mouth y"], "y").get_ydata()) == pytest.approx(
        [1000.0 * v for v in record.trace.y_m]
    )


def test_a_record_without_a_trace_is_nothing_to_plot() -> None:
    with pytest.raises(NothingToPlot, match="pick 'p1' has no trace saved"):
        trace_figure(make_record("p1"))
