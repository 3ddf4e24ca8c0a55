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

from harvestd.api.client import ControlClient, EventCallback, Reply
from harvestd.api.protocol import (
    DEFAULT_MAX_REQUEST_BYTES,
    REQUEST_NAMES,
    EstopRequest,
    HomeRequest,
    LineFramer,
    MeasureRequest,
    Oversized,
    PickRequest,
    Request,
    RequestId,
    ResetRequest,
    StatusRequest,
    StopRequest,
    WatchRequest,
    encode,
    error_reply,
    ok_reply,
    parse_request,
)
from harvestd.api.server import (
    SOCKET_MODE,
    ControlServer,
    Handler,
    answer,
    prepare_socket_path,
)

__all__ = [
    "DEFAULT_MAX_REQUEST_BYTES",
    "REQUEST_NAMES",
    "SOCKET_MODE",
    "ControlClient",
    "ControlServer",
    "EstopRequest",
    "EventCallback",
    "Handler",
    "HomeRequest",
    "LineFramer",
    "MeasureRequest",
    "Oversized",
    "PickRequest",
    "Reply",
    "Request",
    "RequestId",
    "ResetRequest",
    "StatusRequest",
    "StopRequest",
    "WatchRequest",
    "answer",
    "encode",
    "error_reply",
    "ok_reply",
    "parse_request",
    "prepare_socket_path",
]
