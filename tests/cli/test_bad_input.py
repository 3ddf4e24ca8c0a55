"""Bad input is a clear usage error (exit 2, or 3 for joints past their limits) that names what
is wrong: never a traceback, never a hang."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from harvestd.cli import main
from harvestd.config.loader import MAX_CONFIG_BYTES, MAX_ERRORS_LISTED, load_config
from harvestd.errors import ConfigError


def _error_of(path: Path | str) -> list[str]:
    with pytest.raises(ConfigError) as info:
        load_config(path)
    return info.value.errors


def test_a_config_that_is_not_utf8_names_the_file_and_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_bytes(b"arm:\n  d1_m: \xff\n")
    assert _error_of(bad) == [f"{bad}:2: (file): not UTF-8 text (byte 0xff)"]


def test_a_fifo_or_a_device_is_refused_without_waiting(tmp_path: Path) -> None:
    fifo = tmp_path / "config.yaml"
    os.mkfifo(fifo)  # nobody writes: reading it would wait for ever
    assert _error_of(fifo) == [f"{fifo}:0: (file): not a regular file"]
    assert _error_of("/dev/zero") == ["/dev/zero:0: (file): not a regular file"]


def test_a_config_past_the_size_cap_is_refused(tmp_path: Path) -> None:
    big = tmp_path / "big.yaml"
    big.write_text("# " + "x" * MAX_CONFIG_BYTES + "\n")
    assert _error_of(big) == [f"{big}:0: (file): larger than {MAX_CONFIG_BYTES} bytes"]


def test_a_number_too_large_to_read_is_a_config_error_at_its_line(tmp_path: Path) -> None:
    huge = tmp_path / "huge.yaml"
    huge.write_text("control:\n  max_overruns_in_row: " + "9" * 100_000 + "\n")
    (error,) = _error_of(huge)
    assert error.startswith(f"{huge}:2: (yaml): ")


def test_many_unknown_keys_list_a_bounded_number_of_errors(tmp_path: Path) -> None:
    keys = tmp_path / "keys.yaml"
    keys.write_text("".join(f"k{i}: 1\n" for i in range(2000)))
    errors = _error_of(keys)
    assert len(errors) == MAX_ERRORS_LISTED + 1
    assert errors[0] == f"{keys}:1: k0: unknown field"
    assert errors[-1] == f"{keys}: ... and {2000 - MAX_ERRORS_LISTED} more errors"


@pytest.mark.parametrize(
    ("argv", "says"),
    [
        (["fk", "inf", "0", "0"], "PAN_DEG: not a finite number: 'inf'"),
        (["fk", "0", "0", "nan", "--json"], "PRISMATIC_M: not a finite number: 'nan'"),
        (["ik", "0.7", "nan", "0"], "Y_M: not a finite number: 'nan'"),
        (["sim", "--picks", "-1"], "--picks: must be at least 1, got -1"),
        (["sim", "--picks", "0"], "--picks: must be at least 1, got 0"),
    ],
)
def test_numbers_that_mean_nothing_are_usage_errors(
    argv: list[str], says: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exited:
        main(argv)
    assert exited.value.code == 2
    assert says in capsys.readouterr().err


def test_fk_refuses_joints_past_their_limits_unless_asked(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert main(["fk", "1e308", "0", "0"]) == 3
    assert "pan needs 1e+308 deg, outside its limit [-25.00, 25.00] deg" in capsys.readouterr().err
    assert main(["fk", "30", "0", "0", "--no-limits", "--json"]) == 0
    assert capsys.readouterr().out.startswith('{"x_m": ')
