"""The YAML configuration: defaults are the paper's robot; bad files name every error by line."""

from __future__ import annotations

from pathlib import Path

import pytest

from harvestd.config import HarvestdConfig, load_config, parse_config
from harvestd.errors import ConfigError

REPO = Path(__file__).resolve().parents[2]


def _errors(text: str) -> list[str]:
    with pytest.raises(ConfigError) as info:
        parse_config(text, "bad.yaml")
    return info.value.errors


def test_defaults_are_the_papers_robot() -> None:
    c = HarvestdConfig()
    assert (c.arm.d1_m, c.arm.d2_m, c.arm.d3_m) == (0.0635, 0.0889, 0.6985)
    assert (c.arm.pan.min_deg, c.arm.pan.max_deg) == (-25.0, 25.0)
    assert (c.arm.tilt.min_deg, c.arm.tilt.max_deg) == (-25.0, 25.0)
    assert (c.arm.pan.gear_ratio, c.arm.tilt.gear_ratio) == (45.0, 80.0)
    assert (c.arm.prismatic.min_m, c.arm.prismatic.max_m) == (0.0, 0.61)
    assert c.pick.detach.hold_s == 1.0
    assert c.drivers.kind == "sim"


def test_a_partial_joint_keeps_that_joints_own_defaults() -> None:
    c = parse_config("arm:\n  tilt:\n    max_deg: 20\n")
    assert c.arm.tilt.gear_ratio == 80.0
    assert c.arm.tilt.max_deg == 20.0


@pytest.mark.parametrize("name", sorted(p.name for p in (REPO / "configs").glob("*.yaml")))
def test_shipped_configs_are_valid(name: str) -> None:
    load_config(REPO / "configs" / name)


def test_negative_gain_is_named_with_its_line() -> None:
    errors = _errors("control:\n  rate_hz: 200\n  k1_per_s: -2\n")
    assert errors == ["bad.yaml:3: control.k1_per_s: Input should be greater than 0"]


def test_min_above_max_is_refused() -> None:
    (error,) = _errors("arm:\n  pan:\n    min_deg: 30\n    max_deg: 10\n")
    assert error.startswith("bad.yaml:2: arm.pan: ")
    assert "min_deg (30.0) must be below max_deg (10.0)" in error


def test_a_pressure_detach_without_a_pressure_sensor_is_refused() -> None:
    (error,) = _errors("pick:\n  vacuum:\n    pressure_sensor_fitted: false\n")
    assert error.startswith("bad.yaml:1: pick: ")
    assert "detach.mode pressure needs vacuum.pressure_sensor_fitted: true" in error
    text = "pick:\n  detach: {mode: open_loop}\n  vacuum: {pressure_sensor_fitted: false}\n"
    assert parse_config(text).pick.detach.mode == "open_loop"


def test_unknown_key_is_refused_with_the_closest_known_one() -> None:
    (error,) = _errors("arm:\n  d3_m: 0.7\n  d4_m: 0.1\n")
    assert error == "bad.yaml:3: arm.d4_m: unknown field (did you mean 'd3_m'?)"
    (error,) = _errors("contrl:\n  k1_per_s: 5.0\n")
    assert error == "bad.yaml:1: contrl: unknown field (did you mean 'control'?)"
    (error,) = _errors("sim:\n  faults:\n    - name: seal-leak\n      leak_fractoin: 0.5\n")
    assert (
        error
        == "bad.yaml:4: sim.faults.0.leak_fractoin: unknown field (did you mean 'leak_fraction'?)"
    )
    (error,) = _errors("arm:\n  zzz: 1\n")  # nothing like it: no guess
    assert error == "bad.yaml:2: arm.zzz: unknown field"


def test_a_mistyped_name_gets_the_closest_known_one() -> None:
    (error,) = _errors("perception:\n  detector: lerned\n")
    assert error == (
        "bad.yaml:2: perception.detector: Input should be 'colour' or 'learned' "
        "(did you mean 'learned'?)"
    )
    (error,) = _errors("sim:\n  faults:\n    - name: seal-leek\n")
    assert error.startswith(
        "bad.yaml:3: sim.faults.0.name: unknown 'seal-leek' (did you mean 'seal-leak'?); known: "
    )
    assert "link-loss" in error


def test_a_fault_named_alone_is_that_fault_from_the_start_at_its_defaults() -> None:
    alone = parse_config("sim:\n  faults: [seal-leak, apple-sway]\n", "f.yaml").sim.faults
    mapped = parse_config(
        "sim:\n  faults:\n    - name: seal-leak\n    - name: apple-sway\n", "f.yaml"
    ).sim.faults
    assert alone == mapped
    assert [f.name for f in alone] == ["seal-leak", "apple-sway"]
    (error,) = _errors("sim:\n  faults:\n    - seal-leek\n")
    assert error.startswith(
        "bad.yaml:3: sim.faults.0: unknown 'seal-leek' (did you mean 'seal-leak'?)"
    )


def test_wrong_type_is_refused_not_coerced() -> None:
    (error,) = _errors('control:\n  k2_per_s: "8"\n')
    assert error.startswith("bad.yaml:2: control.k2_per_s: ")


def test_yaml_1_1_no_is_not_a_string() -> None:
    (error,) = _errors("control:\n  law: no\n")
    assert error.startswith("bad.yaml:2: control.law: ")


def test_every_error_is_reported_at_once() -> None:
    errors = _errors("arm:\n  d1_m: -1\ncontrol:\n  k1_per_s: 0\n  bogus: 1\nsim:\n  seed: x\n")
    assert [e.split(": ")[0] + ": " + e.split(": ")[1] for e in errors] == [
        "bad.yaml:2: arm.d1_m",
        "bad.yaml:4: control.k1_per_s",
        "bad.yaml:5: control.bogus",
        "bad.yaml:7: sim.seed",
    ]


def test_union_field_errors_fold_into_one_line() -> None:
    (error,) = _errors("control:\n  trajectory:\n    duration_s: quick\n")
    assert error.startswith("bad.yaml:3: control.trajectory.duration_s: ")
    assert "'fastest'" in error


def test_step_rate_the_board_cannot_make_is_refused() -> None:
    (error,) = _errors("arm:\n  pan:\n    max_velocity_deg_s: 500\n")
    assert "steps/s, above max_step_rate_hz" in error


def test_home_outside_limits_is_refused() -> None:
    (error,) = _errors("arm:\n  home:\n    tilt_deg: 40\n")
    assert "home.tilt_deg 40.0 is outside" in error


def test_not_a_mapping_and_broken_yaml() -> None:
    assert _errors("- 1\n- 2\n") == ["bad.yaml:1: (top level): expected a mapping of sections"]
    (error,) = _errors("arm: [1,\n")
    assert error.startswith("bad.yaml:")
    assert "(yaml)" in error


def test_missing_file_is_a_config_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"no-such\.yaml"):
        load_config(tmp_path / "no-such.yaml")


def test_empty_file_is_the_defaults() -> None:
    assert parse_config("") == HarvestdConfig()


def test_sim_yaml_is_the_built_in_defaults(capsys: pytest.CaptureFixture[str]) -> None:
    """configs/sim.yaml documents the defaults field by field: it must stay what
    ``harvestd show-config`` prints (regenerate: ``harvestd show-config > configs/sim.yaml``)."""
    from harvestd.cli import main

    shipped = REPO / "configs" / "sim.yaml"
    assert load_config(shipped) == HarvestdConfig()
    assert main(["show-config"]) == 0
    assert capsys.readouterr().out == shipped.read_text()


def test_show_config_output_is_a_valid_config() -> None:
    from harvestd.config.template import render_config

    text = render_config(HarvestdConfig(), "header")
    assert parse_config(text) == HarvestdConfig()
    assert "# pan-tilt centre to tube mouth (> 0.0, <= 3.0)" in text


def test_show_config_gives_each_section_its_whole_first_paragraph() -> None:
    from harvestd.config.template import render_config

    lines = render_config(HarvestdConfig()).splitlines()
    at = lines.index("  pan:")  # arm.pan, whose docstring's first paragraph takes three lines
    comment = []
    for line in reversed(lines[:at]):
        if not line.lstrip().startswith("#"):
            break
        comment.insert(0, line.strip().removeprefix("# "))
    doc = (type(HarvestdConfig().arm.pan).__doc__ or "").split("\n\n")[0]
    assert len(comment) > 1
    assert " ".join(comment) == " ".join(doc.split())


@pytest.mark.parametrize(
    "text", ["a: &a [*a]\n", "sim: &s {seed: *s}\n", "l0: &l0 [x]\nl1: &l1 [*l0, *l0]\n"]
)
def test_aliases_are_refused_before_they_expand(text: str) -> None:
    (error,) = _errors(text)
    assert "aliases" in error
    assert error.startswith("bad.yaml:")
