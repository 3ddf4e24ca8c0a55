"""The CLI's ik, fk and check-config commands, run as a user would run them."""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
from pathlib import Path

import pytest

from harvestd.cli import main
from harvestd.records import OPTIONAL_PHASES, PHASES


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "harvestd.cli", *args], capture_output=True, text=True, check=False
    )


def test_ik_json_for_case_1() -> None:
    done = _run("ik", "0.6876", "-0.0505", "0.011", "--json")
    assert done.returncode == 0, done.stderr
    q = json.loads(done.stdout)
    assert q["pan_deg"] == pytest.approx(-11.51, abs=0.01)
    assert q["tilt_deg"] == pytest.approx(4.40, abs=0.01)
    assert q["prismatic_m"] == pytest.approx(0.0052, abs=1e-4)


def test_ik_unreachable_exits_3_and_names_the_joint() -> None:
    done = _run("ik", "0.5874", "-0.1483", "0.3695")
    assert done.returncode == 3
    assert "tilt needs -27.759 deg" in done.stderr
    assert done.stdout == ""


def test_fk_json_inverts_ik(capsys: pytest.CaptureFixture[str]) -> None:
    assert (
        main(["fk", "-11.511844653717066", "4.399140971324747", "0.005167849526416246", "--json"])
        == 0
    )
    p = json.loads(capsys.readouterr().out)
    assert (p["x_m"], p["y_m"], p["z_m"]) == pytest.approx((0.6876, -0.0505, 0.011), abs=1e-9)


def test_fk_home_is_the_links() -> None:
    done = _run("fk", "0", "0", "0")
    assert done.returncode == 0
    assert done.stdout.strip() == "x 0.6985 m  y 0.0889 m  z 0.0635 m"


def test_ik_with_a_config_uses_its_limits(tmp_path: Path) -> None:
    cfg = tmp_path / "wide.yaml"
    cfg.write_text("arm:\n  tilt:\n    min_deg: -30\n    max_deg: 30\n")
    done = _run("ik", "0.5874", "-0.1483", "0.3695", "--config", str(cfg), "--json")
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["tilt_deg"] == pytest.approx(-27.76, abs=0.01)
    assert math.isfinite(json.loads(done.stdout)["prismatic_m"])


def test_check_config_good_and_bad(tmp_path: Path) -> None:
    good = tmp_path / "good.yaml"
    good.write_text("control:\n  k1_per_s: 5.0\n")
    assert _run("check-config", str(good)).returncode == 0
    bad = tmp_path / "bad.yaml"
    bad.write_text(
        "control:\n  k1_per_s: -5.0\n  wat: 1\narm:\n  pan:\n    min_deg: 30\n    max_deg: 10\n"
    )
    done = _run("check-config", str(bad))
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert f"{bad}:2: control.k1_per_s: Input should be greater than 0" in lines
    assert f"{bad}:3: control.wat: unknown field" in lines
    assert any(line.startswith(f"{bad}:5: arm.pan: min_deg") for line in lines)


def test_a_bad_config_moves_nothing_and_exits_2(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("arm:\n  d3_m: -1\n")
    done = _run("ik", "0.8", "0.1", "0.1", "--config", str(bad))
    assert done.returncode == 2
    assert "arm.d3_m" in done.stderr


def test_sim_json_summary_has_the_documented_keys() -> None:
    done = _run("sim", "--picks", "3", "--seed", "2", "--json")
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    for key in (
        "picks_attempted",
        "picked",
        "success_rate",
        "cycle_s",
        "approach_error_mm",
        "phases_s",
        "faults",
        "seed",
        "law",
        "sim_time_s",
        "wall_time_s",
    ):
        assert key in summary
    assert summary["picks_attempted"] == 3
    assert summary["seed"] == 2
    assert set(PHASES) <= set(summary["phases_s"]) <= {*PHASES, *OPTIONAL_PHASES}
    # With the marker's home check in, the phase means add up to the cycle's: every attempt
    # here ran every phase.
    assert sum(summary["phases_s"].values()) == pytest.approx(summary["cycle_s"]["mean"])
    text = _run("sim", "--picks", "3", "--seed", "2").stdout  # the same harvest, for a person
    for phase, mean in summary["phases_s"].items():
        assert re.search(rf"^  {phase} +{mean:.2f} s$", text, re.M), phase
    assert summary["sim_time_s"] > summary["picks_attempted"] * 1.0  # each pick takes seconds


def test_sim_with_a_link_lost_from_the_start_exits_4_with_its_summary() -> None:
    """The bring-up fails (nothing was driven): a harvest of no attempts, like any other
    fault's, in JSON and as the table."""
    done = _run("sim", "--picks", "2", "--fault", "link-loss", "--json")
    assert done.returncode == 4, done.stderr
    summary = json.loads(done.stdout)
    assert (summary["picks_attempted"], summary["final_state"]) == (0, "faulted")
    (fault,) = summary["faults"]
    assert fault.startswith("bring-up: ")
    assert "LinkLost: counter board" in fault
    table = _run("sim", "--picks", "2", "--fault", "link-loss")
    assert table.returncode == 4
    assert re.search(r"^final state +faulted$", table.stdout, re.MULTILINE), table.stdout
    assert "bring-up: " in table.stdout


def test_sim_with_a_camera_timeout_faults_exits_4_and_agrees_with_its_pick_log(
    tmp_path: Path,
) -> None:
    db = tmp_path / "h.db"
    done = _run("sim", "--picks", "2", "--fault", "camera-timeout", "--json", "--db", str(db))
    assert done.returncode == 4
    summary = json.loads(done.stdout)
    assert summary["final_state"] == "faulted"
    assert any("DeviceTimeout" in f for f in summary["faults"])
    # The attempt the fault ended counts, as the pick log's report counts it.
    report = json.loads(_run("report", "--db", str(db), "--json").stdout)
    assert summary["picks_attempted"] == report["picks_attempted"] == 1
    assert summary["outcomes"]["fault"] == report["outcomes"]["fault"] == 1


def test_sim_unknown_fault_is_a_usage_error() -> None:
    done = _run("sim", "--fault", "gremlins")
    assert done.returncode == 2
    assert "argument --fault: invalid choice: 'gremlins' (choose from 'link-loss'," in done.stderr
