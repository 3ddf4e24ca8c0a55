"""The control server against a small real handler: a desk that runs one motion at a time and
really sleeps through it, publishing events as it goes."""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import random
import socket
import stat
from collections.abc import AsyncIterator, Mapping
from pathlib import Path
from typing import Any

import pytest
import structlog

from harvestd.api import (
    ControlClient,
    ControlServer,
    EstopRequest,
    HomeRequest,
    PickRequest,
    Request,
    StatusRequest,
    WatchRequest,
)
from harvestd.errors import (
    ApiError,
    ControlSocketError,
    DaemonUnreachable,
    ReplyCode,
    UnreachableError,
)
from harvestd.events import Event, PhaseEvent, RecordEvent, StateEvent

MOTION_S = 0.2


class ArmDesk:
    """One motion at a time, run as a task it owns; e-stop cancels it. Reach ends at x = 1.2 m."""

    def __init__(self) -> None:
        self.server: ControlServer | None = None
        self.state = "idle"
        self.motion: asyncio.Task[dict[str, Any]] | None = None
        self.moves = 0
        self.moving = asyncio.Event()  # set while a motion runs
        self.watch_requests = 0
        self._watched = asyncio.Condition()

    async def watchers_at(self, n: int) -> None:
        """Wait until ``n`` watch requests were answered (the server subscribes before replying)."""
        async with self._watched:
            await self._watched.wait_for(lambda: self.watch_requests >= n)
        await asyncio.sleep(0)  # let the server mark the connections as watching

    def _set(self, state: str) -> None:
        self.state = state
        assert self.server is not None
        self.server.publish(StateEvent(state))

    async def handle(self, request: Request) -> Mapping[str, Any]:
        if isinstance(request, WatchRequest):
            async with self._watched:
                self.watch_requests += 1
                self._watched.notify_all()
        if isinstance(request, StatusRequest | WatchRequest):
            return {"state": self.state, "busy": self.motion is not None}
        if isinstance(request, EstopRequest):
            if self.motion is not None:
                self.motion.cancel()
            self._set("faulted")
            return {"state": self.state}
        if isinstance(request, PickRequest | HomeRequest):
            if self.motion is not None:
                raise ApiError(ReplyCode.BUSY, f"a motion is running ({self.state})")
            if self.state == "faulted":
                raise ApiError(ReplyCode.NOT_READY, "faulted: reset first")
            at = request.at if isinstance(request, PickRequest) else None
            if at is not None and at[0] > 1.2:
                raise UnreachableError("prismatic", at[0] - 0.7, "[0, 0.61] m", unit="m")
            self.motion = asyncio.create_task(self._move(at), name="desk-motion")
            self.moving.set()
            try:
                return await asyncio.shield(self.motion)
            except asyncio.CancelledError:
                if self.motion.cancelled():
                    raise ApiError(ReplyCode.FAULT, "e-stop during the motion") from None
                raise
            finally:
                self.motion = None
                self.moving.clear()
        if request.request == "reset":
            self._set("idle")
            return {"state": self.state}
        raise ApiError(ReplyCode.NOT_READY, f"{request.request} not supported here")

    async def _move(self, at: tuple[float, float, float] | None) -> dict[str, Any]:
        assert self.server is not None
        for phase in ("approach", "detach"):
            self._set(phase + "ing")
            self.server.publish(PhaseEvent(phase, "start"))
            await asyncio.sleep(MOTION_S / 2)
            self.server.publish(PhaseEvent(phase, "end"))
        self.moves += 1
        self._set("idle")
        record = {"pick_id": f"p{self.moves}", "outcome": "picked", "at": at}
        self.server.publish(RecordEvent(f"p{self.moves}", "picked"))
        return {"records": [record]}


@pytest.fixture
async def served(tmp_path: Path) -> AsyncIterator[tuple[ControlServer, ArmDesk]]:
    desk = ArmDesk()
    server = ControlServer(tmp_path / "run" / "control.sock", desk, max_request_bytes=512)
    desk.server = server
    async with server:
        yield server, desk


async def raw(path: Path) -> tuple[asyncio.StreamReader, asyncio.StreamWriter]:
    return await asyncio.open_unix_connection(path)


async def read_json(reader: asyncio.StreamReader) -> dict[str, Any]:
    line = await asyncio.wait_for(reader.readline(), 2.0)
    assert line.endswith(b"\n"), line
    message: dict[str, Any] = json.loads(line)
    return message


async def close(writer: asyncio.StreamWriter) -> None:
    writer.close()
    with contextlib.suppress(OSError):
        await writer.wait_closed()


async def test_socket_is_mode_0660_even_under_a_permissive_umask(tmp_path: Path) -> None:
    old = os.umask(0)
    try:
        server = ControlServer(tmp_path / "control.sock", ArmDesk())
        await server.start()
    finally:
        os.umask(old)
    try:
        mode = os.stat(tmp_path / "control.sock").st_mode
        assert stat.S_ISSOCK(mode)
        assert stat.S_IMODE(mode) == 0o660
    finally:
        await server.close()
    assert not (tmp_path / "control.sock").exists()


async def test_malformed_and_oversized_requests_get_errors_and_the_connection_stays_up(
    served: tuple[ControlServer, ArmDesk],
) -> None:
    server, _ = served
    reader, writer = await raw(server.path)
    try:
        writer.write(b"garbage\n")
        assert (await read_json(reader))["error"]["code"] == "bad_request"
        writer.write(b'{"request": "dance", "id": 4}\n')
        assert await read_json(reader) == {
            "ok": False,
            "id": 4,
            "error": {"code": "unknown_request", "message": await _unknown_message()},
        }
        writer.write(b'{"request": "status", "pad": "' + b"x" * 2000 + b'"}\n')
        reply = await read_json(reader)
        assert reply["error"]["code"] == "too_large"
        writer.write(b'{"request": "status", "id": 7}\n')  # same connection, still served
        assert await read_json(reader) == {"ok": True, "id": 7, "state": "idle", "busy": False}
    finally:
        await close(writer)
    assert server.error_counts == {
        ReplyCode.BAD_REQUEST: 1,
        ReplyCode.UNKNOWN_REQUEST: 1,
        ReplyCode.TOO_LARGE: 1,
    }
    async with await ControlClient.connect(server.path) as client:  # and the server too
        assert (await client.status())["state"] == "idle"


async def _unknown_message() -> str:
    return "unknown request 'dance' (known: pick, status, home, measure, stop, estop, reset, watch)"


async def test_random_garbage_never_takes_the_server_down(
    served: tuple[ControlServer, ArmDesk],
) -> None:
    server, desk = served
    rng = random.Random(6)
    reader, writer = await raw(server.path)
    try:
        for _ in range(50):
            writer.write(rng.randbytes(rng.randrange(1, 200)) + b"\n")
        writer.write(b'{"request": "status", "id": "last"}\n')
        await writer.drain()
        for _ in range(100):
            message = await read_json(reader)
            if message.get("id") == "last":
                break
            assert message["ok"] is False
        assert message == {"ok": True, "id": "last", "state": "idle", "busy": False}
    finally:
        await close(writer)
    assert desk.moves == 0  # nothing moved because of it


async def test_a_second_motion_is_busy_while_the_first_runs(
    served: tuple[ControlServer, ArmDesk],
) -> None:
    server, desk = served
    events: list[Event] = []
    started = asyncio.Event()

    def on_event(event: Event) -> None:
        events.append(event)
        started.set()

    async with (
        await ControlClient.connect(server.path) as first,
        await ControlClient.connect(server.path) as second,
    ):
        picking = asyncio.create_task(first.pick((0.9, 0.1, 0.2), on_event), name="test-pick")
        await asyncio.wait_for(started.wait(), 2.0)
        with pytest.raises(ApiError) as busy:
            await second.pick()
        assert busy.value.code == ReplyCode.BUSY
        with pytest.raises(ApiError) as busy_home:
            await second.home()
        assert busy_home.value.code == ReplyCode.BUSY
        assert (await second.status())["busy"] is True  # other requests still served
        reply = await picking
    assert reply == {"records": [{"pick_id": "p1", "outcome": "picked", "at": [0.9, 0.1, 0.2]}]}
    assert desk.moves == 1
    # The picking client saw the motion's events before its reply.
    assert [e.kind for e in events] == [
        "state", "phase", "phase", "state", "phase", "phase", "state", "record",
    ]  # fmt: skip


async def test_events_reach_every_watcher(served: tuple[ControlServer, ArmDesk]) -> None:
    server, desk = served

    async def watch(client: ControlClient, seen: list[Event]) -> None:
        async for event in client.watch():
            seen.append(event)
            if isinstance(event, RecordEvent):
                return

    seen_a: list[Event] = []
    seen_b: list[Event] = []
    async with (
        await ControlClient.connect(server.path) as a,
        await ControlClient.connect(server.path) as b,
        await ControlClient.connect(server.path) as picker,
    ):
        watchers = [
            asyncio.create_task(watch(a, seen_a), name="test-watch-a"),
            asyncio.create_task(watch(b, seen_b), name="test-watch-b"),
        ]
        await desk.watchers_at(2)
        await picker.pick()
        await asyncio.wait_for(asyncio.gather(*watchers), 2.0)
    assert seen_a == seen_b
    assert [(e.kind, getattr(e, "state", None) or getattr(e, "phase", None)) for e in seen_a] == [
        ("state", "approaching"),
        ("phase", "approach"),
        ("phase", "approach"),
        ("state", "detaching"),
        ("phase", "detach"),
        ("phase", "detach"),
        ("state", "idle"),
        ("record", None),
    ]


async def test_an_idle_connection_gets_no_events(served: tuple[ControlServer, ArmDesk]) -> None:
    server, _ = served
    reader, writer = await raw(server.path)
    try:
        async with await ControlClient.connect(server.path) as picker:
            await picker.pick()
        writer.write(b'{"request": "status"}\n')
        assert await read_json(reader) == {"ok": True, "state": "idle", "busy": False}
    finally:
        await close(writer)


async def test_unreachable_fault_and_internal_errors_are_typed(
    served: tuple[ControlServer, ArmDesk],
) -> None:
    server, desk = served
    async with await ControlClient.connect(server.path) as client:
        with pytest.raises(ApiError) as unreachable:
            await client.pick((1.5, 0.0, 0.2))
        assert unreachable.value.code == ReplyCode.UNREACHABLE
        assert "prismatic needs 0.800 m" in unreachable.value.message
        assert desk.moves == 0

        picking = asyncio.create_task(client.pick(), name="test-pick")
        await desk.moving.wait()
        async with await ControlClient.connect(server.path) as operator:
            assert await operator.estop("hand in the tree") == {"state": "faulted"}
        with pytest.raises(ApiError) as fault:
            await picking
        assert fault.value.code == ReplyCode.FAULT

        with pytest.raises(ApiError) as not_ready:
            await client.pick()
        assert not_ready.value.code == ReplyCode.NOT_READY

        desk.handle = _broken  # type: ignore[method-assign]
        with pytest.raises(ApiError) as internal:
            await client.status()
        assert internal.value.code == ReplyCode.INTERNAL
        assert "ZeroDivisionError" in internal.value.message
        del desk.handle  # the desk's own method again: the same connection is still served
        assert (await client.status())["state"] == "faulted"
    assert server.error_counts[ReplyCode.INTERNAL] == 1


async def _broken(request: Request) -> Mapping[str, Any]:
    return {"x": 1 / 0}


async def test_requests_on_one_connection_run_concurrently(
    served: tuple[ControlServer, ArmDesk],
) -> None:
    """An e-stop sent on the connection that is picking is not queued behind the pick."""
    server, desk = served
    reader, writer = await raw(server.path)
    try:
        writer.write(b'{"request": "pick", "id": 1}\n{"request": "estop", "id": 2}\n')
        replies = {}
        while len(replies) < 2:
            message = await read_json(reader)
            if "id" in message:
                replies[message["id"]] = message
        assert replies[2] == {"ok": True, "id": 2, "state": "faulted"}
        assert replies[1]["error"]["code"] == "fault"
        assert desk.moves == 0
    finally:
        await close(writer)


async def test_a_half_closed_client_still_gets_its_reply(
    served: tuple[ControlServer, ArmDesk],
) -> None:
    server, _ = served
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    sock.setblocking(False)
    loop = asyncio.get_running_loop()
    try:
        await loop.sock_connect(sock, str(server.path))
        await loop.sock_sendall(sock, b'{"request": "status"}')  # no newline, then EOF
        sock.shutdown(socket.SHUT_WR)
        data = b""
        while chunk := await asyncio.wait_for(loop.sock_recv(sock, 4096), 2.0):
            data += chunk
    finally:
        sock.close()
    assert json.loads(data) == {"ok": True, "state": "idle", "busy": False}


async def test_stop_and_estop_get_through_when_every_slot_is_taken(tmp_path: Path) -> None:
    """Idle clients holding every slot do not lock out a halt: a connection past
    ``max_clients`` may stop or e-stop, and is told ``busy`` for anything else; past twice
    that, a connection is told ``busy`` before the close, and can read it (no reset)."""
    desk = ArmDesk()
    async with ControlServer(tmp_path / "c.sock", desk, max_clients=3) as server:
        desk.server = server
        idle = [await raw(server.path) for _ in range(3)]  # connect, send nothing
        try:
            async with await ControlClient.connect(server.path) as operator:
                assert (await operator.estop("hand in the tree"))["state"] == "faulted"
                with pytest.raises(ApiError) as busy:
                    await operator.status()
            assert busy.value.code == ReplyCode.BUSY
            assert "only stop and estop" in busy.value.message
            late = [await raw(server.path) for _ in range(3)]  # the halt-only places
            reader, writer = await raw(server.path)  # past twice max_clients
            try:
                writer.write(b'{"request": "status"}\n' * 100)  # it talks before it reads
                await writer.drain()
                assert (await read_json(reader))["error"]["code"] == "busy"
                assert await asyncio.wait_for(reader.read(), 2.0) == b""  # closed, not reset
            finally:
                await close(writer)
            for _, w in late:
                await close(w)
        finally:
            for _, w in idle:
                await close(w)
    assert desk.moves == 0


async def test_a_client_refused_past_every_limit_is_told_busy_not_unreachable(
    tmp_path: Path,
) -> None:
    desk = ArmDesk()
    async with ControlServer(tmp_path / "c.sock", desk, max_clients=1) as server:
        desk.server = server
        held = [await raw(server.path) for _ in range(2)]
        try:
            async with await ControlClient.connect(server.path) as refused:
                with pytest.raises(ApiError) as busy:
                    await refused.status()
            assert busy.value.code == ReplyCode.BUSY
        finally:
            for _, w in held:
                await close(w)


async def test_a_stop_is_not_refused_behind_pipelined_requests(
    served: tuple[ControlServer, ArmDesk],
) -> None:
    server, _ = served
    reader, writer = await raw(server.path)
    try:
        writer.write(b'{"request": "pick", "id": 1}\n')
        writer.write(b'{"request": "status"}\n' * 12)  # past the in-flight limit
        writer.write(b'{"request": "estop", "id": "halt"}\n')
        await writer.drain()
        replies = [await read_json(reader) for _ in range(14)]
    finally:
        await close(writer)
    halt = next(r for r in replies if r.get("id") == "halt")
    assert halt == {"ok": True, "id": "halt", "state": "faulted"}
    assert any(r.get("error", {}).get("code") == "busy" for r in replies)  # the statuses were


async def test_an_idle_connection_is_closed_after_the_timeout(tmp_path: Path) -> None:
    desk = ArmDesk()
    async with ControlServer(tmp_path / "c.sock", desk, idle_timeout_s=0.2) as server:
        desk.server = server
        idle_reader, idle_writer = await raw(server.path)
        async with await ControlClient.connect(server.path) as watcher:
            watching = asyncio.create_task(anext(aiter(watcher.watch())), name="test-watch")
            await desk.watchers_at(1)
            assert await asyncio.wait_for(idle_reader.read(), 2.0) == b""  # the idle one went
            await asyncio.sleep(0.4)
            assert server.clients == 1  # the watcher stays: it wants events
            watching.cancel()
            await asyncio.gather(watching, return_exceptions=True)
        await close(idle_writer)


async def test_a_flood_of_refusals_is_counted_and_logged_sparingly(tmp_path: Path) -> None:
    desk = ArmDesk()
    async with ControlServer(tmp_path / "c.sock", desk, max_clients=1) as server:
        desk.server = server
        held = [await raw(server.path) for _ in range(2)]
        with structlog.testing.capture_logs() as logs:
            for _ in range(50):
                reader, writer = await raw(server.path)
                assert (await read_json(reader))["error"]["code"] == "busy"
                await close(writer)
        for _, w in held:
            await close(w)
    assert server.error_counts[ReplyCode.BUSY] == 50
    lines = [e for e in logs if e["event"] == "control client refused: too many clients"]
    assert len(lines) == 1  # and the next one, ten seconds on, says how many went unlogged


async def test_a_stale_socket_is_replaced(tmp_path: Path) -> None:
    path = tmp_path / "control.sock"
    dead = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    dead.bind(str(path))  # a socket file nobody listens on, as a killed daemon leaves it
    dead.close()
    desk = ArmDesk()
    async with ControlServer(path, desk) as server:
        desk.server = server
        async with await ControlClient.connect(path) as client:
            assert (await client.status())["state"] == "idle"


async def test_a_live_socket_or_a_plain_file_is_not_taken_over(
    served: tuple[ControlServer, ArmDesk], tmp_path: Path
) -> None:
    server, _ = served
    with pytest.raises(ControlSocketError, match="another process is listening"):
        await ControlServer(server.path, ArmDesk()).start()
    async with await ControlClient.connect(server.path) as client:  # the first one unharmed
        assert (await client.status())["state"] == "idle"
    plain = tmp_path / "notes.txt"
    plain.write_text("keep me")
    with pytest.raises(ControlSocketError, match="not a socket"):
        await ControlServer(plain, ArmDesk()).start()
    assert plain.read_text() == "keep me"


@pytest.mark.parametrize(
    ("where", "why"),
    [
        ("x" * 120 + ".sock", "AF_UNIX takes at most 107"),
        ("notes.txt/control.sock", "Not a directory"),  # a parent that is a file
        ("notes.txt/run/control.sock", "Not a directory"),  # a directory it cannot create
    ],
)
async def test_a_path_it_cannot_listen_on_is_a_control_socket_error(
    tmp_path: Path, where: str, why: str
) -> None:
    (tmp_path / "notes.txt").write_text("keep me")
    path = tmp_path / where
    with pytest.raises(ControlSocketError, match=f"cannot listen: .*{why}") as refused:
        await ControlServer(path, ArmDesk()).start()
    assert str(refused.value).startswith(f"{path}: ")
    assert os.listdir(tmp_path) == ["notes.txt"]
    assert (tmp_path / "notes.txt").read_text() == "keep me"


async def test_close_cancels_every_connection_and_removes_the_socket(tmp_path: Path) -> None:
    desk = ArmDesk()
    server = ControlServer(tmp_path / "control.sock", desk)
    desk.server = server
    await server.start()
    watcher = await ControlClient.connect(server.path)
    picker = await ControlClient.connect(server.path)
    events: list[Event] = []

    async def watch() -> None:
        async for event in watcher.watch():
            events.append(event)

    watching = asyncio.create_task(watch(), name="test-watch")
    picking = asyncio.create_task(picker.pick(), name="test-pick")
    await desk.moving.wait()
    motion = desk.motion
    assert motion is not None
    await server.close()
    await server.close()  # idempotent
    assert server.clients == 0
    assert not server.path.exists()
    await asyncio.wait_for(watching, 2.0)  # the watcher's stream ended
    with pytest.raises(DaemonUnreachable):
        await picking  # the pick's connection was closed under it
    assert events  # it had seen the motion start
    # The desk's motion is the desk's own (shielded from its request): still running.
    assert not motion.done()
    motion.cancel()
    await asyncio.gather(motion, return_exceptions=True)
    await watcher.aclose()
    await picker.aclose()
    left = [t for t in asyncio.all_tasks() if t is not asyncio.current_task() and not t.done()]
    assert left == []


async def test_client_reports_an_absent_or_dead_daemon(tmp_path: Path) -> None:
    with pytest.raises(DaemonUnreachable, match="no control socket"):
        await ControlClient.connect(tmp_path / "absent.sock")
    dead = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    dead.bind(str(tmp_path / "dead.sock"))
    dead.close()
    with pytest.raises(DaemonUnreachable, match="nobody listening"):
        await ControlClient.connect(tmp_path / "dead.sock")


async def test_requests_are_paced_and_a_halt_is_not(tmp_path: Path) -> None:
    """Past its burst a connection is served at its rate (here 20 a second), so a poller cannot
    take the event loop from the control loop; an e-stop sent behind its requests is answered
    before them."""
    desk = ArmDesk()
    async with ControlServer(tmp_path / "c.sock", desk, client_rate_hz=20.0) as server:
        desk.server = server
        reader, writer = await raw(server.path)
        loop = asyncio.get_running_loop()
        try:
            t0 = loop.time()
            for i in range(3):  # three rounds of eight: the burst, then the rate
                writer.write(b"".join(b'{"request": "status", "id": %d}\n' % (8 * i + k)
                                      for k in range(8)))  # fmt: skip
                if i == 2:
                    writer.write(b'{"request": "estop", "id": "halt"}\n')
                await writer.drain()
                order = [(await read_json(reader)).get("id") for _ in range(8 + (i == 2))]
            took_s = loop.time() - t0
        finally:
            await close(writer)
    assert took_s >= (24 - 20) / 20.0  # past the burst of 20, at 20 a second
    # The last round: four statuses within the burst, four paced; the halt passes the paced.
    assert order.index("halt") < order.index(23)
