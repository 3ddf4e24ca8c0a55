"""The control socket's protocol: requests, replies, events and error codes; the server that
serves a handler over a Unix socket; the client the CLI uses.

Framing: UTF-8 JSON, one object per line (``\\n``). A client sends requests::

    {"request": "pick", "at": [0.85, 0.10, 0.20], "id": 1}   # base frame, metres
    {"request": "pick"}                                        # pick what the camera sees
    {"request": "status"} | {"request": "home", "declare": false} | {"request": "stop"}
    {"request": "estop", "reason": "..."} | {"request": "reset"} | {"request": "watch"}

and gets one reply per request, carrying the request's ``id`` if it had one::

    {"ok": true, "id": 1, ...payload}
    {"ok": false, "id": 1, "error": {"code": "busy", "message": "..."}}
    {"ok": false, "id": 1, "error": {"code": "fault", "message": "...", "fault_kind": "..."}}

Events are objects with an ``event`` key (``state``, ``phase``, ``record``: the types of
``harvestd.events``, which encode and decode them). A connection receives them while one of
its motion requests (pick, home, reset) is running, before that request's reply; after
``watch`` it receives every event until it hangs up.

Requests on one connection run concurrently (a ``stop`` is not queued behind a ``pick``); a
client's requests run to their end even if it hangs up, and are cancelled only when the server
closes. A request that cannot be parsed gets an error reply; the connection stays open.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import json
import math
import os
import socket
import stat
from collections import Counter
from collections.abc import AsyncIterator, Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Annotated, Any, ClassVar, Literal, Protocol, TypeAlias

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError

from harvestd import events
from harvestd.errors import (
    ApiError,
    ControlSocketError,
    DaemonUnreachable,
    FaultKind,
    ReplyCode,
    UnreachableError,
)
from harvestd.events import Event
from harvestd.logs import get_logger
from harvestd.tasks import stop_tasks

log = get_logger("harvestd.api")

DEFAULT_MAX_REQUEST_BYTES = 4096
SOCKET_MODE = 0o660
_CLIENT_LINE_LIMIT = 16 * 1024 * 1024  # replies may carry records
_MAX_IN_FLIGHT = 8  # concurrent requests per connection
_FLUSH_TIMEOUT_S = 1.0
_SUN_PATH_MAX = 107  # bytes of a socket path: Linux's sockaddr_un.sun_path (108) less its NUL


# --- requests ---------------------------------------------------------------------------------

RequestId: TypeAlias = (
    Annotated[int, Field(ge=-(2**53), le=2**53)] | Annotated[str, Field(max_length=64)]
)
Coordinate = Annotated[float, Field(ge=-10.0, le=10.0, allow_inf_nan=False)]


class _Request(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)

    # Motion requests: the connection receives events while they run.
    streams_events: ClassVar[bool] = False
    id: RequestId | None = None


class PickRequest(_Request):
    """Pick the apple at ``at`` (base frame, metres), or without ``at`` what the camera sees."""

    streams_events: ClassVar[bool] = True
    request: Literal["pick"] = "pick"
    at: tuple[Coordinate, Coordinate, Coordinate] | None = None


class StatusRequest(_Request):
    request: Literal["status"] = "status"


class HomeRequest(_Request):
    """Drive the arm home; with ``declare``, the operator has put the arm at its home pose by
    hand and the present pose becomes home (after a fault that lost the pan/tilt reference, or
    left the counts past a joint limit: declared, home also leaves ``faulted``)."""

    streams_events: ClassVar[bool] = True
    request: Literal["home"] = "home"
    declare: bool = False


class StopRequest(_Request):
    """Stop the current motion safely; the arm holds, the vacuum goes to its safe state."""

    request: Literal["stop"] = "stop"


class EstopRequest(_Request):
    """Cancel the current motion at once; the session faults until ``reset``."""

    request: Literal["estop"] = "estop"
    reason: Annotated[str, Field(max_length=200)] | None = None


class ResetRequest(_Request):
    """Leave ``faulted`` (and home again)."""

    streams_events: ClassVar[bool] = True
    request: Literal["reset"] = "reset"


class WatchRequest(_Request):
    """Receive every event on this connection from now on."""

    request: Literal["watch"] = "watch"


Request: TypeAlias = Annotated[
    PickRequest
    | StatusRequest
    | HomeRequest
    | StopRequest
    | EstopRequest
    | ResetRequest
    | WatchRequest,
    Field(discriminator="request"),
]
_REQUEST = TypeAdapter[Request](Request)
REQUEST_NAMES = ("pick", "status", "home", "stop", "estop", "reset", "watch")


def _loose_id(line: bytes) -> RequestId | None:
    """The ``id`` of a request that failed validation, if it has a usable one."""
    try:
        data = json.loads(line)
    except (ValueError, RecursionError):
        return None
    if not isinstance(data, dict):
        return None
    value = data.get("id")
    if isinstance(value, bool) or not isinstance(value, int | str):
        return None
    too_big = abs(value) > 2**53 if isinstance(value, int) else len(value) > 64
    return None if too_big else value


def _raw_tag(line: bytes) -> object:
    try:
        data = json.loads(line)
    except (ValueError, RecursionError):
        return None
    return data.get("request") if isinstance(data, dict) else None


def parse_request(
    line: bytes, max_bytes: int = DEFAULT_MAX_REQUEST_BYTES
) -> Request | tuple[ApiError, RequestId | None]:
    """One line (without its newline) as a request, or as a typed error and the request's id
    if one could be read. Never raises, whatever the bytes."""
    if len(line) > max_bytes:
        return ApiError(ReplyCode.TOO_LARGE, f"request of {len(line)} bytes > {max_bytes}"), None
    try:
        return _REQUEST.validate_json(line)
    except ValidationError as exc:
        errors = exc.errors(include_url=False, include_input=False)
    except Exception as exc:  # pydantic-core raises only ValidationError; stay total anyway
        return ApiError(ReplyCode.BAD_REQUEST, f"unreadable request ({type(exc).__name__})"), None
    first = errors[0]
    request_id = _loose_id(line)
    if first["type"] == "union_tag_invalid":
        tag = _raw_tag(line)
        if isinstance(tag, str):
            known = ", ".join(REQUEST_NAMES)
            message = f"unknown request {tag[:40]!r} (known: {known})"
            return ApiError(ReplyCode.UNKNOWN_REQUEST, message), request_id
        return ApiError(ReplyCode.BAD_REQUEST, "'request' must be a string"), request_id
    if first["type"] == "union_tag_not_found":
        return ApiError(ReplyCode.BAD_REQUEST, "missing 'request' (the request's name)"), request_id
    if first["type"] == "json_invalid":
        return ApiError(ReplyCode.BAD_REQUEST, str(first["msg"])), None
    # The first loc element is the request's name (the union member): drop it.
    details = []
    for error in errors[:3]:
        loc = ".".join(str(part) for part in error["loc"][1:]) or "(request)"
        details.append(f"{loc}: {error['msg']}")
    return ApiError(ReplyCode.BAD_REQUEST, "; ".join(details)), request_id


# --- replies, events, framing -----------------------------------------------------------------


def ok_reply(payload: Mapping[str, Any], request_id: RequestId | None = None) -> dict[str, Any]:
    head: dict[str, Any] = {"ok": True}
    if request_id is not None:
        head["id"] = request_id
    return {**head, **payload}


def error_reply(error: ApiError, request_id: RequestId | None = None) -> dict[str, Any]:
    """The reply for a failed request; a fault's kind goes beside its message."""
    reply: dict[str, Any] = {"ok": False}
    if request_id is not None:
        reply["id"] = request_id
    reply["error"] = {"code": str(error.code), "message": error.message}
    if error.fault_kind is not None:
        reply["error"]["fault_kind"] = str(error.fault_kind)
    return reply


def _finite(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Mapping):
        return {str(k): _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value


def encode(message: Mapping[str, Any]) -> bytes:
    """One protocol line. Non-finite numbers become null (JSON has none); unknown types, str."""
    try:
        text = json.dumps(message, separators=(",", ":"), allow_nan=False, default=str)
    except ValueError:
        text = json.dumps(_finite(message), separators=(",", ":"), default=str)
    return text.encode("utf-8") + b"\n"


@dataclass(frozen=True, slots=True)
class Oversized:
    """A line longer than the limit was dropped (``size`` bytes seen before the drop)."""

    size: int


class LineFramer:
    """Splits a byte stream into lines of at most ``max_bytes`` (newline excluded). A longer
    line yields one ``Oversized`` and is dropped up to its newline; the next line is read as
    usual. The output does not depend on how the stream is chunked."""

    def __init__(self, max_bytes: int) -> None:
        self.max_bytes = max_bytes
        self._buf = bytearray()
        self._discarding = False

    def feed(self, data: bytes) -> list[bytes | Oversized]:
        out: list[bytes | Oversized] = []
        self._buf += data
        while True:
            end = self._buf.find(b"\n")
            if end < 0:
                if not self._discarding and len(self._buf) > self.max_bytes:
                    out.append(Oversized(len(self._buf)))
                    self._discarding = True
                if self._discarding:
                    self._buf.clear()
                return out
            line = bytes(self._buf[:end])
            del self._buf[: end + 1]
            if self._discarding:
                self._discarding = False  # the tail of an oversized line
            elif len(line) > self.max_bytes:
                out.append(Oversized(len(line)))
            else:
                out.append(line)

    def finish(self) -> list[bytes | Oversized]:
        """At end of stream: the last line if it had no newline."""
        rest = bytes(self._buf)
        self._buf.clear()
        if self._discarding or not rest:
            return []
        return [Oversized(len(rest))] if len(rest) > self.max_bytes else [rest]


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


# --- the client -------------------------------------------------------------------------------

Reply = dict[str, Any]
EventCallback = Callable[[Event], None]


class ControlClient:
    """A connection to the daemon. ``request`` sends one request and returns the reply's payload
    (raising ``ApiError`` for an error reply), passing events that arrive meanwhile to
    ``on_event``. Not for concurrent use: one request at a time per client."""

    def __init__(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self._reader = reader
        self._writer = writer
        self._ids = itertools.count(1)

    @classmethod
    async def connect(cls, path: str | Path, *, timeout_s: float = 2.0) -> ControlClient:
        """Connect, or raise ``DaemonUnreachable`` saying why."""
        try:
            reader, writer = await asyncio.wait_for(
                asyncio.open_unix_connection(path, limit=_CLIENT_LINE_LIMIT), timeout_s
            )
        except FileNotFoundError:
            raise DaemonUnreachable(f"{path}: no control socket (is harvestd running?)") from None
        except ConnectionRefusedError:
            raise DaemonUnreachable(f"{path}: nobody listening (harvestd not running?)") from None
        except PermissionError:
            raise DaemonUnreachable(
                f"{path}: permission denied (is this user in the harvestd group?)"
            ) from None
        except (OSError, TimeoutError) as exc:
            raise DaemonUnreachable(f"{path}: cannot connect: {exc or 'timed out'}") from None
        return cls(reader, writer)

    async def _read_message(self) -> dict[str, Any]:
        try:
            line = await self._reader.readline()
        except (OSError, ValueError) as exc:
            raise DaemonUnreachable(f"connection to harvestd failed: {exc}") from None
        if not line:
            raise DaemonUnreachable("harvestd closed the connection")
        try:
            message = json.loads(line)
        except ValueError:
            raise ApiError(ReplyCode.INTERNAL, f"unreadable reply: {line[:80]!r}") from None
        if not isinstance(message, dict):
            raise ApiError(ReplyCode.INTERNAL, f"reply is not an object: {line[:80]!r}")
        return message

    async def request(self, request: Request, *, on_event: EventCallback | None = None) -> Reply:
        """Send ``request``; return the reply's payload (without ``ok`` and ``id``)."""
        request_id = next(self._ids)
        tagged = request.model_copy(update={"id": request_id})
        try:
            self._writer.write(encode(tagged.model_dump(mode="json", exclude_none=True)))
            await self._writer.drain()
        except OSError as exc:
            raise DaemonUnreachable(f"connection to harvestd failed: {exc}") from None
        while True:
            message = await self._read_message()
            if "event" in message:
                if on_event is not None:
                    on_event(self._event(message))
                continue
            if message.get("id") not in (request_id, None):
                continue  # a late reply to an earlier request this client gave up on
            if message.get("ok") is True:
                return {k: v for k, v in message.items() if k not in ("ok", "id")}
            error = message.get("error")
            if not isinstance(error, dict):
                raise ApiError(ReplyCode.INTERNAL, f"malformed reply: {message!r:.120}")
            try:
                code = ReplyCode(str(error.get("code")))
            except ValueError:
                code = ReplyCode.INTERNAL
            kind = error.get("fault_kind")
            fault_kind = (
                FaultKind(kind) if isinstance(kind, str) and kind in set(FaultKind) else None
            )
            raise ApiError(code, str(error.get("message", "")), fault_kind)

    @staticmethod
    def _event(message: dict[str, Any]) -> Event:
        try:
            return events.from_dict(message)
        except ValueError as exc:
            raise ApiError(ReplyCode.INTERNAL, f"malformed event: {exc}") from None

    async def watch(self) -> AsyncIterator[Event]:
        """Subscribe, then yield every event until the daemon closes the connection."""
        await self.request(WatchRequest())
        while True:
            try:
                message = await self._read_message()
            except DaemonUnreachable:
                return
            if "event" in message:
                yield self._event(message)

    async def pick(
        self, at: tuple[float, float, float] | None = None, on_event: EventCallback | None = None
    ) -> Reply:
        return await self.request(PickRequest(at=at), on_event=on_event)

    async def status(self) -> Reply:
        return await self.request(StatusRequest())

    async def home(self, on_event: EventCallback | None = None, *, declare: bool = False) -> Reply:
        return await self.request(HomeRequest(declare=declare), on_event=on_event)

    async def stop(self) -> Reply:
        return await self.request(StopRequest())

    async def estop(self, reason: str | None = None) -> Reply:
        return await self.request(EstopRequest(reason=reason))

    async def reset(self, on_event: EventCallback | None = None) -> Reply:
        return await self.request(ResetRequest(), on_event=on_event)

    async def aclose(self) -> None:
        self._writer.close()
        with contextlib.suppress(OSError):
            await self._writer.wait_closed()

    async def __aenter__(self) -> ControlClient:
        return self

    async def __aexit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        await self.aclose()
