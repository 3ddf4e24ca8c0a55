"""The ``daemon:`` section: defaults under systemd's directories, overrides and bounds."""

from __future__ import annotations

from pathlib import Path

import pytest

from harvestd.config import parse_config
from harvestd.config.daemon import DaemonConfig, db_path, socket_path
from harvestd.errors import ConfigError


def test_paths_follow_systemds_directories_then_the_fixed_defaults() -> None:
    config = DaemonConfig()
    env = {"RUNTIME_DIRECTORY": "/run/harvestd", "STATE_DIRECTORY": "/var/lib/h:/var/lib/other"}
    assert socket_path(config, env) == Path("/run/harvestd/control.sock")
    assert db_path(config, env) == Path("/var/lib/h/picks.db")  # the first of several
    assert socket_path(config, {}) == Path("/run/harvestd/control.sock")
    assert db_path(config, {}) == Path("/var/lib/harvestd/picks.db")


def test_configured_paths_win() -> None:
    config = parse_config("daemon:\n  socket_path: /tmp/h.sock\n  db_path: ./picks.db\n").daemon
    env = {"RUNTIME_DIRECTORY": "/run/x", "STATE_DIRECTORY": "/var/lib/x"}
    assert (socket_path(config, env), db_path(config, env)) == (
        Path("/tmp/h.sock"),
        Path("picks.db"),
    )


def test_harvestd_socket_comes_before_the_configured_path() -> None:
    configured = parse_config("daemon:\n  socket_path: /tmp/h.sock\n").daemon
    env = {"HARVESTD_SOCKET": "/tmp/shell.sock", "RUNTIME_DIRECTORY": "/run/x"}
    assert socket_path(configured, env) == Path("/tmp/shell.sock")
    assert socket_path(DaemonConfig(), env) == Path("/tmp/shell.sock")
    assert socket_path(configured, {"HARVESTD_SOCKET": ""}) == Path("/tmp/h.sock")  # unset


@pytest.mark.parametrize(
    ("yaml", "field"),
    [
        ("daemon:\n  request_max_bytes: 10\n", "daemon.request_max_bytes"),
        ("daemon:\n  db_synchronous: off\n", "daemon.db_synchronous"),  # YAML 1.1: False
        ("daemon:\n  watchdog_ping_fraction: 1.5\n", "daemon.watchdog_ping_fraction"),
        ("daemon:\n  socket_path: ''\n", "daemon.socket_path"),
        ("daemon:\n  sockets: /tmp/x\n", "daemon.sockets"),
    ],
)
def test_bad_values_are_named_by_their_path(yaml: str, field: str) -> None:
    with pytest.raises(ConfigError) as error:
        parse_config(yaml, "robot.yaml")
    assert f"robot.yaml:2: {field}:" in str(error.value)
