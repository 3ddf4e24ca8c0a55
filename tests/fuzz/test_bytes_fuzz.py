"""Arbitrary bytes, not just text: a configuration file, a request line, a pick-log file and the
CLI's number arguments either work or give the typed error that names what is wrong."""

from __future__ import annotations

import tempfile
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from harvestd.api import parse_request
from harvestd.cli import main
from harvestd.config import HarvestdConfig, load_config
from harvestd.errors import ApiError, ConfigError, PickLogError
from harvestd.picklog import PickLog

REPO = Path(__file__).resolve().parents[2]
SIM_YAML = (REPO / "configs" / "sim.yaml").read_bytes()


def _config_outcome(path: Path) -> list[str]:
    """The errors loading ``path`` gives: none for a config."""
    try:
        assert isinstance(load_config(path), HarvestdConfig)
    except ConfigError as exc:
        return exc.errors
    return []


def _picklog_outcome(path: Path) -> str:
    """What reading ``path`` as a pick log gives: "read", or the refusal."""
    try:
        with PickLog(path, readonly=True) as log:
            log.picks()
            log.sessions()
    except PickLogError as exc:
        return str(exc)
    return "read"


@settings(max_examples=300, deadline=None)
@given(
    st.binary(max_size=300)
    | st.tuples(st.integers(0, len(SIM_YAML)), st.binary(min_size=1, max_size=8)).map(
        lambda cut: SIM_YAML[: cut[0]] + cut[1] + SIM_YAML[cut[0] :]
    )
)
def test_any_bytes_as_a_config_file_are_a_config_or_a_config_error(data: bytes) -> None:
    with tempfile.TemporaryDirectory(prefix="harvestd-fuzz-") as home:
        path = Path(home) / "f.yaml"
        path.write_bytes(data)
        errors = _config_outcome(path)
    assert all(line.startswith(f"{path}:") for line in errors)


@settings(max_examples=500, deadline=None)
@given(st.binary(max_size=600))
def test_any_bytes_as_a_request_line_are_a_request_or_a_typed_error(line: bytes) -> None:
    parsed = parse_request(line)
    if isinstance(parsed, tuple):
        assert isinstance(parsed[0], ApiError)


@settings(max_examples=150, deadline=None)
@given(st.binary(max_size=4096))
def test_any_bytes_as_a_pick_log_are_read_or_refused_by_name(data: bytes) -> None:
    with tempfile.TemporaryDirectory(prefix="harvestd-fuzz-") as home:
        path = Path(home) / "picks.db"
        path.write_bytes(data)
        outcome = _picklog_outcome(path)
    assert outcome == "read" or outcome.startswith(str(path)), outcome


NUMBER = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-(10**30), 10**30).map(str),
    st.text(max_size=12),
)


@settings(max_examples=200, deadline=None)
@given(st.sampled_from(["fk", "ik"]), st.lists(NUMBER, min_size=3, max_size=3))
def test_any_numbers_to_ik_and_fk_exit_0_2_or_3(command: str, numbers: list[str]) -> None:
    try:
        code = main([command, "--", *numbers])
    except SystemExit as exc:  # argparse: a usage error
        code = int(exc.code or 0)
    assert code in (0, 2, 3)


@pytest.mark.parametrize("picks", ["-1", "0", "1e3", "x", "9" * 5000])
def test_sim_picks_that_mean_nothing_exit_2(picks: str) -> None:
    with pytest.raises(SystemExit) as exited:
        main(["sim", "--picks", picks])
    assert exited.value.code == 2
