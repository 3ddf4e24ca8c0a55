"""``harvestd campaign`` and ``harvestd campaign report``: their JSON is documented field by
field, and a spec error is one line per error naming the file and line (exit 2)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("distributed")
pytest.importorskip("pyarrow")

from harvestd.campaign.engine import RESULTS_FILE, execute_run
from harvestd.campaign.spec import load_spec
from harvestd.campaign.store import ResultStore, run_key
from harvestd.campaign.version import code_version
from harvestd.cli import main
from tests.cli.json_docs import emitted, undocumented

TINY = Path(__file__).resolve().parents[1] / "campaign" / "tiny.yaml"


def test_campaign_and_its_report_print_documented_json(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    spec_file = tmp_path / "sweep.yaml"
    spec_file.write_text(
        f"base: {TINY}\npicks: 1\nseeds: [1]\naxes:\n  control.k1_per_s: [4]\n"
        "  control.tolerance_m: [0.003]\n"
    )
    out = tmp_path / "sweep.campaign"
    out.mkdir()
    # The one run computed here, in the test's process: the command then finds it finished
    # and needs no cluster.
    (run,) = load_spec(spec_file).runs
    answer = execute_run(run.config_json, run.picks)
    with ResultStore(out / RESULTS_FILE) as store:
        key = run_key(run.config_json, run.picks, code_version())
        store.put(key, code_version(), run.picks, run.config_json, answer["summary"])
    assert main(["campaign", str(spec_file), "--json"]) == 0
    ran = json.loads(capsys.readouterr().out)
    assert (ran["runs"], ran["computed"], ran["cached"]) == (1, 0, 1)
    assert undocumented(emitted(ran), "`harvestd campaign SPEC.yaml --json`") == []
    plots = tmp_path / "plots"
    # In a process of its own: matplotlib keeps the font files it used open.
    command = [sys.executable, "-m", "harvestd.cli", "campaign", "report", str(out)]
    drawn = subprocess.run(
        [*command, "--plots", str(plots), "--json"], capture_output=True, text=True, check=False
    )
    assert drawn.returncode == 0, drawn.stderr
    report = json.loads(drawn.stdout)
    assert [d["name"] for d in report["dimensions"]] == ["control.k1_per_s", "control.tolerance_m"]
    assert report["heatmap"]["success_rate"] == [[answer["summary"]["success_rate"]]]
    assert sorted(p.name for p in plots.iterdir()) == [
        "along-control.k1_per_s.png",
        "along-control.tolerance_m.png",
        "heatmap.png",
    ]
    (tmp_path / "a-file").write_text("")
    unwritable = tmp_path / "a-file" / "plots"
    refused = subprocess.run(
        [*command, "--plots", str(unwritable)], capture_output=True, text=True, check=False
    )
    assert refused.returncode == 2
    assert refused.stderr == (
        f"harvestd campaign report: {unwritable}: cannot write the figures: Not a directory\n"
    )
    assert undocumented(emitted(report), "`harvestd campaign report DIR --json`") == []


def test_a_spec_error_names_the_file_and_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    spec_file = tmp_path / "bad.yaml"
    spec_file.write_text("picks: 2\naxes:\n  control.k9: [1]\n")
    assert main(["campaign", str(spec_file)]) == 2
    err = capsys.readouterr().err
    assert err == f"{spec_file}:3: axes.control.k9: control has no field 'k9'\n"


def test_a_report_of_no_campaign_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["campaign", "report", str(tmp_path)]) == 2
    assert capsys.readouterr().err == (
        f"harvestd campaign report: {tmp_path}/runs.parquet: no campaign results there\n"
    )
    assert main(["campaign", "report"]) == 2  # not a spec named "report"
    assert capsys.readouterr().err.startswith(
        "harvestd campaign report: which campaign? give its results directory"
    )


def test_a_results_directory_that_cannot_be_made_stops_before_any_cluster(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    spec_file = tmp_path / "sweep.yaml"
    spec_file.write_text(f"base: {TINY}\npicks: 1\nseeds: [1]\n")
    (tmp_path / "a-file").write_text("")
    out = tmp_path / "a-file" / "sweep.campaign"
    assert main(["campaign", str(spec_file), "--out", str(out), "--workers", "1"]) == 2
    assert capsys.readouterr().err == (
        f"harvestd campaign: {out}: cannot make the results directory: Not a directory\n"
    )
