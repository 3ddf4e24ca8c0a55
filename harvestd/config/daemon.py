"""The service: where its control socket and pick log live, request limits, the watchdog,
the dashboard's address."""

from __future__ import annotations

import ipaddress
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from pydantic import Field, field_validator

from harvestd.config.base import Section

SOCKET_NAME = "control.sock"
DB_NAME = "picks.db"
DEFAULT_RUNTIME_DIR = "/run/harvestd"
DEFAULT_STATE_DIR = "/var/lib/harvestd"
DEFAULT_HTTP_HOST = "127.0.0.1"


@dataclass(frozen=True, slots=True)
class HttpAddress:
    """Where the dashboard listens: an IP address (or ``localhost``) and a TCP port (0: any
    free one)."""

    host: str
    port: int

    @property
    def loopback(self) -> bool:
        """Whether only this machine can reach it (127.0.0.0/8, ::1, localhost)."""
        return self.host == "localhost" or ipaddress.ip_address(self.host).is_loopback

    def url(self, port: int | None = None) -> str:
        """``http://host:port/`` (``port``: the one bound, when the address asked for 0)."""
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port if port is None else port}/"


def parse_http_address(text: str) -> HttpAddress:
    """``PORT`` (on 127.0.0.1), ``HOST:PORT`` or ``[IPv6]:PORT``; ``ValueError`` naming what is
    wrong. HOST is an IP address or ``localhost``: a name would resolve to who knows what."""
    host, sep, port_text = text.rpartition(":")
    if not sep:
        host, port_text = DEFAULT_HTTP_HOST, text
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    elif ":" in host:
        raise ValueError(f"{text!r}: write an IPv6 address in brackets, as [::1]:8080")
    if not (port_text.isascii() and port_text.isdigit()) or not 0 <= int(port_text) <= 65535:
        raise ValueError(f"{text!r}: the port must be a number from 0 to 65535")
    if host != "localhost":
        try:
            host = str(ipaddress.ip_address(host))
        except ValueError:
            raise ValueError(
                f"{text!r}: the host must be an IP address or localhost, not {host!r}"
            ) from None
    return HttpAddress(host, int(port_text))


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
    http: str | None = Field(
        None,
        description="the dashboard and /metrics: HOST:PORT, or PORT on 127.0.0.1; off when "
        "null. Commands need the token the daemon writes beside the socket (http.token, 0600); "
        "on an address other than loopback reads need it too",
    )

    @field_validator("http")
    @classmethod
    def _http_address(cls, value: str | None) -> str | None:
        if value is not None:
            parse_http_address(value)
        return value

    @property
    def http_address(self) -> HttpAddress | None:
        return parse_http_address(self.http) if self.http is not None else None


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
