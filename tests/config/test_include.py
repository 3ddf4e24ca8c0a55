"""A configuration that includes others: the included values win, paths are relative to the
including file, a missing required file, a loop or a bad include are clear errors."""

from __future__ import annotations

from pathlib import Path

import pytest

from harvestd.config import load_config
from harvestd.config.marker import MarkerConfig
from harvestd.errors import ConfigError


def _write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def test_the_included_file_is_laid_over_the_including_one(tmp_path: Path) -> None:
    _write(tmp_path / "cal" / "calibration.yaml", "camera:\n  extrinsics:\n    x_m: -0.31\n")
    main = _write(
        tmp_path / "robot.yaml",
        "include: [cal/calibration.yaml]\n"
        "camera:\n  fps: 15.0\n  extrinsics:\n    x_m: -0.2\n    y_m: 0.1\n",
    )
    config = load_config(main)
    assert config.camera.extrinsics.x_m == -0.31  # the included file wins
    assert config.camera.extrinsics.y_m == 0.1  # what it does not set stays
    assert config.camera.fps == 15.0


def test_an_optional_include_may_be_absent_and_counts_once_present(tmp_path: Path) -> None:
    main = _write(tmp_path / "robot.yaml", "include_optional: [calibration.yaml]\n")
    assert load_config(main).marker.x_m == MarkerConfig().x_m
    _write(tmp_path / "calibration.yaml", "marker:\n  x_m: -0.125\n")
    assert load_config(main).marker.x_m == -0.125


def test_a_missing_required_include_names_the_file_and_line(tmp_path: Path) -> None:
    main = _write(tmp_path / "robot.yaml", "camera:\n  fps: 15.0\ninclude: [nowhere.yaml]\n")
    with pytest.raises(ConfigError) as info:
        load_config(main)
    assert info.value.errors == [
        f"{main}:3: include: nowhere.yaml: no such file ({tmp_path / 'nowhere.yaml'})"
    ]


def test_an_error_in_an_included_file_names_that_file(tmp_path: Path) -> None:
    inner = _write(tmp_path / "calibration.yaml", "camera:\n  extrinsics:\n    x_m: far\n")
    main = _write(tmp_path / "robot.yaml", "include: [calibration.yaml]\n")
    with pytest.raises(ConfigError) as info:
        load_config(main)
    assert len(info.value.errors) == 1
    assert info.value.errors[0].startswith(f"{inner}:3: camera.extrinsics.x_m: ")


def test_an_include_loop_is_an_error(tmp_path: Path) -> None:
    a = _write(tmp_path / "a.yaml", "include: [b.yaml]\n")
    _write(tmp_path / "b.yaml", "include_optional: [a.yaml]\n")
    with pytest.raises(
        ConfigError, match=r"include_optional: include loop \(.*a\.yaml -> .*b\.yaml -> .*a\.yaml\)"
    ):
        load_config(a)
    itself = _write(tmp_path / "self.yaml", "include: [self.yaml]\n")
    with pytest.raises(ConfigError, match="include loop"):
        load_config(itself)


def test_includes_nest_and_apply_in_order(tmp_path: Path) -> None:
    _write(tmp_path / "inner.yaml", "marker:\n  id: 3\n")
    _write(tmp_path / "first.yaml", "include: [inner.yaml]\nmarker:\n  id: 2\n  size_m: 0.05\n")
    _write(tmp_path / "second.yaml", "marker:\n  size_m: 0.06\n")
    main = _write(tmp_path / "robot.yaml", "include: [first.yaml, second.yaml]\n")
    config = load_config(main)
    assert config.marker.id == 3
    assert config.marker.size_m == 0.06


@pytest.mark.parametrize("value", ["calibration.yaml", "[1, 2]", "['']", "{a: b}"])
def test_an_include_that_is_not_a_list_of_paths_is_an_error(tmp_path: Path, value: str) -> None:
    main = _write(tmp_path / "robot.yaml", f"camera:\n  fps: 15.0\ninclude: {value}\n")
    with pytest.raises(ConfigError) as info:
        load_config(main)
    assert info.value.errors == [f"{main}:3: include: expected a list of file paths"]


def test_the_robots_configuration_includes_its_calibration_optionally() -> None:
    robot = Path(__file__).resolve().parents[2] / "configs" / "robot.yaml"
    assert "include_optional: [calibration.yaml]" in robot.read_text()
    assert load_config(robot).drivers.kind == "serial"
