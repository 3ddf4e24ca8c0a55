"""The dashboard over HTTP, in-process, on a ``Service`` over the simulated robot (wall clock):
reads, the token, commands through ``Service.handle`` and their HTTP statuses, the live stream,
the Host check, and reads off loopback. ``test_daemon_http.py`` runs it in ``harvestd run``."""

from __future__ import annotations

import contextlib
import json
import stat
from collections.abc import AsyncIterator, Coroutine
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import aiohttp
from aiohttp.test_utils import TestServer

from harvestd import clock
from harvestd.config.daemon import HttpAddress
from harvestd.daemon import Service
from harvestd.web import DashboardServer, listen, token_path
from harvestd.web.access import TokenFile
from harvestd.web.app import MAX_COMMANDS_IN_FLIGHT, Dashboard
from tests.service.test_daemon import OUT_OF_REACH
from tests.service.test_service import service_on
from tests.web.metrics_text import samples

T = TypeVar("T")
LOOPBACK = HttpAddress("127.0.0.1", 0)


@dataclass
class Served:
    service: Service
    server: DashboardServer
    http: aiohttp.ClientSession

    @property
    def token(self) -> str:
        return self.server.token.token

    def auth(self, token: str | None = None) -> dict[str, str]:
        return {"Authorization": f"Bearer {token or self.token}"}

    async def command(
        self, body: dict[str, Any] | bytes, token: str | None = None
    ) -> tuple[int, dict[str, Any]]:
        data = body if isinstance(body, bytes) else json.dumps(body).encode()
        async with self.http.post(
            self.server.url + "api/request", data=data, headers=self.auth(token)
        ) as response:
            return response.status, await response.json()

    async def get(self, path: str, **kwargs: Any) -> tuple[int, Any]:
        async with self.http.get(self.server.url + path, **kwargs) as response:
            if response.content_type == "application/json":
                return response.status, await response.json()
            return response.status, await response.read()


@contextlib.asynccontextmanager
async def served(tmp_path: Path) -> AsyncIterator[Served]:
    async with service_on(tmp_path) as service:
        sock = listen(LOOPBACK)
        server = DashboardServer(service, sock, LOOPBACK, token_path(service.socket_path))
        async with server, aiohttp.ClientSession() as http:
            service.web = server
            yield Served(service, server, http)


def run(main: Coroutine[Any, Any, T]) -> T:
    return clock.run(main, realtime=True)


def test_reads_need_nothing_on_loopback_and_the_page_warns_of_its_estop(tmp_path: Path) -> None:
    async def main() -> dict[str, Any]:
        async with served(tmp_path) as s:
            status, page = await s.get("")
            assert status == 200
            assert b"This page's E-STOP is not the hardware e-stop." in page
            for asset in ("static/dashboard.js", "static/dashboard.css"):
                assert (await s.get(asset))[0] == 200
            status, info = await s.get("api/info")
            assert (status, info["reads_need_token"]) == (200, False)
            assert info["token_file"] == str(tmp_path / "http.token")
            assert info["limits"]["pan_deg"] == [-25.0, 25.0]
            status, state = await s.get("api/state")
            assert status == 200
            status, missing = await s.get("api/frame.jpg")
            assert (status, missing["error"]["code"]) == (404, "not_found")
            return dict(state)

    state = run(main())
    assert state["status"]["state"] == "unhomed"
    assert state["status"]["dashboard"].startswith("http://127.0.0.1:")
    assert (state["frame"], state["target_base_m"], state["faults"]) == (None, None, [])


def test_a_command_without_the_right_token_is_refused_and_nothing_moves(tmp_path: Path) -> None:
    async def main() -> None:
        async with served(tmp_path) as s:
            before = await s.service.robot.counter.read()
            async with s.http.post(
                s.server.url + "api/request", data=b'{"request": "home"}'
            ) as response:
                assert response.status == 401
                assert response.headers["WWW-Authenticate"].startswith("Bearer")
                body = await response.json()
            assert body["error"]["code"] == "unauthorized"
            assert str(tmp_path / "http.token") in body["error"]["message"]
            status, wrong = await s.command({"request": "home"}, token="not-the-token")
            assert (status, wrong["error"]["code"]) == (403, "forbidden")
            status, wrong = await s.command({"request": "estop"}, token="not-the-token")
            assert status == 403
            after = await s.service.robot.counter.read()
            assert (s.service.session.state, s.service.session.fault_reason) == ("unhomed", None)
            assert list(s.service.session.records) == []
            assert (after.pan_counts, after.tilt_counts) == (before.pan_counts, before.tilt_counts)

    run(main())


def test_commands_go_through_the_service_and_errors_map_to_http_statuses(tmp_path: Path) -> None:
    async def main() -> list[tuple[int, dict[str, Any]]]:
        async with served(tmp_path) as s:
            big = json.dumps({"request": "stop", "id": "x" * 5000}).encode()
            return [
                await s.command({"request": "home", "id": 7}),
                await s.command({"request": "pick", "at": list(OUT_OF_REACH)}),
                await s.command(b'{"request": "pick"'),
                await s.command({"request": "dance"}),
                await s.command({"request": "watch"}),
                await s.command({"request": "pick", "at": [0.9, 0.05, 99.0]}),
                await s.command(big),
                await s.command({"request": "estop", "reason": "person near the tree"}),
                await s.command({"request": "pick", "at": [0.9, 0.05, 0.05]}),
                await s.command({"request": "reset"}),
                await s.command({"request": "stop"}),
            ]

    replies = run(main())
    codes = [(status, body["ok"], body.get("error", {}).get("code")) for status, body in replies]
    assert codes == [
        (200, True, None),
        (422, False, "unreachable"),
        (400, False, "bad_request"),
        (400, False, "unknown_request"),
        (400, False, "bad_request"),
        (400, False, "bad_request"),
        (413, False, "too_large"),
        (200, True, None),
        (409, False, "not_ready"),
        (200, True, None),
        (200, True, None),
    ]
    home, unreachable = replies[0][1], replies[1][1]
    assert (home["id"], home["state"]) == (7, "idle")
    assert home["reference_valid"] is True
    assert "pan" in unreachable["error"]["message"]
    assert replies[4][1]["error"]["message"] == "watch: read /api/events instead"
    assert replies[7][1]["state"] == "faulted"
    assert replies[8][1]["error"]["fault_kind"] == "estop"
    assert (replies[9][1]["state"], replies[10][1]["was_moving"]) == ("idle", False)


def test_stop_and_estop_are_never_refused_for_load(tmp_path: Path) -> None:
    async def main() -> list[tuple[int, dict[str, Any]]]:
        async with served(tmp_path) as s:
            s.server.dashboard._commands_in_flight = MAX_COMMANDS_IN_FLIGHT  # all taken
            return [
                await s.command({"request": "home"}),
                await s.command({"request": "stop"}),
                await s.command({"request": "estop"}),
            ]

    home, stop, estop = run(main())
    assert (home[0], home[1]["error"]["code"]) == (429, "busy")
    assert f"{MAX_COMMANDS_IN_FLIGHT} commands already in flight" in home[1]["error"]["message"]
    assert (stop[0], stop[1]["was_moving"]) == (200, False)
    assert (estop[0], estop[1]["state"]) == (200, "faulted")


def test_on_loopback_a_host_header_that_names_another_host_is_refused(tmp_path: Path) -> None:
    async def main() -> tuple[int, Any, int]:
        async with served(tmp_path) as s:
            refused = await s.get("api/state", headers={"Host": "harvest.example:8080"})
            fine = await s.get("api/state", headers={"Host": f"localhost:{s.server.port}"})
            return refused[0], refused[1], fine[0]

    refused, body, fine = run(main())
    assert (refused, body["error"]["code"], fine) == (403, "forbidden", 200)
    assert "answers loopback names only" in body["error"]["message"]


def test_the_live_stream_relays_the_session_events_and_the_state(tmp_path: Path) -> None:
    async def main() -> list[tuple[str, dict[str, Any]]]:
        seen: list[tuple[str, dict[str, Any]]] = []
        async with served(tmp_path) as s, s.http.get(s.server.url + "api/events") as response:
            assert response.headers["Content-Type"] == "text/event-stream"
            name = ""
            async for raw in response.content:
                line = raw.decode().rstrip("\n")
                if line.startswith("event: "):
                    name = line[7:]
                elif line.startswith("data: "):
                    seen.append((name, json.loads(line[6:])))
                    if len(seen) == 1:  # the state came first: now an e-stop
                        status, _ = await s.command({"request": "estop"})
                        assert status == 200
                    if name == "session" and seen[-1][1].get("state") == "faulted":
                        break
        return seen

    seen = run(main())
    assert seen[0][0] == "state"
    assert seen[0][1]["status"]["state"] == "unhomed"
    assert seen[-1] == (
        "session",
        {
            "event": "state",
            "state": "faulted",
            "fault": "estop: operator e-stop",
            "fault_kind": "estop",
        },
    )


def test_the_token_file_lives_as_long_as_the_server(tmp_path: Path) -> None:
    async def main() -> tuple[int, str, str]:
        async with served(tmp_path) as s:
            path = tmp_path / "http.token"
            mode = stat.S_IMODE(path.stat().st_mode)
            assert path.read_text().strip() == s.token
            _, exposition = await s.get("metrics")
            url = s.server.url
        return mode, exposition.decode(), url

    mode, exposition, url = run(main())
    assert mode == 0o600
    assert not (tmp_path / "http.token").exists()
    assert samples(exposition)[("harvestd_state", (("state", "unhomed"),))] == 1.0

    async def closed() -> bool:
        async with aiohttp.ClientSession() as http:
            try:
                await http.get(url)
            except aiohttp.ClientConnectionError:
                return True
            return False

    assert run(closed())  # nothing listens any more


def test_off_loopback_reads_need_the_token_too_but_the_page_itself_does_not(
    tmp_path: Path,
) -> None:
    async def main() -> dict[str, int]:
        async with service_on(tmp_path) as service:
            token = TokenFile(tmp_path / "http.token")
            dashboard = Dashboard(service, token, loopback=False, reads_need_token=True)
            server = TestServer(dashboard.application(), host="127.0.0.1")
            bearer = {"Authorization": f"Bearer {token.token}"}
            got: dict[str, int] = {}
            async with server, aiohttp.ClientSession() as http:
                for path in ("/", "/static/dashboard.js", "/api/state", "/metrics"):
                    async with http.get(server.make_url(path)) as response:
                        got[path] = response.status
                    async with http.get(server.make_url(path), headers=bearer) as response:
                        got[path + " with token"] = response.status
            dashboard.images.close()
            return got

    assert run(main()) == {
        "/": 200,
        "/ with token": 200,
        "/static/dashboard.js": 200,
        "/static/dashboard.js with token": 200,
        "/api/state": 401,
        "/api/state with token": 200,
        "/metrics": 401,
        "/metrics with token": 200,
    }
