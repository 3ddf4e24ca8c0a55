"""The service: where its control socket and pick log live, request limits, the watchdog."""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Literal

from pydantic import Field

from harvestd.config.base import Section

SOCKET_NAME = "control.sock"
DB_NAME = "picks.db"
DEFAULT_RUNTIME_DIR = "/run/harvestd"
DEFAULT_STATE_DIR = "/var/lib/harvestd"
SOCKET_ENV = "HARVESTD_SOCKET"  # the socket for every command of this shell, daemon and clients


class DaemonConfig(Section):
    """``harvestd run`` and the clients that talk to it."""

    socket_path: str | None = Field(
        None,
        min_length=1,
        description="control socket ($HARVESTD_SOCKET comes first); default "
        "$RUNTIME_DIRECTORY/control.sock, else /run/harvestd/control.sock",
    )
    db_path: str | None = Field(
        None,
        min_length=1,
        description="pick log (SQLite); default $STATE_DIRECTORY/picks.db, else "
        "/var/lib/harvestd/picks.db",
    )
    db_synchronous: Literal["normal", "full"] = Field(
        "full",
        description="SQLite synchronous mode in WAL: 'normal' survives a killed process, "
        "'full' also a power cut (one fsync per pick, done off the event loop)",
    )
    request_max_bytes: int = Field(
        4096, ge=256, le=1_048_576, description="longest request line; longer ones get too_large"
    )
    max_clients: int = Field(
        16,
        ge=1,
        le=1024,
        description="concurrent control connections; as many again are let in for stop and "
        "e-stop only, which no limit refuses",
    )
    client_rate_hz: float = Field(
        50.0,
        gt=0.0,
        le=10_000.0,
        description="requests a second one connection is served at (a burst of as many); "
        "faster ones wait their turn. Stop and e-stop are never paced",
    )
    total_rate_hz: float = Field(
        400.0,
        gt=0.0,
        le=100_000.0,
        description="requests a second all connections together are served at: what the "
        "socket may take of the event loop the control loop runs on",
    )
    idle_timeout_s: float = Field(
        30.0,
        gt=0.0,
        le=3600.0,
        description="a connection with no request in flight, not watching events, is closed "
        "after this long",
    )
    client_queue_max: int = Field(
        1000,
        ge=10,
        le=100_000,
        description="unsent replies and events per client before a slow client is dropped",
    )
    watchdog_ping_fraction: float = Field(
        0.5, ge=0.1, le=0.9, description="WATCHDOG=1 every this fraction of WATCHDOG_USEC"
    )
    stop_timeout_s: float = Field(
        5.0, gt=0.0, le=60.0, description="SIGTERM: longest wait for the motion to stop safely"
    )


def _first_dir(env: Mapping[str, str], name: str, fallback: str) -> Path:
    # systemd sets e.g. STATE_DIRECTORY to a colon-separated list when several are declared.
    value = env.get(name, "")
    first = value.split(":", 1)[0]
    return Path(first or fallback)


def socket_path(config: DaemonConfig, env: Mapping[str, str] | None = None) -> Path:
    """The control socket's path (``--socket`` aside): ``$HARVESTD_SOCKET``, else the
    configured one, else in the service's runtime directory."""
    env = os.environ if env is None else env
    if env.get(SOCKET_ENV):
        return Path(env[SOCKET_ENV])
    if config.socket_path is not None:
        return Path(config.socket_path)
    return _first_dir(env, "RUNTIME_DIRECTORY", DEFAULT_RUNTIME_DIR) / SOCKET_NAME


def db_path(config: DaemonConfig, env: Mapping[str, str] | None = None) -> Path:
    """The pick log's path: the configured one, or in the service's state directory."""
    if config.db_path is not None:
        return Path(config.db_path)
    env = os.environ if env is None else env
    return _first_dir(env, "STATE_DIRECTORY", DEFAULT_STATE_DIR) / DB_NAME
