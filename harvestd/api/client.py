"""The control socket's client, as the CLI uses it: one request at a time, events passed on."""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import json
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from types import TracebackType
from typing import Any

from harvestd import events
from harvestd.api.protocol import (
    EstopRequest,
    HomeRequest,
    MeasureRequest,
    PickRequest,
    Request,
    ResetRequest,
    StatusRequest,
    StopRequest,
    WatchRequest,
    encode,
)
from harvestd.errors import (
    ApiError,
    DaemonUnreachable,
    FaultKind,
    ReplyCode,
)
from harvestd.events import Event

_CLIENT_LINE_LIMIT = 16 * 1024 * 1024  # replies may carry records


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
        except OSError:
            # A daemon that refused the connection said why before it closed: read that.
            pass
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

    async def measure(self) -> Reply:
        return await self.request(MeasureRequest())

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
