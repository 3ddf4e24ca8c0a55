"""Fuzzing the YAML loader: random text, byte-mutated ``configs/sim.yaml`` and structurally
mutated configs (a value replaced, a key deleted, renamed or added) give a config or a
``ConfigError`` whose lines are ``file:line: field.path: message``, nothing else; and a command
given a bad config fails before any device is opened."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from harvestd.cli import main
from harvestd.config import HarvestdConfig, parse_config
from harvestd.drivers import robot as registry
from harvestd.errors import ConfigError
from tests.fuzz import probe
from tests.fuzz.mutations import EDITS, apply_edits

SIM_YAML = (Path(__file__).resolve().parents[2] / "configs" / "sim.yaml").read_text()
SIM_DATA: dict[str, Any] = yaml.safe_load(SIM_YAML)
SOURCE = "fuzz.yaml"
# Keys are the user's text and may hold colons: a line is "file:line: " then the path, ": ",
# and the message.
ERROR_LINE = re.compile(rf"^{re.escape(SOURCE)}:\d+: (?P<rest>\S.*: \S.*)")

FUZZ = settings(max_examples=200, deadline=None)
# Parsing configs/sim.yaml (474 lines, pure-Python YAML) takes ~60 ms.
FUZZ_SIM = settings(max_examples=60, deadline=None)


def load(text: str) -> HarvestdConfig | ConfigError:
    """``parse_config``, with its one typed error as a value (anything else escapes)."""
    try:
        return parse_config(text, SOURCE)
    except ConfigError as exc:
        return exc


def error_rests(error: ConfigError) -> list[str]:
    """Each error line after its ``file:line: ``, checking the form of every line."""
    rests = []
    for line in error.errors:
        match = ERROR_LINE.match(line)
        assert match is not None, f"not 'file:line: path: message': {line!r}"
        rests.append(match["rest"])
    return rests


# YAML-ish text: the config's own words and YAML's punctuation (anchors and aliases have
# their own tests below).
_TOKENS = st.sampled_from(
    [*SIM_DATA, "seed", "faults", "name", "link-loss", "rate_hz", "1", "-3", "1e400", ".nan",
     "no", "010", "null", "~", '"x"', "'", ":", ": ", "\n", "  ", "- ", "[", "]", "{", "}",
     ",", "#", "!!str", "!!binary", "|", ">", "\t", "?", "%YAML 1.1", "---", "..."]
)  # fmt: skip


@FUZZ
@given(st.text(max_size=200) | st.lists(_TOKENS, max_size=40).map("".join))
def test_random_text_is_a_config_or_a_config_error(text: str) -> None:
    result = load(text)
    if isinstance(result, ConfigError):
        assert result.errors
        error_rests(result)


@FUZZ_SIM
@given(EDITS)
def test_byte_mutations_of_the_sim_config_give_a_config_or_a_config_error(edits: Any) -> None:
    text = apply_edits(SIM_YAML.encode(), edits).decode("utf-8", errors="replace")
    result = load(text)
    if isinstance(result, ConfigError):
        error_rests(result)


def _leaves(data: Any, path: tuple[str | int, ...] = ()) -> list[tuple[str | int, ...]]:
    if isinstance(data, dict):
        return [p for k, v in data.items() for p in _leaves(v, (*path, k))] or [path]
    if isinstance(data, list):
        return [p for i, v in enumerate(data) for p in _leaves(v, (*path, i))] or [path]
    return [path]


LEAVES = _leaves(SIM_DATA)
SCALARS = (
    st.none()
    | st.booleans()
    | st.integers(-(10**12), 10**12)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=12)
    | st.lists(st.integers(), max_size=3)
    | st.dictionaries(st.text(max_size=5), st.integers(), max_size=2)
)


def _parent(data: Any, path: tuple[str | int, ...]) -> Any:
    for key in path[:-1]:
        data = data[key]
    return data


@st.composite
def structural(draw: st.DrawFn) -> tuple[str, tuple[str | int, ...], dict[str, Any]]:
    """A deep copy of configs/sim.yaml's data with one leaf changed: (what, where, data)."""
    data = yaml.safe_load(SIM_YAML)
    path = draw(st.sampled_from(LEAVES))
    what = draw(st.sampled_from(["replace", "delete", "rename", "add"]))
    parent, key = _parent(data, path), path[-1]
    if what == "replace" or isinstance(parent, list):
        what = "replace"
        parent[key] = draw(SCALARS)
    elif what == "delete":
        del parent[key]
    elif what == "rename":
        parent[f"{key}x"] = parent.pop(key)
        path = (*path[:-1], f"{key}x")
    else:
        parent["extra_field"] = draw(SCALARS)
        path = (*path[:-1], "extra_field")
    return what, path, data


@FUZZ_SIM
@given(structural())
def test_a_changed_field_is_loaded_or_named_in_the_error(
    change: tuple[str, tuple[str | int, ...], dict[str, Any]],
) -> None:
    what, path, data = change
    result = load(yaml.safe_dump(data, sort_keys=False))
    dotted = ".".join(str(p) for p in path)
    if isinstance(result, HarvestdConfig):
        # Accepted: a bound-respecting new value, or a defaulted field deleted; never an
        # unknown key.
        assert what in ("replace", "delete"), f"{what} {dotted} was accepted"
        return
    rests = error_rests(result)
    if what in ("rename", "add"):
        assert any(r.startswith(f"{dotted}: ") for r in rests), (dotted, result.errors)
    else:
        # The error is at the field, or at the section whose rule it broke.
        section = str(path[0])
        assert any(r.startswith((f"{section}: ", f"{section}.")) for r in rests), (
            dotted,
            result.errors,
        )


def test_a_recursive_alias_is_a_config_error() -> None:
    for text in ("a: &a [*a]\n", "sim: &s {seed: *s}\n"):
        with pytest.raises(ConfigError) as info:
            parse_config(text, SOURCE)
        error_rests(info.value)


def test_a_character_yaml_refuses_is_one_error_line_at_its_line() -> None:
    text = SIM_YAML.replace("seed: 1", "seed: 1\x08", 1)
    line = 1 + SIM_YAML[: SIM_YAML.index("seed: 1")].count("\n")
    with pytest.raises(ConfigError) as info:
        parse_config(text, SOURCE)
    (error,) = info.value.errors
    assert "\n" not in error
    assert error.startswith(f"{SOURCE}:{line}: (yaml): ")


def _alias_bomb(levels: int, width: int = 9) -> str:
    lines = ['l0: &l0 ["lol"]']
    for i in range(1, levels):
        lines.append(f"l{i}: &l{i} [" + ", ".join([f"*l{i - 1}"] * width) + "]")
    return "\n".join(lines) + "\n"


_BOMB_RUN = """
import sys
from harvestd.config import parse_config
from harvestd.errors import ConfigError
try:
    parse_config(sys.stdin.read(), "bomb.yaml")
except ConfigError as exc:
    print(exc.errors[0])
"""


def test_an_alias_bomb_is_refused_quickly() -> None:
    # 9^8 references in 9 lines: expanding them is an attack, not a configuration. Run in a
    # child process, so that a loader that does expand them costs this test 5 s, not hours.
    try:
        done = subprocess.run(
            [sys.executable, "-c", _BOMB_RUN],
            input=_alias_bomb(9),
            capture_output=True,
            text=True,
            timeout=5.0,
            check=False,
        )
    except subprocess.TimeoutExpired:
        pytest.fail("parsing a 9-line alias bomb took over 5 s")
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("bomb.yaml:")


@pytest.fixture
def probe_backend(monkeypatch: pytest.MonkeyPatch) -> list[HarvestdConfig]:
    """The ``sim`` backend replaced by the probe (the simulated robot, noted as opened)."""
    monkeypatch.setitem(registry.BACKENDS, "sim", "tests.fuzz.probe:open_probe_robot")
    probe.OPENED.clear()
    return probe.OPENED


@settings(
    max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(structural())
def test_a_bad_config_stops_a_command_before_any_device_is_opened(
    tmp_path_factory: pytest.TempPathFactory,
    probe_backend: list[HarvestdConfig],
    capsys: pytest.CaptureFixture[str],
    change: tuple[str, tuple[str | int, ...], dict[str, Any]],
) -> None:
    text = yaml.safe_dump(change[2], sort_keys=False)
    if isinstance(load(text), HarvestdConfig):
        return  # a valid change: running it is the harvest tests' business
    path = tmp_path_factory.mktemp("cfg") / "bad.yaml"
    path.write_text(text)
    capsys.readouterr()
    assert main(["sim", "--config", str(path), "--picks", "1", "--json"]) == 2
    out, err = capsys.readouterr()
    assert out == ""
    assert err.startswith(f"{path}:")
    assert probe_backend == []


def test_the_probe_sees_a_good_config_open_the_robot(
    tmp_path: Path, probe_backend: list[HarvestdConfig], capsys: pytest.CaptureFixture[str]
) -> None:
    # The control for the test above: the same command with the shipped config does open it.
    data = yaml.safe_load(SIM_YAML)
    data["camera"]["intrinsics"] = {  # a small frame: the pick is not what is tested here
        "width_px": 320, "height_px": 180, "fx_px": 227.5, "fy_px": 227.5, "cx_px": 160.0,
        "cy_px": 90.0,
    }  # fmt: skip
    path = tmp_path / "sim.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    assert main(["sim", "--config", str(path), "--picks", "1", "--json"]) in (0, 4)
    assert len(probe_backend) == 1
    assert capsys.readouterr().out.startswith("{")
