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
        (["sim", "--seed", "x"], "--seed: not a whole number: 'x'"),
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


def test_ik_and_fk_name_themselves_in_their_refusals(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["ik", "5", "0", "0"]) == 3
    assert capsys.readouterr().err.startswith("harvestd ik: unreachable: prismatic needs")
    assert main(["fk", "90", "0", "0"]) == 3
    assert capsys.readouterr().err.startswith("harvestd fk: outside the limits: pan needs")


def test_sim_with_an_unusable_pick_log_is_a_usage_error_before_anything_runs(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "a-file").write_text("")  # where the log's directory would have to be
    (tmp_path / "empty.db").touch()
    for db, says in (
        (tmp_path / "a-file" / "picks.db", "cannot make its directory"),
        (tmp_path / "empty.db", "not a pick log"),
    ):
        assert main(["sim", "--picks", "1", "--db", str(db), "--json"]) == 2
        out, err = capsys.readouterr()
        assert out == ""  # no harvest ran, so no summary
        assert err.startswith(f"harvestd sim: {db}: {says}"), err
        assert err.count("\n") == 1, err  # one line, no traceback
