"""One serial link to one board: open, handshake, request/reply, streams, watchdog feed, reconnect.

The link owns two background tasks, both named and cancelled on ``close()``: the supervisor
(re-arms or reconnects with back-off after a loss) and the heartbeat (the shared ``KeepAlive`` of
``harvestd.drivers.linkpolicy``: a PING whenever nothing was sent for ``heartbeat_ms``, so an idle
but healthy host keeps the board's watchdog fed). Its reply budget is ``ReplyBudget``, the one the
simulated devices wait out under a link-loss fault.

One request is in flight at a time. A timed-out request is resent with the same seq; the board
answers a repeated (seq, type) from its cache without running it again, so a retry never
replays a command that a newer one has replaced.
"""

from __future__ import annotations

import asyncio
import functools
from collections import deque
from collections.abc import Callable
from dataclasses import asdict
from typing import Literal, TypeVar

import serial
import serial_asyncio_fast
import structlog

from harvestd.config.drivers import LinkConfig, PortConfig
from harvestd.drivers import wire
from harvestd.drivers.linkpolicy import KeepAlive, ReplyBudget
from harvestd.drivers.serial.diagnostics import LinkStats, RingEntry
from harvestd.errors import (
    BoardRefused,
    DeviceTimeout,
    DriverError,
    FaultKind,
    LinkLost,
    WrongDevice,
)
from harvestd.tasks import start, stop_tasks

log = structlog.get_logger(__name__)

R = TypeVar("R", bound=wire.Message)
SampleHandler = Callable[[wire.Message, float], None]
RestoreHook = Callable[[], list[wire.Message]]


State = Literal["closed", "connecting", "up", "lost"]


def _kind(code: int, status: int) -> FaultKind:
    """The fault a refusal is: the e-stop open, a servo's fault line, or a driver error."""
    if wire.Status(status) & wire.Status.ESTOP:
        return FaultKind.ESTOP
    if code == wire.ErrorCode.SERVO_FAULT:
        return FaultKind.SERVO_FAULT
    return FaultKind.DRIVER


def _reason(code: int) -> str:
    """A board's error code by its name (``code N`` for one this host does not know)."""
    try:
        return wire.ErrorCode(code).name
    except ValueError:
        return f"code {code}"


class _Transport(serial_asyncio_fast.SerialTransport):
    """The library's transport, but a failed write (a hung-up port) is reported to the
    protocol as a lost connection only: the link logs the loss itself, once, with its frames,
    instead of the loop's exception handler printing a traceback on every unplug."""

    def _fatal_error(self, exc: BaseException, message: str = "") -> None:
        self._abort(exc)


class _Wire(asyncio.Protocol):
    def __init__(self, link: SerialLink, closed: asyncio.Future[None]) -> None:
        self._link = link
        self.closed = closed

    def data_received(self, data: bytes) -> None:
        self._link._on_bytes(data)

    def connection_lost(self, exc: Exception | None) -> None:
        if not self.closed.done():
            self.closed.set_result(None)
        self._link._on_connection_lost(self, exc)


class SerialLink:
    """The host end of one board's serial port.

    ``expected`` is the board kind this port must be wired to; any other answer to HELLO is
    refused with ``WrongDevice`` and the port is closed without a single command sent.
    """

    def __init__(
        self,
        name: str,
        port: PortConfig,
        config: LinkConfig,
        expected: wire.BoardKind,
        configure: wire.Configure,
    ) -> None:
        self.name = name
        self.port = port
        self.config = config
        self.expected = expected
        self.configure_message = configure
        self.stats = LinkStats()
        self.hello: wire.HelloReply | None = None
        self._state: State = "closed"
        self._reason = "not opened"
        self._ring: deque[RingEntry] = deque(maxlen=config.ring_frames)
        self._reader = wire.FrameReader()
        self._transport: asyncio.Transport | None = None
        self._protocol: _Wire | None = None
        self._lock = asyncio.Lock()
        self._seq = 0
        self._pending: tuple[int, asyncio.Future[wire.Packet]] | None = None
        self._ready_event = asyncio.Event()
        self._up_event = asyncio.Event()
        self._wake = asyncio.Event()
        self._reopen = False
        self._budget = ReplyBudget.of(config)
        self._keepalive = KeepAlive(name, config, self._ping, lambda: self._state == "up")
        self._up_since = 0.0
        self._stream_seq: int | None = None
        self._sample_handlers: list[SampleHandler] = []
        self._restore_hooks: list[RestoreHook] = []
        self._tasks: list[asyncio.Task[None]] = []

    # ------------------------------------------------------------ public

    @property
    def state(self) -> State:
        return self._state

    @property
    def up(self) -> bool:
        return self._state == "up"

    @property
    def reason(self) -> str:
        """Why the link is not up (or what last went wrong)."""
        return self._reason

    def ring(self) -> list[RingEntry]:
        """The last frames, oldest first."""
        return list(self._ring)

    def on_sample(self, handler: SampleHandler) -> None:
        """Call ``handler(message, receive_time_s)`` for every streamed sample."""
        self._sample_handlers.append(handler)

    def on_restore(self, hook: RestoreHook) -> None:
        """After every (re)configuration, before the link is reported up, send the commands
        ``hook()`` returns (each answered by ACK): what a device set up (a stream, the servo
        enables) and a rebooted board forgot."""
        self._restore_hooks.append(hook)

    async def open(self) -> None:
        """Connect and handshake once; ``LinkLost`` (port), ``DeviceTimeout`` (silent board) or
        ``WrongDevice``. Then start the supervisor and heartbeat."""
        if self._state != "closed":
            return
        self._state = "connecting"
        try:
            await self._connect(reopen=True)
        except BaseException:
            self._state = "closed"
            await self._close_transport()
            raise
        self._tasks = [
            start(self._supervise(), f"serial:{self.name}:supervisor"),
            start(self._keepalive.run(), f"serial:{self.name}:heartbeat"),
        ]

    async def close(self) -> None:
        """Stop the tasks and close the port. Idempotent. The board's watchdog then makes it
        safe; devices send their own safe commands before this."""
        if self._state == "closed" and not self._tasks and self._protocol is None:
            return
        self._state = "closed"
        self._reason = "closed"
        self._up_event.clear()
        tasks, self._tasks = self._tasks, []
        await stop_tasks(*tasks, report=False)  # a crash was logged as it happened
        self._fail_pending(LinkLost(f"{self.name}: link closed"))
        await self._close_transport()

    async def wait_up(self, timeout_s: float) -> None:
        """Until the link is up again (after a reconnect); ``LinkLost`` after ``timeout_s``."""
        try:
            async with asyncio.timeout(timeout_s):
                await self._up_event.wait()
        except TimeoutError:
            raise LinkLost(f"{self.name}: not back within {timeout_s} s ({self._reason})") from None

    async def request(self, message: wire.Message, reply: type[R]) -> R:
        """Send ``message``, return its reply of type ``reply``. ``LinkLost`` if the link is down
        or the board stays silent through every retry; ``BoardRefused`` on an ERROR reply."""
        if self._state != "up":
            raise LinkLost(f"{self.name}: link is down ({self._reason})")
        return await self._exchange(message, reply, self._budget.attempts, connecting=False)

    # ------------------------------------------------------------ connecting

    async def _connect(self, reopen: bool) -> None:
        if reopen:
            await self._close_transport()
            await self._open_port()
            if self.port.wait_ready:
                await self._wait_ready()
        self._write_raw(b"\x00")  # flush any partial frame in the board's buffer
        attempts = self._budget.attempts_within(self.config.handshake_timeout_s)
        try:
            hello = await self._exchange(wire.Hello(), wire.HelloReply, attempts, connecting=True)
        except LinkLost as exc:
            raise DeviceTimeout(
                f"{self.name}: no answer to HELLO on {self.port.path} within "
                f"{self.config.handshake_timeout_s} s ({exc})"
            ) from None
        self._check_identity(hello)
        self.hello = hello
        await self._exchange(self.configure_message, wire.Ack, attempts, connecting=True)
        for hook in self._restore_hooks:
            for message in hook():
                await self._exchange(message, wire.Ack, attempts, connecting=True)
        self._state = "up"
        self._up_since = asyncio.get_running_loop().time()
        self.stats.connects += 1
        self._reason = "up"
        self._up_event.set()
        log.info(
            "serial.up",
            link=self.name,
            port=self.port.path,
            firmware=hello.firmware,
            features=repr(wire.Features(hello.features)),
        )

    def _check_identity(self, hello: wire.HelloReply) -> None:
        problems = []
        if hello.kind != self.expected:
            try:
                kind = wire.BoardKind(hello.kind).name.lower()
            except ValueError:
                kind = f"unknown kind {hello.kind}"
            expected = self.expected.name.lower()
            problems.append(f"answers as the {kind} board, expected the {expected} board")
        if hello.protocol_version != wire.PROTOCOL_VERSION:
            problems.append(
                f"speaks protocol {hello.protocol_version}, expected {wire.PROTOCOL_VERSION}"
            )
        if problems:
            message = f"{self.name} on {self.port.path}: " + "; ".join(problems) + ": refused"
            self._log_fault("serial.wrong_device", message)
            raise WrongDevice(message)

    async def _open_port(self) -> None:
        loop = asyncio.get_running_loop()
        self._reader = wire.FrameReader()
        self._ready_event.clear()
        self._stream_seq = None
        closed: asyncio.Future[None] = loop.create_future()
        protocol = _Wire(self, closed)
        try:
            # Opened in the executor: a USB port's open can block for milliseconds.
            port = await loop.run_in_executor(
                None,
                functools.partial(
                    serial.serial_for_url, self.port.path, baudrate=self.port.baud, exclusive=True
                ),
            )
        except (OSError, serial.SerialException, ValueError) as exc:
            raise LinkLost(f"{self.name}: cannot open {self.port.path}: {exc}") from None
        self._transport = _Transport(loop, protocol, port)
        self._protocol = protocol

    async def _wait_ready(self) -> None:
        try:
            async with asyncio.timeout(self.port.ready_timeout_s):
                await self._ready_event.wait()
        except TimeoutError:
            # A board whose reset-on-open is disabled says nothing; HELLO decides.
            log.info("serial.no_ready_banner", link=self.name, timeout_s=self.port.ready_timeout_s)

    async def _close_transport(self) -> None:
        transport, protocol = self._transport, self._protocol
        self._transport = None
        self._protocol = None
        if transport is not None:
            transport.abort()
        if protocol is not None:
            # The port is closed in an executor; wait so that a reopen finds it free.
            await asyncio.shield(protocol.closed)

    # ------------------------------------------------------------ losing and recovering

    def _lost(self, reason: str, reopen: bool) -> None:
        """Mark the link down; the supervisor re-arms (``reopen=False``) or reconnects."""
        if self._state in ("closed", "lost"):
            self._reopen = self._reopen or reopen
            return
        was_up = self._state == "up"
        self._state = "lost"
        self._reason = reason
        self._reopen = reopen
        self._up_event.clear()
        if was_up:
            self.stats.losses += 1
            self._log_fault("serial.lost", reason)
        self._fail_pending(LinkLost(f"{self.name}: {reason}"))
        self._wake.set()

    async def _supervise(self) -> None:
        loop = asyncio.get_running_loop()
        delay = self.config.backoff_initial_s
        while True:
            await self._wake.wait()
            self._wake.clear()
            if loop.time() - self._up_since >= self.config.backoff_max_s:
                delay = self.config.backoff_initial_s
            else:  # a link that drops again at once backs off too, not only a failed connect
                await asyncio.sleep(delay)
                delay = min(delay * self.config.backoff_factor, self.config.backoff_max_s)
            while self._state == "lost":
                reopen = self._reopen
                self._state = "connecting"
                try:
                    await self._connect(reopen=reopen)
                except DriverError as exc:
                    await self._close_transport()
                    self._state = "lost"
                    self._reopen = True
                    self._reason = str(exc)
                    log.warning(
                        "serial.reconnect_failed", link=self.name, error=str(exc), retry_s=delay
                    )
                    await asyncio.sleep(delay)
                    delay = min(delay * self.config.backoff_factor, self.config.backoff_max_s)

    async def _ping(self) -> None:
        await self.request(wire.Ping(), wire.Ack)

    def _fail_pending(self, exc: Exception) -> None:
        if self._pending is not None:
            _, future = self._pending
            if not future.done():
                future.set_exception(exc)

    # ------------------------------------------------------------ request/reply

    def _next_seq(self) -> int:
        self._seq = (self._seq + 1) & 0xFF
        return self._seq

    async def _exchange(
        self, message: wire.Message, reply: type[R], attempts: int, *, connecting: bool
    ) -> R:
        """``connecting``: the handshake's own requests, the only ones allowed before up."""
        loop = asyncio.get_running_loop()
        timeout_s = self._budget.timeout_s
        async with self._lock:
            allowed = "connecting" if connecting else "up"
            if self._state != allowed or self._transport is None:
                raise LinkLost(f"{self.name}: link is down ({self._reason})")
            seq = self._next_seq()
            frame = wire.encode(message, seq)
            for attempt in range(attempts):
                future: asyncio.Future[wire.Packet] = loop.create_future()
                self._pending = (seq, future)
                if attempt:
                    self.stats.retries += 1
                    self._write_raw(b"\x00")
                self._write(frame, message, seq)
                try:
                    # asyncio.timeout, not wait_for: on 3.11 wait_for can swallow a cancel (an
                    # e-stop of the motion awaiting this reply) that lands as the reply arrives.
                    async with asyncio.timeout(timeout_s):
                        packet = await future
                except TimeoutError:
                    self.stats.timeouts += 1
                    continue
                finally:
                    self._pending = None
                return self._check_reply(message, packet.message, reply)
            reason = f"no reply to {message.NAME} after {attempts} attempts"
            if self._state == "up":
                self._lost(reason, reopen=True)
            raise LinkLost(f"{self.name}: {reason}")

    def _check_reply(self, request: wire.Message, answer: wire.Message, reply: type[R]) -> R:
        if isinstance(answer, wire.ErrorReply):
            if answer.code in (wire.ErrorCode.WATCHDOG_TRIPPED, wire.ErrorCode.NOT_CONFIGURED):
                if answer.code == wire.ErrorCode.WATCHDOG_TRIPPED:
                    self.stats.watchdog_trips += 1
                if self._state == "up":
                    self._lost(f"board {wire.ErrorCode(answer.code).name.lower()}", reopen=False)
            raise BoardRefused(
                self.name,
                request.NAME,
                answer.code,
                answer.status,
                _reason(answer.code),
                _kind(answer.code, answer.status),
                repr(wire.Status(answer.status)),
            )
        if not isinstance(answer, reply):
            raise DriverError(f"{self.name}: {request.NAME} answered by {answer.NAME}")
        status = getattr(answer, "status", None)
        tripped = status is not None and bool(status & wire.Status.WATCHDOG_TRIPPED)
        if tripped and self._state == "up":
            self.stats.watchdog_trips += 1
            self._lost("board watchdog tripped", reopen=False)
        return answer

    def _write(self, frame: bytes, message: wire.Message, seq: int) -> None:
        self._write_raw(frame)
        self.stats.frames_tx += 1
        self._record("tx", seq, message.NAME, frame[:-1])  # without its delimiter, as received

    def _write_raw(self, data: bytes) -> None:
        transport = self._transport
        if transport is None or transport.is_closing():
            return
        transport.write(data)
        self._keepalive.sent(asyncio.get_running_loop().time())

    # ------------------------------------------------------------ receiving

    def _on_bytes(self, data: bytes) -> None:
        now = asyncio.get_running_loop().time()
        before = self._reader.garbage_bytes
        for item in self._reader.feed(data):
            if isinstance(item, wire.DecodeError):
                if isinstance(item, wire.CrcError):
                    self.stats.crc_errors += 1
                else:
                    self.stats.framing_errors += 1
                self._record("bad", -1, type(item).__name__, item.frame)
                log.debug("serial.bad_frame", link=self.name, error=str(item))
                continue
            self.stats.frames_rx += 1
            self._record("rx", item.seq, item.message.NAME, item.frame)
            self._dispatch(item, now)
        self.stats.garbage_bytes += self._reader.garbage_bytes - before

    def _dispatch(self, packet: wire.Packet, now: float) -> None:
        message = packet.message
        if isinstance(message, wire.Ready):
            self._ready_event.set()
            if self._state == "up":
                self.stats.board_resets += 1
                self._lost("board reset (READY while connected)", reopen=False)
            return
        if wire.is_unsolicited(message.TYPE):
            self._on_sample(packet, now)
            return
        pending = self._pending
        if pending is None or pending[0] != packet.seq or pending[1].done():
            self.stats.stale_replies += 1
            return
        pending[1].set_result(packet)

    def _on_sample(self, packet: wire.Packet, now: float) -> None:
        if self._state != "up":
            return
        self.stats.samples += 1
        if self._stream_seq is not None:
            self.stats.samples_missed += (packet.seq - self._stream_seq - 1) & 0xFF
        self._stream_seq = packet.seq
        for handler in self._sample_handlers:
            handler(packet.message, now)

    def _on_connection_lost(self, protocol: _Wire, exc: Exception | None) -> None:
        if protocol is not self._protocol:
            return  # an older transport we closed ourselves
        self._transport = None
        self._protocol = None
        detail = f": {exc}" if exc else ""
        self._lost(f"port {self.port.path} closed{detail}", reopen=True)

    # ------------------------------------------------------------ fault log

    def _record(
        self, direction: Literal["tx", "rx", "bad"], seq: int, what: str, frame: bytes
    ) -> None:
        now = asyncio.get_running_loop().time()
        self._ring.append(RingEntry(now, direction, seq, what, frame))

    def _log_fault(self, event: str, reason: str) -> None:
        log.warning(
            event,
            link=self.name,
            port=self.port.path,
            reason=reason,
            stats=asdict(self.stats),
            frames=[entry.as_log() for entry in self._ring],
        )
