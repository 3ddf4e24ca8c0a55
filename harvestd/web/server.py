"""The dashboard's server inside the daemon's lifecycle.

``listen(address)`` binds the TCP socket before the robot is brought up (a taken port is an
error at once, not after homing); ``DashboardServer(service, sock, ...)`` serves it once the
daemon is ready (``async with``): the token file written first, the live streams ended, the
connections closed and the token removed on the way out.
"""

from __future__ import annotations

import socket
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Self

from aiohttp import web

from harvestd.config.daemon import HttpAddress
from harvestd.errors import DashboardError
from harvestd.events import Event
from harvestd.logs import get_logger
from harvestd.web.access import TokenFile
from harvestd.web.app import Dashboard

if TYPE_CHECKING:
    from harvestd.daemon import Service

log = get_logger("harvestd.web")

_SHUTDOWN_S = 1.0  # at close, longest wait for requests in flight before they are cancelled


def listen(address: HttpAddress) -> socket.socket:
    """A TCP socket listening at ``address``; ``DashboardError`` naming it if it cannot."""
    family = socket.AF_INET6 if ":" in address.host else socket.AF_INET
    try:
        return socket.create_server((address.host, address.port), family=family)
    except OSError as exc:
        raise DashboardError(f"--http {address.host}:{address.port}: cannot listen: {exc}") from exc


class DashboardServer:
    """Serves the dashboard of ``service`` on ``sock`` (bound at ``address``), its commands
    under the token written to ``token_path``."""

    def __init__(
        self, service: Service, sock: socket.socket, address: HttpAddress, token_path: Path
    ) -> None:
        self.address = address
        self.port = int(sock.getsockname()[1])
        self.url = address.url(self.port)
        self.token = TokenFile(token_path)
        self.dashboard = Dashboard(
            service,
            self.token,
            loopback=address.loopback,
            reads_need_token=not address.loopback,
        )
        self._sock = sock
        self._runner: web.AppRunner | None = None

    def publish(self, event: Event) -> None:
        self.dashboard.feed.publish(event)

    async def __aenter__(self) -> Self:
        try:
            self.token.write()
        except OSError as exc:
            self._sock.close()
            raise DashboardError(f"{self.token.path}: cannot write the token: {exc}") from exc
        runner = web.AppRunner(
            self.dashboard.application(), access_log=None, shutdown_timeout=_SHUTDOWN_S
        )
        try:
            await runner.setup()
            await web.SockSite(runner, self._sock).start()
        except BaseException:
            await runner.cleanup()
            self.token.remove()
            self._sock.close()
            raise
        self._runner = runner
        log.info(
            "dashboard listening",
            url=self.url,
            token_file=str(self.token.path),
            reads_need_token=not self.address.loopback,
        )
        return self

    async def __aexit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        runner, self._runner = self._runner, None
        self.dashboard.feed.close()  # the live streams end, so the close does not wait on them
        try:
            if runner is not None:
                await runner.cleanup()
        finally:
            self.dashboard.images.close()
            self.token.remove()
            self._sock.close()
