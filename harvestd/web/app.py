"""The dashboard's HTTP application (aiohttp): the page, its JSON reads, the live stream, the
frame, the commands and ``/metrics``.

Commands are the control socket's requests, as its JSON (``{"request": "stop"}``), parsed by the
same parser and answered by the same ``Service.handle``: the session stays the one gatekeeper.
Their replies are the socket's replies, with an HTTP status for the error code. Stop and e-stop
are never refused for load.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Awaitable, Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from aiohttp import web

from harvestd.api import WatchRequest, answer, encode, error_reply, parse_request
from harvestd.errors import ApiError, ReplyCode
from harvestd.logs import get_logger
from harvestd.metrics import CONTENT_TYPE as METRICS_CONTENT_TYPE
from harvestd.records import pick_to_dict
from harvestd.vision import LastSight
from harvestd.web.access import TokenFile, loopback_host
from harvestd.web.frame import XYZ, FrameImages
from harvestd.web.live import LiveFeed, TooManyStreams

if TYPE_CHECKING:
    from harvestd.daemon import Service

log = get_logger("harvestd.web")

STATIC_DIR = Path(__file__).parent / "static"
STATE_RATE_HZ = 4.0  # state events per second per live stream
MAX_COMMANDS_IN_FLIGHT = 8  # commands other than stop and e-stop, from every browser together
PICKS_LISTED = 50  # /api/picks by default (at most the session's last 1000)
_REFUSAL_LOG_S = 10.0  # at most one refusal line this often; the rest are counted
_WRITE_TIMEOUT_S = 10.0  # a live stream whose browser takes no data this long is ended

HTTP_STATUS: Mapping[ReplyCode, int] = {
    ReplyCode.BAD_REQUEST: 400,
    ReplyCode.UNKNOWN_REQUEST: 400,
    ReplyCode.TOO_LARGE: 413,
    ReplyCode.BUSY: 409,
    ReplyCode.UNREACHABLE: 422,
    ReplyCode.FAULT: 409,
    ReplyCode.STOPPED: 409,
    ReplyCode.NOT_READY: 409,
    ReplyCode.INTERNAL: 500,
}
_SECURITY_HEADERS = {
    "Content-Security-Policy": "default-src 'self'; img-src 'self' blob: data:; "
    "frame-ancestors 'none'; base-uri 'none'; form-action 'none'",
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
    "X-Frame-Options": "DENY",
}
Handler = Callable[[web.Request], Awaitable[web.StreamResponse]]


def json_response(body: Mapping[str, Any], status: int = 200) -> web.Response:
    """``body`` as JSON (non-finite numbers as null, as on the socket)."""
    return web.Response(body=encode(body), status=status, content_type="application/json")


def error_response(status: int, code: str, message: str) -> web.Response:
    return json_response({"ok": False, "error": {"code": code, "message": message}}, status)


class Dashboard:
    """The application over one ``Service``. ``reads_need_token``: on an address other than
    loopback; ``loopback``: answer only requests whose Host names loopback."""

    def __init__(
        self,
        service: Service,
        token: TokenFile,
        *,
        loopback: bool,
        reads_need_token: bool,
    ) -> None:
        self.service = service
        self.token = token
        self.loopback = loopback
        self.reads_need_token = reads_need_token
        self.feed = LiveFeed(
            self.state, rate_hz=STATE_RATE_HZ, max_streams=service.config.daemon.max_clients
        )
        self.images = FrameImages(self._frame_source, service.config.camera.extrinsics)
        self._commands_in_flight = 0
        self._last_refusal_log_s = -math.inf
        self._unlogged_refusals = 0

    def application(self) -> web.Application:
        app = web.Application(
            middlewares=[self._guard], client_max_size=self.service.config.daemon.request_max_bytes
        )
        app.on_response_prepare.append(self._headers)
        app.router.add_get("/", self._page)
        app.router.add_static("/static/", STATIC_DIR)
        app.router.add_get("/api/info", self._info)
        app.router.add_get("/api/state", self._state)
        app.router.add_get("/api/events", self._events)
        app.router.add_get("/api/picks", self._picks)
        app.router.add_get("/api/picks/{pick_id}", self._pick)
        app.router.add_get("/api/frame.jpg", self._frame)
        app.router.add_post("/api/request", self._request)
        app.router.add_get("/metrics", self._metrics)
        return app

    # -- what the page reads ----------------------------------------------------------------

    def _frame_source(self) -> tuple[LastSight | None, XYZ | None]:
        return self.service.last_sight(), self.service.session.cycle.target_base_m

    def state(self) -> dict[str, Any]:
        """What the page shows, as one object: the status (``Service.status``), the running
        pick's target, the last frame (its sightings; ``key`` changes with its image) and the
        recent faults."""
        sight, target = self._frame_source()
        frame = None
        if sight is not None:
            now = self.service.loop_time()
            frame = {
                "key": f"{sight.taken_s:.6f}:{target}",
                "seconds_ago": now - sight.taken_s,
                "age_s": max(0.0, sight.taken_s - sight.frame.stamp_s),
                "width_px": int(sight.frame.rgb.shape[1]),
                "height_px": int(sight.frame.rgb.shape[0]),
                "sightings": [
                    {"box_px": s.box_px, "score": s.score, "centre_base_m": s.centre_base_m}
                    for s in sight.sightings
                ],
            }
        return {
            "status": self.service.status(),
            "target_base_m": target,
            "frame": frame,
            "faults": list(self.feed.faults),
            "wall_time": time.time(),
        }

    async def _page(self, request: web.Request) -> web.StreamResponse:
        return web.FileResponse(STATIC_DIR / "index.html")

    async def _info(self, request: web.Request) -> web.StreamResponse:
        arm = self.service.config.arm
        return json_response(
            {
                "session_id": self.service.session.session.session_id,
                "limits": {
                    "pan_deg": [arm.pan.min_deg, arm.pan.max_deg],
                    "tilt_deg": [arm.tilt.min_deg, arm.tilt.max_deg],
                    "prismatic_m": [arm.prismatic.min_m, arm.prismatic.max_m],
                },
                "token_file": str(self.token.path),
                "reads_need_token": self.reads_need_token,
                "state_rate_hz": STATE_RATE_HZ,
            }
        )

    async def _state(self, request: web.Request) -> web.StreamResponse:
        return json_response(self.state())

    async def _events(self, request: web.Request) -> web.StreamResponse:
        try:
            chunks = self.feed.stream()
            first = await anext(chunks)
        except TooManyStreams as exc:
            return error_response(503, str(ReplyCode.BUSY), str(exc))
        except StopAsyncIteration:
            return error_response(503, str(ReplyCode.NOT_READY), "harvestd is stopping")
        response = web.StreamResponse(
            headers={"Content-Type": "text/event-stream", "Cache-Control": "no-store"}
        )
        try:
            await response.prepare(request)
            await response.write(first)
            async for chunk in chunks:
                async with asyncio.timeout(_WRITE_TIMEOUT_S):
                    await response.write(chunk)
        except (ConnectionError, RuntimeError, TimeoutError):  # gone, or reads no more
            pass
        finally:
            await chunks.aclose()
        return response

    async def _picks(self, request: web.Request) -> web.StreamResponse:
        text = request.query.get("limit", str(PICKS_LISTED))
        if not text.isascii() or not text.isdigit() or not 1 <= int(text) <= 1000:
            code = str(ReplyCode.BAD_REQUEST)
            return error_response(400, code, f"limit: {text[:20]!r} is not a number 1..1000")
        records = list(self.service.session.records)[-int(text) :]
        return json_response(
            {"picks": [pick_to_dict(r, include_trace=False) for r in reversed(records)]}
        )

    async def _pick(self, request: web.Request) -> web.StreamResponse:
        pick_id = request.match_info["pick_id"]
        for record in reversed(self.service.session.records):
            if record.pick_id == pick_id:
                return json_response(pick_to_dict(record, include_trace=True))
        return error_response(404, "not_found", f"no pick {pick_id[:80]!r} in this session")

    async def _frame(self, request: web.Request) -> web.StreamResponse:
        jpeg = await self.images.jpeg()
        if jpeg is None:
            return error_response(404, "not_found", "no camera frame yet: nothing was sighted")
        return web.Response(body=jpeg, content_type="image/jpeg")

    async def _metrics(self, request: web.Request) -> web.StreamResponse:
        body = self.service.metrics.exposition()
        return web.Response(body=body, headers={"Content-Type": METRICS_CONTENT_TYPE})

    # -- commands ---------------------------------------------------------------------------

    async def _request(self, request: web.Request) -> web.StreamResponse:
        refused = self._unauthorized(request)
        if refused is not None:
            return refused
        max_bytes = self.service.config.daemon.request_max_bytes
        try:
            body = await request.read()
        except web.HTTPRequestEntityTooLarge:
            error = ApiError(ReplyCode.TOO_LARGE, f"request longer than {max_bytes} bytes")
            return self._refuse(error)
        parsed = parse_request(body.strip(), max_bytes)
        if isinstance(parsed, tuple):
            return self._refuse(*parsed)
        if isinstance(parsed, WatchRequest):
            error = ApiError(ReplyCode.BAD_REQUEST, "watch: read /api/events instead")
            return self._refuse(error, parsed.id)
        if not parsed.halts:
            if self._commands_in_flight >= MAX_COMMANDS_IN_FLIGHT:
                busy = f"{MAX_COMMANDS_IN_FLIGHT} commands already in flight"
                return self._refuse(ApiError(ReplyCode.BUSY, busy), parsed.id, status=429)
            self._commands_in_flight += 1
        try:
            reply, code = await answer(self.service, parsed, client="http")
        finally:
            if not parsed.halts:
                self._commands_in_flight -= 1
        return json_response(reply, 200 if code is None else HTTP_STATUS[code])

    def _refuse(
        self, error: ApiError, request_id: Any = None, *, status: int | None = None
    ) -> web.Response:
        self._log_refusal("dashboard request refused", code=str(error.code), error=error.message)
        return json_response(error_reply(error, request_id), status or HTTP_STATUS[error.code])

    def _unauthorized(self, request: web.Request) -> web.Response | None:
        """The refusal of a request without the right token (None: it has it)."""
        matches = self.token.matches(request.headers.get("Authorization"))
        if matches:
            return None
        where = f"the token is in {self.token.path}"
        if matches is None:
            self._log_refusal("dashboard request without a token", path=request.path)
            return error_response(
                401,
                "unauthorized",
                f"this needs the dashboard's token (Authorization: Bearer TOKEN); {where}",
            )
        self._log_refusal("dashboard request with a wrong token", path=request.path)
        return error_response(403, "forbidden", f"wrong token; {where}")

    def _log_refusal(self, event: str, **fields: object) -> None:
        # At most one line every _REFUSAL_LOG_S: a flood must not drown the fault lines.
        now = time.monotonic()
        if now - self._last_refusal_log_s < _REFUSAL_LOG_S:
            self._unlogged_refusals += 1
            return
        log.warning(event, unlogged_since=self._unlogged_refusals, **fields)
        self._last_refusal_log_s, self._unlogged_refusals = now, 0

    # -- every request ----------------------------------------------------------------------

    @web.middleware
    async def _guard(self, request: web.Request, handler: Handler) -> web.StreamResponse:
        if self.loopback and not loopback_host(request.host):
            self._log_refusal("dashboard request for another host", host=request.host[:80])
            return error_response(
                403,
                "forbidden",
                f"Host {request.host[:80]!r}: this dashboard answers loopback names only",
            )
        reading = request.method in ("GET", "HEAD")
        guarded = request.path.startswith("/api/") or request.path == "/metrics"
        if reading and guarded and self.reads_need_token:
            refused = self._unauthorized(request)
            if refused is not None:
                return refused
        return await handler(request)

    async def _headers(self, request: web.Request, response: web.StreamResponse) -> None:
        response.headers.update(_SECURITY_HEADERS)
        if request.path.startswith("/api/") or request.path == "/metrics":
            response.headers["Cache-Control"] = "no-store"
        if response.status == 401:
            response.headers["WWW-Authenticate"] = 'Bearer realm="harvestd"'
