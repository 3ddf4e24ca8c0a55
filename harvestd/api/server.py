"""The control socket's server: one Unix socket, a handler behind it, events to watchers."""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import math
import os
import socket
import stat
from collections import Counter
from collections.abc import Coroutine, Mapping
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
_MAX_IN_FLIGHT = 8  # concurrent requests per connection, stop and e-stop not counted
_FLUSH_TIMEOUT_S = 1.0
_DRAIN_S = 0.5  # a refused connection is read this long before it is closed (no EPIPE)
_REFUSAL_LOG_S = 10.0  # at most one refusal line this often; the rest are counted
_SUN_PATH_MAX = 107  # bytes of a socket path: Linux's sockaddr_un.sun_path (108) less its NUL


# --- the server -------------------------------------------------------------------------------


class Handler(Protocol):
    """What the server serves: one coroutine per request, returning the reply's payload or
    raising ``ApiError`` (``UnreachableError`` is mapped to ``unreachable``)."""

    async def handle(self, request: Request) -> Mapping[str, Any]: ...


class _Bucket:
    """A token bucket: ``rate_hz`` requests a second on average, ``burst`` at once."""

    def __init__(self, rate_hz: float, burst: float) -> None:
        self.rate_hz, self.burst = rate_hz, burst
        self._tokens, self._at = burst, -math.inf

    def wait_s(self, now_s: float) -> float:
        """Take a token; how long to wait before using it (tokens owed are paid in time)."""
        self._tokens = min(self.burst, self._tokens + (now_s - self._at) * self.rate_hz)
        self._at = now_s
        self._tokens -= 1.0
        return max(0.0, -self._tokens / self.rate_hz)


def _looks_like_a_halt(line: bytes) -> bool:
    """Whether a line may be a stop or an e-stop (cheap: only those are parsed past a limit)."""
    return b"stop" in line


class _Client:
    """One connection: its reader, its writer task, its requests. Owned by the server."""

    def __init__(
        self,
        server: ControlServer,
        number: int,
        reader: asyncio.StreamReader,
        writer: asyncio.StreamWriter,
        *,
        halts_only: bool = False,
    ) -> None:
        self.server = server
        self.number = number
        # Let in past ``max_clients``: it may stop or e-stop, nothing else.
        self.halts_only = halts_only
        self.ended = False
        self.reader = reader
        self.writer = writer
        self.outbox: asyncio.Queue[bytes | None] = asyncio.Queue()
        self.watching = False
        self.streaming = 0
        self.requests: set[asyncio.Task[None]] = set()
        self.bucket = _Bucket(server.client_rate_hz, server.client_rate_hz)
        self.halting: set[asyncio.Task[None]] = set()  # the stops and e-stops among them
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
                if self.ended:  # refused: let it read why before the close
                    await _refuse(self.reader, self.writer, None)
                self.writer.close()
                await asyncio.gather(flusher, return_exceptions=True)

    async def _read_loop(self) -> None:
        framer = LineFramer(self.server.max_request_bytes)
        while True:
            # Idle (nothing in flight, no events wanted), a connection holds a slot only so long.
            idle = not self.requests and not self.wants_events
            try:
                async with asyncio.timeout(self.server.idle_timeout_s if idle else None):
                    data = await self.reader.read(65536)
            except TimeoutError:
                log.info("control client idle; closed", client=self.number)
                return
            except OSError:
                return
            items = framer.feed(data) if data else framer.finish()
            for item in items:
                self._dispatch(item)
            if not data or self.dropped or self.ended:
                return

    def _dispatch(self, item: bytes | Oversized) -> None:
        if isinstance(item, Oversized):
            limit = self.server.max_request_bytes
            self._refuse(ApiError(ReplyCode.TOO_LARGE, f"request longer than {limit} bytes"))
            return
        if not item.strip():
            return  # blank lines are allowed between requests
        at_limit = len(self.requests) - len(self.halting) >= _MAX_IN_FLIGHT
        if at_limit and not _looks_like_a_halt(item):  # refused unparsed: a flood costs little
            busy = ApiError(ReplyCode.BUSY, f"{_MAX_IN_FLIGHT} requests already in flight")
            self._refuse(busy)
            return
        parsed = parse_request(item, self.server.max_request_bytes)
        if isinstance(parsed, tuple):
            self._refuse(*parsed)
            return
        if self.halts_only and not parsed.halts:
            full = f"{self.server.max_clients} clients already connected; only stop and estop"
            self._refuse(ApiError(ReplyCode.BUSY, full), parsed.id)
            self.ended = True
            return
        if not parsed.halts and len(self.requests) - len(self.halting) >= _MAX_IN_FLIGHT:
            busy = ApiError(ReplyCode.BUSY, f"{_MAX_IN_FLIGHT} requests already in flight")
            self._refuse(busy, parsed.id)
            return
        name = f"control-{self.number}-{parsed.request}"
        task = asyncio.create_task(self._run(parsed), name=name)
        self.requests.add(task)
        task.add_done_callback(self.requests.discard)
        if parsed.halts:
            self.halting.add(task)
            task.add_done_callback(self.halting.discard)

    def _refuse(self, error: ApiError, request_id: RequestId | None = None) -> None:
        self.server.refused(error, "control request refused", client=self.number)
        self.send(encode(error_reply(error, request_id)))

    async def _run(self, request: Request) -> None:
        # Paced: this client's rate, and every client's together (no yield when not due).
        if not request.halts and (wait_s := self.server.pace(self.bucket)) > 0.0:
            await asyncio.sleep(wait_s)
        if request.streams_events:
            self.streaming += 1
        try:
            reply, code = await answer(self.server.handler, request, client=self.number)
        finally:
            if request.streams_events:
                self.streaming -= 1
        if code is None and isinstance(request, WatchRequest):
            self.watching = True
        if code is not None:
            self.server.error_counts[code] += 1
        self.send(encode(reply))

    async def _write_loop(self) -> None:
        while (line := await self.outbox.get()) is not None:
            try:
                self.writer.write(line)
                await self.writer.drain()
            except (OSError, RuntimeError):  # the client is gone; RuntimeError: closed transport
                self.dropped = True
                return


async def answer(
    handler: Handler, request: Request, **who: object
) -> tuple[dict[str, Any], ReplyCode | None]:
    """The reply to ``request`` from ``handler``, and its error code (None: ok). Any error
    becomes a reply: ``UnreachableError`` is ``unreachable``, anything unexpected ``internal``
    (logged with its traceback, and ``who`` asked)."""
    try:
        return ok_reply(await handler.handle(request), request.id), None
    except ApiError as exc:
        return error_reply(exc, request.id), exc.code
    except UnreachableError as exc:
        error = ApiError(ReplyCode.UNREACHABLE, str(exc))
        return error_reply(error, request.id), error.code
    except Exception as exc:
        log.exception("control request failed", request=request.request, **who)
        error = ApiError(ReplyCode.INTERNAL, f"{type(exc).__name__}: {exc}")
        return error_reply(error, request.id), error.code


async def _refuse(
    reader: asyncio.StreamReader, writer: asyncio.StreamWriter, error: ApiError | None
) -> None:
    """Tell a refused connection why (unless told already), then read what it sent until it
    hangs up (at most ``_DRAIN_S``): closing on unread bytes would reset it, and it would never
    see the reply."""
    try:
        if error is not None:
            writer.write(encode(error_reply(error)))
        if writer.can_write_eof():
            writer.write_eof()
        async with asyncio.timeout(_DRAIN_S):
            while await reader.read(65536):
                pass
    except (OSError, TimeoutError):
        pass
    finally:
        writer.close()
        with contextlib.suppress(OSError):
            await writer.wait_closed()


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
        idle_timeout_s: float = 30.0,
        client_rate_hz: float = 50.0,
        total_rate_hz: float = 400.0,
    ) -> None:
        self.path = Path(path)
        self.handler = handler
        self.max_request_bytes = max_request_bytes
        self.max_clients = max_clients
        self.client_queue_max = client_queue_max
        self.error_counts: Counter[ReplyCode] = Counter()
        self._server: asyncio.AbstractServer | None = None
        self.idle_timeout_s = idle_timeout_s
        self.client_rate_hz = client_rate_hz
        self._total = _Bucket(total_rate_hz, total_rate_hz / 4)
        self._clients: dict[_Client, asyncio.Task[None]] = {}
        self._tasks: set[asyncio.Task[None]] = set()  # every connection's, refused ones too
        self._last_refusal_log_s = -math.inf
        self._unlogged_refusals = 0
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
        connected = len(self._clients)
        if connected >= 2 * self.max_clients:
            error = ApiError(ReplyCode.BUSY, f"{connected} clients already connected")
            self.refused(error, "control client refused: too many clients", client=number)
            self._own(_refuse(reader, writer, error), f"control-{number}-refused")
            return
        # Past max_clients a connection is let in for stop and e-stop only.
        client = _Client(self, number, reader, writer, halts_only=connected >= self.max_clients)
        self._clients[client] = self._own(client.serve(), f"control-{number}")
        self._clients[client].add_done_callback(lambda _: self._clients.pop(client, None))

    def _own(self, work: Coroutine[Any, Any, None], name: str) -> asyncio.Task[None]:
        task = asyncio.create_task(work, name=name)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)
        return task

    def pace(self, client: _Bucket) -> float:
        """How long a request must wait for its turn: its client's bucket and the total's."""
        now = asyncio.get_running_loop().time()
        return max(client.wait_s(now), self._total.wait_s(now))

    def refused(self, error: ApiError, event: str, **fields: object) -> None:
        """Count a refusal; log it, at most one line every ``_REFUSAL_LOG_S`` (a flood of them
        must not drown real fault lines), with how many were counted unlogged since."""
        self.error_counts[error.code] += 1
        now = asyncio.get_running_loop().time()
        if now - self._last_refusal_log_s < _REFUSAL_LOG_S:
            self._unlogged_refusals += 1
            return
        log.warning(
            event,
            code=str(error.code),
            error=error.message,
            unlogged_since=self._unlogged_refusals,
            **fields,
        )
        self._last_refusal_log_s, self._unlogged_refusals = now, 0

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
        await stop_tasks(*self._tasks)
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
