"""A ``harvestd run --http`` child for the dashboard's tests, and a plain HTTP client."""

from __future__ import annotations

import json
import urllib.error
import urllib.request
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tests.service.test_daemon import CONFIG, DaemonProcess, status

# The service tests' robot (short moves, no detach retry), with one apple in view.
HTTP_CONFIG = CONFIG.replace("sim:\n  scene: {apples: 3}\n", "sim:\n  scene: {apples: 1}\n")
assert HTTP_CONFIG != CONFIG
HTTP_TIMEOUT_S = 60.0


@dataclass
class Reply:
    status: int
    headers: dict[str, str]
    body: bytes

    def json(self) -> Any:
        return json.loads(self.body)


def http(
    method: str, url: str, body: dict[str, Any] | bytes | None = None, token: str | None = None
) -> Reply:
    """One HTTP request; error statuses are replies too."""
    data = body if isinstance(body, bytes | None) else json.dumps(body).encode()
    request = urllib.request.Request(url, data=data, method=method)
    if token is not None:
        request.add_header("Authorization", f"Bearer {token}")
    try:
        with urllib.request.urlopen(request, timeout=HTTP_TIMEOUT_S) as response:
            return Reply(response.status, dict(response.headers), response.read())
    except urllib.error.HTTPError as exc:
        with exc:
            return Reply(exc.code, dict(exc.headers), exc.read())


class HttpDaemon(DaemonProcess):
    """``harvestd run --http 127.0.0.1:0`` (any free port): its URL from ``status``, its token
    from the file it wrote."""

    def __init__(self, home: Path, config: str = HTTP_CONFIG) -> None:
        super().__init__(home, config, args=("--http", "127.0.0.1:0"))
        self.url = ""
        self.token_path = home / "http.token"

    def wait_listening(self, timeout_s: float | None = None) -> None:
        if timeout_s is None:
            super().wait_listening()
        else:
            super().wait_listening(timeout_s)
        self.url = status(self)["dashboard"]

    @property
    def token(self) -> str:
        return self.token_path.read_text().strip()

    def command(self, body: dict[str, Any] | bytes, token: str | None = "") -> Reply:
        """POST a request; with the daemon's token unless ``token`` is given (None: none)."""
        return http("POST", self.url + "api/request", body, self.token if token == "" else token)

    def get(self, path: str) -> Reply:
        return http("GET", self.url + path)
