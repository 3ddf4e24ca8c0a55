"""The control socket's server: one Unix socket, a handler behind it, events to watchers."""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import os
import socket
import stat
from collections import Counter
from collections.abc import Mapping
from pathlib import Path
from types import TracebackType
from typing import Any, Protocol

from harvestd import events
from harvestd.api.protocol import (
    DEFAULT_MAX_REQUEST_BYTES,
    LineFramer,
    Oversized,
    Request,
    RequestId,
    WatchRequest,
    encode,
    error_reply,
    ok_reply,
    parse_request,
)
from harvestd.errors import (
    ApiError,
    ControlSocketError,
    ReplyCode,
    UnreachableError,
)
from harvestd.events import Event
from harvestd.logs import get_logger
from harvestd.tasks import stop_tasks

log = get_logger("harvestd.api")

SOCKET_MODE = 0o660
_MAX_IN_FLIGHT = 8  # concurrent requests per connection
_FLUSH_TIMEOUT_S = 1.0
_SUN_PATH_MAX = 107  # bytes of a socket path: Linux's sockaddr_un.sun_path (108) less its NUL


# --- the server -------------------------------------------------------------------------------


class Handler(Protocol):
    """What the server serves: one coroutine per request, returning the reply's payload or
    raising ``ApiError`` (``UnreachableError`` is mapped to ``unreachable``)."""

    async def handle(self, request: Request) -> Mapping[str, Any]: ...


class _Client:
    """One connection: its reader, its writer task, its requests. Owned by the server."""

    def __init__(
        self,
        server: ControlServer,
        number: int,
        reader: asyncio.StreamReader,
        writer: asyncio.StreamWriter,
    ) -> None:
        self.server = server
        self.number = number
        self.reader = reader
        self.writer = writer
        self.outbox: asyncio.Queue[bytes | None] = asyncio.Queue()
        self.watching = False
        self.streaming = 0
        self.requests: set[asyncio.Task[None]] = set()
        self.dropped = False

    @property
    def wants_events(self) -> bool:
        return self.watching or self.streaming > 0

    def send(self, line: bytes) -> None:
        if self.dropped:
            return
        if self.outbox.qsize() >= self.server.client_queue_max:
            self.dropped = True
            log.warning("control client too slow; dropped", client=self.number)
            self.writer.transport.abort()
            return
        self.outbox.put_nowait(line)

    async def serve(self) -> None:
        flusher = asyncio.create_task(self._write_loop(), name=f"control-{self.number}-writer")
        try:
            await self._read_loop()
            # The client hung up (or half-closed): its requests still run to their end.
            if self.requests:
                await asyncio.wait(set(self.requests))
        finally:
            try:
                await stop_tasks(*self.requests)
                self.outbox.put_nowait(None)  # flush what is queued, then stop
                await asyncio.wait({flusher}, timeout=_FLUSH_TIMEOUT_S)
            finally:
                flusher.cancel()
                self.writer.close()
                await asyncio.gather(flusher, return_exceptions=True)

    async def _read_loop(self) -> None:
        framer = LineFramer(self.server.max_request_bytes)
        while True:
            try:
                data = await self.reader.read(65536)
            except OSError:
                return
            items = framer.feed(data) if data else framer.finish()
            for item in items:
                self._dispatch(item)
            if not data or self.dropped:
                return

    def _dispatch(self, item: bytes | Oversized) -> None:
        if isinstance(item, Oversized):
            limit = self.server.max_request_bytes
            self._refuse(ApiError(ReplyCode.TOO_LARGE, f"request longer than {limit} bytes"))
            return
        if not item.strip():
            return  # blank lines are allowed between requests
        parsed = parse_request(item, self.server.max_request_bytes)
        if isinstance(parsed, tuple):
            self._refuse(*parsed)
            return
        if len(self.requests) >= _MAX_IN_FLIGHT:
            busy = ApiError(ReplyCode.BUSY, f"{_MAX_IN_FLIGHT} requests already in flight")
            self._refuse(busy, parsed.id)
            return
        name = f"control-{self.number}-{parsed.request}"
        task = asyncio.create_task(self._run(parsed), name=name)
        self.requests.add(task)
        task.add_done_callback(self.requests.discard)

    def _refuse(self, error: ApiError, request_id: RequestId | None = None) -> None:
        self.server.error_counts[error.code] += 1
        log.warning(
            "control request refused", client=self.number, code=str(error.code), error=error.message
        )
        self.send(encode(error_reply(error, request_id)))

    async def _run(self, request: Request) -> None:
        if request.streams_events:
            self.streaming += 1
        try:
            payload = await self.server.handler.handle(request)
            if isinstance(request, WatchRequest):
                self.watching = True
            reply = ok_reply(payload, request.id)
        except ApiError as exc:
            reply = error_reply(exc, request.id)
            self.server.error_counts[exc.code] += 1
        except UnreachableError as exc:
            reply = error_reply(ApiError(ReplyCode.UNREACHABLE, str(exc)), request.id)
            self.server.error_counts[ReplyCode.UNREACHABLE] += 1
        except Exception as exc:
            log.exception("control request failed", client=self.number, request=request.request)
            reply = error_reply(
                ApiError(ReplyCode.INTERNAL, f"{type(exc).__name__}: {exc}"), request.id
            )
            self.server.error_counts[ReplyCode.INTERNAL] += 1
        finally:
            if request.streams_events:
                self.streaming -= 1
        self.send(encode(reply))

    async def _write_loop(self) -> None:
        while (line := await self.outbox.get()) is not None:
            try:
                self.writer.write(line)
                await self.writer.drain()
            except (OSError, RuntimeError):  # the client is gone; RuntimeError: closed transport
                self.dropped = True
                return


def _cannot_listen(path: Path, exc: OSError) -> ControlSocketError:
    return ControlSocketError(f"{path}: cannot listen: {exc}")


async def prepare_socket_path(path: Path) -> None:
    """Make ``path`` ready for a control socket, or raise ``ControlSocketError`` saying why it
    cannot be one: a path too long for ``AF_UNIX``, a directory that cannot be created, a file
    that is not a socket, another process listening (a socket nobody listens on, left by a dead
    process, is removed). A daemon calls this before it brings up the hardware;
    ``ControlServer.start`` calls it too."""
    size = len(os.fsencode(path))
    if size > _SUN_PATH_MAX:
        raise ControlSocketError(
            f"{path}: cannot listen: path of {size} bytes, AF_UNIX takes at most {_SUN_PATH_MAX}"
        )
    await _clear_stale_socket(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise _cannot_listen(path, exc) from exc


async def _clear_stale_socket(path: Path) -> None:
    """Remove a socket at ``path`` that nobody listens on; refuse a path that is not a socket
    or that another process listens on."""
    try:
        mode = os.lstat(path).st_mode
    except FileNotFoundError:
        return
    except OSError as exc:  # e.g. a parent that is a file
        raise _cannot_listen(path, exc) from exc
    if not stat.S_ISSOCK(mode):
        raise ControlSocketError(f"{path} exists and is not a socket; not touching it")
    try:
        _, writer = await asyncio.wait_for(asyncio.open_unix_connection(path), 1.0)
    except (ConnectionRefusedError, FileNotFoundError):
        log.info("removing stale control socket", path=str(path))
        try:
            os.unlink(path)
        except FileNotFoundError:
            pass
        except OSError as exc:
            raise _cannot_listen(path, exc) from exc
        return
    except (OSError, TimeoutError) as exc:
        raise ControlSocketError(f"{path}: cannot tell if it is in use: {exc}") from None
    writer.close()
    with contextlib.suppress(OSError):
        await writer.wait_closed()
    raise ControlSocketError(f"{path}: another process is listening (harvestd running?)")


class ControlServer:
    """Serves ``handler`` on a Unix socket at ``path`` (mode 0660).

    ``start()`` removes a stale socket left by a dead process, and raises
    ``ControlSocketError`` for a path that is not a socket, that another process still listens
    on, or that it cannot listen on for any other reason. ``publish(event)`` sends an event to every
    watching connection and to those running a motion request. ``close()`` stops accepting,
    cancels every connection's task and removes the socket.
    """

    def __init__(
        self,
        path: str | Path,
        handler: Handler,
        *,
        max_request_bytes: int = DEFAULT_MAX_REQUEST_BYTES,
        max_clients: int = 16,
        client_queue_max: int = 1000,
    ) -> None:
        self.path = Path(path)
        self.handler = handler
        self.max_request_bytes = max_request_bytes
        self.max_clients = max_clients
        self.client_queue_max = client_queue_max
        self.error_counts: Counter[ReplyCode] = Counter()
        self._server: asyncio.AbstractServer | None = None
        self._clients: dict[_Client, asyncio.Task[None]] = {}
        self._numbers = itertools.count(1)
        self._inode: int | None = None

    @property
    def clients(self) -> int:
        return len(self._clients)

    async def start(self) -> None:
        """Listen at ``path``; ``ControlSocketError`` if it cannot (see ``prepare_socket_path``,
        and any error of the socket calls)."""
        await prepare_socket_path(self.path)
        try:
            sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        except OSError as exc:
            raise _cannot_listen(self.path, exc) from exc
        try:
            # bind() creates the file with the umask's mode: make it 0660 from the start, so no
            # other user can connect in the moment before the chmod below.
            old_umask = os.umask(0o117)
            try:
                sock.bind(str(self.path))
            finally:
                os.umask(old_umask)
            os.chmod(self.path, SOCKET_MODE)
            self._inode = os.stat(self.path).st_ino
            limit = max(65536, 2 * self.max_request_bytes)
            self._server = await asyncio.start_unix_server(self._accept, sock=sock, limit=limit)
        except BaseException as exc:
            sock.close()
            self._unlink_ours()
            if isinstance(exc, OSError):
                raise _cannot_listen(self.path, exc) from exc
            raise
        log.info("control socket listening", path=str(self.path))

    def _accept(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        number = next(self._numbers)
        if len(self._clients) >= self.max_clients:
            self.error_counts[ReplyCode.BUSY] += 1
            log.warning("control client refused: too many clients", client=number)
            error = error_reply(
                ApiError(ReplyCode.BUSY, f"{self.max_clients} clients already connected")
            )
            writer.write(encode(error))
            writer.close()
            return
        client = _Client(self, number, reader, writer)
        task = asyncio.create_task(client.serve(), name=f"control-{number}")
        self._clients[client] = task
        task.add_done_callback(lambda _: self._clients.pop(client, None))

    def publish(self, event: Event) -> None:
        """Send ``event`` to the clients that want events."""
        line = encode(events.to_dict(event))
        for client in list(self._clients):
            if client.wants_events:
                client.send(line)

    async def close(self) -> None:
        """Stop accepting, cancel every connection, remove the socket. Idempotent."""
        server, self._server = self._server, None
        if server is not None:
            server.close()
        await stop_tasks(*self._clients.values())
        if server is not None:
            await server.wait_closed()
            self._unlink_ours()

    def _unlink_ours(self) -> None:
        # Only the socket this server made: a newer daemon may have replaced it.
        try:
            if self._inode is not None and os.stat(self.path).st_ino == self._inode:
                self.path.unlink()
        except FileNotFoundError:
            pass
        self._inode = None

    async def __aenter__(self) -> ControlServer:
        await self.start()
        return self

    async def __aexit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        await self.close()
