"""The control socket's protocol: the requests (validated), the replies, the line framing."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Annotated, Any, ClassVar, Literal, TypeAlias

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError

from harvestd.errors import (
    ApiError,
    ReplyCode,
)

DEFAULT_MAX_REQUEST_BYTES = 4096


# --- requests ---------------------------------------------------------------------------------

RequestId: TypeAlias = (
    Annotated[int, Field(ge=-(2**53), le=2**53)] | Annotated[str, Field(max_length=64)]
)
COORDINATE_LIMIT_M = 10.0  # a target's coordinates, each within +-this (reach is the planner's)
Coordinate = Annotated[
    float, Field(ge=-COORDINATE_LIMIT_M, le=COORDINATE_LIMIT_M, allow_inf_nan=False)
]


class _Request(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)

    # Motion requests: the connection receives events while they run.
    streams_events: ClassVar[bool] = False
    # Stop and e-stop: never counted against a limit, never refused for load.
    halts: ClassVar[bool] = False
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


class MeasureRequest(_Request):
    """Measure the tube mouth by the marker where the arm is (idle only; nothing moves)."""

    request: Literal["measure"] = "measure"


class StopRequest(_Request):
    """Stop the current motion safely; the arm holds, the vacuum goes to its safe state."""

    request: Literal["stop"] = "stop"
    halts: ClassVar[bool] = True


class EstopRequest(_Request):
    """Cancel the current motion at once; the session faults until ``reset``."""

    request: Literal["estop"] = "estop"
    reason: Annotated[str, Field(max_length=200)] | None = None
    halts: ClassVar[bool] = True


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
    | MeasureRequest
    | StopRequest
    | EstopRequest
    | ResetRequest
    | WatchRequest,
    Field(discriminator="request"),
]
_REQUEST = TypeAdapter[Request](Request)
REQUEST_NAMES = ("pick", "status", "home", "measure", "stop", "estop", "reset", "watch")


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
