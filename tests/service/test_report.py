"""``harvestd report`` on a pick log of known values, checked against hand-computed figures."""

from __future__ import annotations

import json
import os
import sqlite3
import subprocess
import sys
from contextlib import closing
from pathlib import Path

import pytest
from PIL import Image

from harvestd.cli import main
from harvestd.picklog import PickLog
from harvestd.records import Miss, PickRecord, SessionRecord
from harvestd.report import histogram, summarize

from .conftest import make_record

# main() configures logging on the test's stderr: put the root logger back afterwards.
pytestmark = pytest.mark.usefixtures("clean_logging", "fonts_loaded")

BASE = {"detect": 0.3, "plan": 0.1, "detach": 1.0, "return": 1.0, "release": 0.5}  # 2.9 s


def known_records() -> list[PickRecord]:
    """Four picked (approach 2.0, 2.2, 2.4, 3.0 s -> cycles 4.9, 5.1, 5.3, 5.9 s), one no_seal
    at 25 mm, one refused target, one fault. The true figures of the five that approached are
    make_record's, but the last picked one met its apple 25 mm off (measured 7.2 mm)."""
    records = [
        make_record(
            f"p{i}",
            "picked",
            wall_time=100.0 + i,
            phases={**BASE, "approach": approach},
            error_m=error_mm / 1000.0,
            trace=i == 0,
        )
        for i, (approach, error_mm) in enumerate([(2.0, 1.0), (2.2, 3.5), (2.4, 3.9), (3.0, 7.2)])
    ]
    records.append(
        make_record(
            "n1", "no_seal", wall_time=110.0, phases={"detect": 0.3, "approach": 9.0}, error_m=0.025
        )
    )
    records.append(
        make_record(
            "u1", "unreachable", wall_time=111.0, phases={"detect": 0.3, "plan": 0.1}, error_m=None
        )
    )
    records.append(
        make_record(
            "f1",
            "fault",
            wall_time=112.0,
            phases={"detect": 0.3, "approach": 0.5},
            error_m=None,
            fault="LinkLost: servo board",
        )
    )
    records[3].tube_to_apple = Miss(0.025, 0.020, 0.015)
    for record in records[-2:]:  # nothing approached
        record.true_error = record.tube_to_apple = None
    return records


@pytest.fixture
def known_db(tmp_path: Path) -> Path:
    path = tmp_path / "picks.db"
    with PickLog(path) as log:
        log.write_session(SessionRecord("s1", 100.0, "configs/sim.yaml", "lyapunov"))
        for record in known_records():
            log.write_pick(record)
    return path


def run_cli(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = main(args)
    out, err = capsys.readouterr()
    return code, out, err


def test_report_json_matches_the_hand_computed_figures(
    known_db: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code, out, _ = run_cli(["report", "--db", str(known_db), "--json"], capsys)
    assert code == 0
    r = json.loads(out)
    assert r["db"] == str(known_db)
    assert (r["picks_attempted"], r["picked"], r["sessions"]) == (7, 4, 1)
    assert r["success_rate"] == pytest.approx(4 / 7)
    assert r["outcomes"] == {
        "picked": 4, "no_seal": 1, "slipped": 0, "timeout": 0, "unreachable": 1, "fault": 1,
        "stopped": 0,
    }  # fmt: skip
    assert r["faults"] == {"LinkLost: servo board": 1}
    # every attempt that moved: the four picked, no_seal 0.3 + 9.0, fault 0.3 + 0.5 (the refused
    # target never moved) -> 0.8 4.9 5.1 5.3 5.9 9.3, sum 31.3
    cycle = r["cycle_s"]
    assert cycle["n"] == 6
    assert cycle["mean"] == pytest.approx(31.3 / 6)
    assert cycle["p50"] == pytest.approx(5.2)  # between 5.1 and 5.3
    assert cycle["p95"] == pytest.approx(5.9 + 0.75 * (9.3 - 5.9))  # rank 0.95 * 5 = 4.75
    assert (cycle["min"], cycle["max"]) == (pytest.approx(0.8), pytest.approx(9.3))
    assert r["harvest_s_per_picked"] == pytest.approx(31.3 / 4)
    assert r["picked_within_20mm"] == 0.75  # by the tube-to-apple error: 3 of the 4
    true = r["true_error_mm"]
    assert (true["total"]["n"], true["yz"]["n"], true["x"]["n"]) == (5, 5, 5)
    assert true["total"]["mean"] == pytest.approx(6.1)
    assert true["yz"]["max"] == pytest.approx(5.2)
    assert true["x"]["min"] == pytest.approx(3.2)
    apple = r["tube_to_apple_mm"]
    assert apple["total"]["n"] == 5
    assert apple["total"]["mean"] == pytest.approx((4 * 8.3 + 25.0) / 5)
    assert (apple["yz"]["max"], apple["x"]["max"]) == (pytest.approx(20.0), pytest.approx(15.0))
    # each over the attempts that ran it: approach 2.0 2.2 2.4 3.0 (picked), 9.0, 0.5
    assert r["phases_s"] == pytest.approx({**BASE, "approach": 19.1 / 6})
    # only the four picked ran a detach, 1.0 s each
    assert r["detach_s"] == pytest.approx(
        {"n": 4, "mean": 1.0, "p50": 1.0, "p95": 1.0, "min": 1.0, "max": 1.0}
    )
    err = r["approach_error_mm"]
    assert err["stats"]["n"] == 5
    assert err["stats"]["mean"] == pytest.approx((1.0 + 3.5 + 3.9 + 7.2 + 25.0) / 5)
    assert err["stats"]["max"] == pytest.approx(25.0)
    assert err["bin_mm"] == 2.0
    counts = [b["count"] for b in err["bins"]]
    # [0,2): 1.0 | [2,4): 3.5 3.9 | [6,8): 7.2 | [24,26): 25.0
    assert counts == [1, 2, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 1]
    assert err["bins"][-1] == {"lo_mm": 24.0, "hi_mm": 26.0, "count": 1}


def test_report_text_names_the_figures(known_db: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run_cli(["report", "--db", str(known_db), "--bin-mm", "5"], capsys)
    assert code == 0
    assert "attempts 7   picked 4   success 57.1 %" in out
    assert "mean 5.22 s   p50 5.20 s   p95 8.45 s   max 9.30 s" in out
    assert "harvest time per picked apple   7.83 s" in out
    assert "LinkLost: servo board 1" in out
    # 5 mm bins: [0,5) holds 1.0, 3.5, 3.9; [5,10) 7.2; [25,30) 25.0
    assert "[  0.0,   5.0) mm     3 " in out
    assert "[ 25.0,  30.0) mm     1 " in out


def test_report_of_one_session(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "picks.db"
    with PickLog(path) as log:
        log.write_pick(make_record("a", "picked", session_id="s1"))
        log.write_pick(make_record("b", "no_seal", session_id="s2"))
    code, out, _ = run_cli(["report", "--db", str(path), "--session", "s2", "--json"], capsys)
    assert code == 0
    assert json.loads(out)["outcomes"]["no_seal"] == 1
    assert json.loads(out)["picks_attempted"] == 1
    code, _, err = run_cli(["report", "--db", str(path), "--session", "zz"], capsys)
    assert (code, "no attempts in session 'zz'" in err) == (2, True)


def test_empty_log_reports_no_figures(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "picks.db"
    PickLog(path).close()
    code, out, _ = run_cli(["report", "--db", str(path), "--json"], capsys)
    r = json.loads(out)
    assert code == 0
    assert (r["picks_attempted"], r["success_rate"], r["cycle_s"]["mean"]) == (0, None, None)
    assert r["approach_error_mm"]["bins"] == []


def test_a_figure_of_an_empty_log_is_exit_2_and_writes_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "picks.db"
    PickLog(path).close()
    out_png = tmp_path / "report.png"
    code, out, err = run_cli(["report", "--db", str(path), "--plot", str(out_png)], capsys)
    assert code == 2
    assert err.splitlines() == [
        f"harvestd report: {path}: no attempts to draw, so no figure is written"
    ]
    assert out == ""
    assert not out_png.exists()


def test_missing_db_is_exit_2_and_creates_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code, out, err = run_cli(["report", "--db", str(tmp_path / "none.db")], capsys)
    assert code == 2
    assert "none.db: no pick log there" in err
    assert out == ""
    assert list(tmp_path.iterdir()) == []


def test_default_db_comes_from_the_state_directory(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("STATE_DIRECTORY", str(tmp_path))
    code, _, err = run_cli(["report"], capsys)
    assert (code, f"{tmp_path / 'picks.db'}: no pick log there" in err) == (2, True)


def test_bad_bin_width_is_exit_2(known_db: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = run_cli(["report", "--db", str(known_db), "--bin-mm", "0"], capsys)
    assert (code, "--bin-mm must be positive" in err) == (2, True)


def test_plot_writes_a_png(
    known_db: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out_png = tmp_path / "report.png"
    code, out, _ = run_cli(["report", "--db", str(known_db), "--plot", str(out_png)], capsys)
    assert code == 0
    assert f"figure: {out_png}" in out
    with Image.open(out_png) as image:
        assert image.format == "PNG"
        assert image.size == (1200, 850)


@pytest.mark.parametrize("trace", [False, True])
def test_a_figure_to_an_unwritable_path_is_exit_2_naming_it(
    known_db: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], trace: bool
) -> None:
    out_png = tmp_path / "no such directory" / "report.png"
    args = ["report", "--db", str(known_db), "--plot", str(out_png)]
    code, out, err = run_cli([*args, "--trace", "p0"] if trace else args, capsys)
    assert code == 2
    assert err.splitlines() == [
        f"harvestd report: {out_png}: cannot write the figure: No such file or directory"
    ]
    assert out == ""
    assert not out_png.parent.exists()


def test_trace_draws_the_pick_tracking(
    known_db: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out_png = tmp_path / "p0.png"
    args = ["report", "--db", str(known_db), "--trace", "p0", "--plot", str(out_png), "--json"]
    code, out, _ = run_cli(args, capsys)
    assert code == 0
    reply = json.loads(out)
    assert reply["record"]["pick_id"] == "p0"
    with Image.open(out_png) as image:
        assert image.format == "PNG"
        assert image.size == (1300, 950)


def test_trace_of_an_unknown_pick_or_one_without_trace_is_exit_2(
    known_db: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code, _, err = run_cli(["report", "--db", str(known_db), "--trace", "nope"], capsys)
    assert (code, "no pick 'nope'" in err) == (2, True)
    code, _, err = run_cli(["report", "--db", str(known_db), "--trace", "p1"], capsys)
    assert (code, "pick 'p1' has no trace saved" in err) == (2, True)


def test_text_and_json_reports_do_not_import_matplotlib(known_db: Path) -> None:
    script = (
        "import sys\nfrom harvestd.cli import main\n"
        f"code = main(['report', '--db', {str(known_db)!r}, '--json'])\n"
        "print(code, 'matplotlib' in sys.modules)\n"
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert done.stdout.splitlines()[-1] == "0 False"


def test_picked_within_20mm_is_the_tube_to_apple_error_where_known() -> None:
    def picked(measured_mm: float, tube_to_apple_mm: float | None) -> PickRecord:
        record = make_record("p", error_m=measured_mm / 1000.0)
        known = tube_to_apple_mm is not None
        record.tube_to_apple = Miss(tube_to_apple_mm / 1000.0, 0.0, 0.0) if known else None
        return record

    assert summarize([picked(5.0, 25.0)]).picked_within_20mm == 0.0  # the belief is not enough
    assert summarize([picked(25.0, 5.0)]).picked_within_20mm == 1.0
    assert summarize([picked(25.0, None)]).picked_within_20mm == 0.0  # no truth: the measured
    assert summarize([picked(5.0, None), picked(5.0, 21.0)]).picked_within_20mm == 0.5


def test_histogram_bins_are_half_open() -> None:
    bins = histogram([0.0, 1.999, 2.0, 5.5], 2.0)
    assert [(b.lo_mm, b.hi_mm, b.count) for b in bins] == [(0, 2, 2), (2, 4, 1), (4, 6, 1)]
    with pytest.raises(ValueError, match="positive"):
        histogram([1.0], -1.0)


def test_summary_of_records_in_memory_equals_the_one_from_the_log(known_db: Path) -> None:
    with PickLog(known_db, readonly=True) as log:
        from_log = summarize(log.picks())
    assert from_log == summarize(known_records())


def test_sim_summary_is_the_report_in_its_compact_shape() -> None:
    from harvestd.summary import summarize as sim_summary

    refused = make_record("u2", "unreachable", phases={}, error_m=None, fault="pan needs 31 deg")
    records = [*known_records(), refused]
    report, compact = summarize(records), sim_summary(records)
    assert compact["picks_attempted"] == report.picks_attempted == 8
    assert compact["success_rate"] == report.success_rate == pytest.approx(4 / 8)
    assert compact["cycle_s"] == {"mean": report.cycle_s.mean, "p95": report.cycle_s.p95}
    assert report.cycle_s.n == 6  # neither refused target moved
    assert compact["harvest_s_per_picked"] == pytest.approx(31.3 / 4)
    assert compact["phases_s"] == report.phases_s
    stats = report.approach_error_mm.stats
    assert compact["approach_error_mm"] == {"mean": stats.mean, "p95": stats.p95, "max": stats.max}
    assert compact["outcomes"] == report.outcomes
    # A refused target's reason is an outcome's, not a fault's.
    assert compact["faults"] == ["LinkLost: servo board"]
    assert report.faults == {"LinkLost: servo board": 1}


def test_a_damaged_row_is_passed_over_and_counted(
    known_db: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with closing(sqlite3.connect(known_db, isolation_level=None)) as conn:
        conn.execute("UPDATE picks SET phases_other = '{not json' WHERE row_id = 1")
    code, out, _ = run_cli(["report", "--db", str(known_db), "--json"], capsys)
    report = json.loads(out)
    assert (code, report["skipped_rows"]) == (0, 1)
    assert report["picks_attempted"] == len(known_records()) - 1


def test_a_damaged_trace_is_exit_2_naming_the_pick(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    db = tmp_path / "picks.db"
    with PickLog(db) as log:
        log.write_pick(make_record("p1"))
    with closing(sqlite3.connect(db, isolation_level=None)) as conn:
        conn.execute("UPDATE picks SET trace = x'00ff00ff'")
    code, _, err = run_cli(["report", "--db", str(db), "--trace", "p1"], capsys)
    assert code == 2
    assert "pick 'p1': its row is damaged" in err


def test_a_log_damaged_in_the_middle_is_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    db = tmp_path / "picks.db"
    with PickLog(db) as log:
        for i in range(400):
            log.write_pick(make_record(f"p{i}", fault="x" * 200))
    with closing(sqlite3.connect(db, isolation_level=None)) as conn:
        conn.execute("PRAGMA journal_mode = DELETE")  # everything in the main file
    size = db.stat().st_size
    with db.open("r+b") as f:
        f.seek(size // 2)
        f.write(os.urandom(8192))
    code, _, err = run_cli(["report", "--db", str(db)], capsys)
    assert code == 2
    assert "damaged" in err or "not a pick log" in err, err
