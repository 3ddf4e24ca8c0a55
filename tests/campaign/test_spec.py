"""The sweep spec: its runs, and every error named by file, line and path."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from harvestd.campaign.spec import parse_spec
from harvestd.errors import ConfigError


def _errors(text: str) -> list[str]:
    with pytest.raises(ConfigError) as caught:
        parse_spec(text, "sweep.yaml")
    return caught.value.errors


def test_the_runs_are_every_combination_seeds_fastest() -> None:
    spec = parse_spec(
        "picks: 3\n"
        "seeds: {from: 1, to: 3}\n"
        "laws: [lyapunov, position]\n"
        "faults: [[], [apple-sway]]\n"
        "axes:\n"
        "  gain:\n"
        "    fields: [control.k1_per_s, control.k2_per_s]\n"
        "    values: {from: 2, to: 8, count: 3}\n"
        "  control.tolerance_m: [0.002, 0.003]\n"
    )
    assert spec.axes == ("gain", "control.tolerance_m")
    assert len(spec.runs) == 3 * 2 * 3 * 2 * 2
    first, second, fourth = spec.runs[0], spec.runs[1], spec.runs[3]
    assert (first.seed, second.seed, fourth.seed) == (1, 2, 1)
    assert fourth.fault_set == ("apple-sway",)
    assert first.fault_label == "none"
    assert [r.axes for r in spec.runs[::24]] == [
        (("gain", g), ("control.tolerance_m", 0.002)) for g in (2, 5, 8)
    ]
    config = json.loads(spec.runs[-1].config_json)
    assert config["control"]["k1_per_s"] == config["control"]["k2_per_s"] == 8
    assert config["control"]["law"] == "position"
    assert config["sim"]["seed"] == 3
    assert config["sim"]["faults"][0]["name"] == "apple-sway"
    # One run is one core's work: perception in the run's process, one ONNX thread.
    assert config["perception"]["learned"]["threads"] == 1


def test_a_range_by_step_keeps_what_the_spec_meant() -> None:
    spec = parse_spec("axes:\n  sim.scene.stem_hold_median_s: {from: 0.4, to: 1.0, step: 0.2}\n")
    assert [r.axes[0][1] for r in spec.runs] == [0.4, 0.6, 0.8, 1.0]


def test_the_base_is_read_relative_to_the_spec(tmp_path: Path) -> None:
    (tmp_path / "robot.yaml").write_text("sim:\n  seed: 7\ncontrol:\n  law: open_loop\n")
    spec = parse_spec("base: robot.yaml\npicks: 2\n", "s.yaml", tmp_path)
    assert [(r.seed, r.law, r.picks) for r in spec.runs] == [(7, "open_loop", 2)]


def test_structural_errors_name_their_lines() -> None:
    errors = _errors(
        "picks: 0\nseeds: [1, -2]\nlaws: [lyapunov, lyapunv]\nfaults: [[apple-swy]]\nwho: 1\n"
    )
    assert errors[0] == "sweep.yaml:1: picks: Input should be greater than or equal to 1"
    assert errors[1].startswith("sweep.yaml:2: seeds.1: ")
    assert errors[2].startswith("sweep.yaml:3: laws.1: ")
    assert "did you mean 'lyapunov'" in errors[2]
    assert errors[3].startswith("sweep.yaml:4: faults.0.0: ")
    assert "'apple-sway'" in errors[3]
    assert errors[4].startswith("sweep.yaml:5: who: unknown field")


def test_axis_errors_name_the_field_or_the_value_and_its_line() -> None:
    errors = _errors("axes:\n  control.k1_per_sec: [1]\n  control.k2_per_s:\n    - 4\n    - -1\n")
    assert errors == [
        "sweep.yaml:2: axes.control.k1_per_sec: control has no field 'k1_per_sec' "
        "(did you mean 'k1_per_s'?)",
        "sweep.yaml:5: axes.control.k2_per_s.1: -1: control.k2_per_s: "
        "Input should be greater than 0",
    ]
    backwards = "axes:\n  gain:\n    fields: [control.k1_per_s]\n    values: {from: 4, to: 2}\n"
    assert _errors(backwards) == ["sweep.yaml:4: axes.gain.values: to (2.0) is below from (4.0)"]


def test_one_field_on_two_axes_is_an_error() -> None:
    errors = _errors(
        "axes:\n  control.k1_per_s: [1, 2]\n  gain:\n    fields: [control.k1_per_s]\n"
        "    values: [3]\n"
    )
    assert errors == [
        "sweep.yaml:4: axes.gain.fields.0: control.k1_per_s is already set by axis "
        "'control.k1_per_s'"
    ]


def test_not_yaml_and_not_a_mapping() -> None:
    assert _errors("axes: [\n")[0].startswith("sweep.yaml:2: (yaml): ")
    assert _errors("- 1\n") == [
        "sweep.yaml:1: (top level): expected a mapping (base, picks, seeds, laws, faults, axes)"
    ]
