"""The two boards' firmware, emulated: ``docs/protocol.md`` on top of the simulated plant.

Bytes in, bytes out, at the world's time: no I/O here (``emulated.py`` carries the bytes over
pseudo-ttys). The board state machine (BOOT, IDENTIFIED, ARMED, TRIPPED), the duplicate-request
cache, the streams, the watchdog and the error replies are the protocol's; the plant actions are
the world's firmware API (``world.pulse_board``, ``world.counter_board``).

The plant's own pulse-board model also has a watchdog with the same rule (any frame feeds it);
this firmware feeds it on every valid frame, so both expire together and the plant goes safe at
the exact substep of ``last frame + watchdog_ms``. The protocol's latching (refuse motion until
a new CONFIGURE) is kept here.
"""

from __future__ import annotations

import enum
import random
from collections import Counter

from harvestd.config import HarvestdConfig
from harvestd.drivers import wire
from harvestd.drivers.sim.servo import POSITION
from harvestd.drivers.sim.world import World
from harvestd.errors import EmulatedRefusal

FIRMWARE_VERSION = (1, 0, 0)
_ANY_STATE = (
    wire.Hello,
    wire.Configure,
    wire.Ping,
    wire.GetStats,
    wire.ReadAnalog,
    wire.ReadCounts,
    wire.ValveHold,
)
_MIN_STREAM_PERIOD_US = 500
# As the real firmware (firmware/core/pulse_board.h): MOVE_TO's trapezoid and its slowest
# rate, and the valve command's range (the DAC stage's -10 V to +10 V).
MOVE_ACCEL_SPS2 = 200_000
MOVE_MIN_SPS = 200
VALVE_MIN_MV = -10_000
VALVE_MAX_MV = 10_000


class BoardState(enum.Enum):
    BOOT = "boot"
    IDENTIFIED = "identified"
    ARMED = "armed"
    TRIPPED = "tripped"


def _refusal(code: wire.ErrorCode) -> EmulatedRefusal:
    """A handler's refusal, turned into an ERROR reply with ``code``."""
    return EmulatedRefusal(code, code.name)


def _sat16(value: int) -> int:
    return min(value, 0xFFFF)


class BoardFirmware:
    """What both boards share. Subclasses add their commands in ``handle``."""

    kind: wire.BoardKind
    features: wire.Features
    max_step_rate_sps = 0

    def __init__(self, world: World, config: HarvestdConfig) -> None:
        self.world = world
        self.config = config
        self.answer_as: wire.BoardKind | None = None  # fault: HELLO says another board
        self.boots = 0
        self.frames_ok = 0
        self.crc_errors = 0
        self.framing_errors = 0
        self.watchdog_trips = 0
        self.requests: Counter[str] = Counter()  # every valid request since creation, by name
        self._reader = wire.FrameReader()
        self.reset()

    # ------------------------------------------------------------ lifecycle

    def reset(self) -> bytes:
        """Power-on or reset: safe outputs, state BOOT. Returns the READY frame to send."""
        self.boots += 1
        self.state = BoardState.BOOT
        self.watchdog_ms = 0
        self.vacuum_safe_on = False
        self.valve_null_mv = 0
        self.last_frame_s: float | None = None
        self.stream_period_us = 0
        self._next_sample_s = 0.0
        self._stream_seq = 0
        self._cache: tuple[int, int, bytes] | None = None
        self._reader = wire.FrameReader()
        self.power_on()
        return b"\x00" + wire.encode(wire.Ready(self._kind_reported(), wire.PROTOCOL_VERSION), 0)

    def power_on(self) -> None:
        """The board's outputs at boot."""

    def _kind_reported(self) -> int:
        return int(self.answer_as if self.answer_as is not None else self.kind)

    @property
    def board_us(self) -> int:
        return int(self.world.elapsed_s * 1e6) & 0xFFFFFFFF

    # ------------------------------------------------------------ bytes

    def receive(self, data: bytes) -> bytes:
        """Bytes from the host; returns the bytes to send back."""
        out = bytearray()
        for item in self._reader.feed(data):
            if isinstance(item, wire.CrcError):
                self.crc_errors += 1
            elif isinstance(item, wire.DecodeError):
                self.framing_errors += 1
            else:
                out += self._on_packet(item)
        return bytes(out)

    def tick(self) -> bytes:
        """Time has passed (the world is advanced to now): watchdog and streams."""
        now = self.world.now_s
        self._check_watchdog(now)
        out = bytearray()
        if self.stream_period_us:
            period = self.stream_period_us / 1e6
            if now >= self._next_sample_s:
                out += wire.encode(self.sample(), self._stream_seq)
                self._stream_seq = (self._stream_seq + 1) & 0xFF
                self._next_sample_s += period
                if self._next_sample_s < now:
                    self._next_sample_s = now + period
        return bytes(out)

    def _check_watchdog(self, now: float) -> None:
        if (
            self.state is BoardState.ARMED
            and self.last_frame_s is not None
            and now >= self.last_frame_s + self.watchdog_ms / 1000.0
        ):
            self._trip()

    def _trip(self) -> None:
        self.state = BoardState.TRIPPED
        self.stream_period_us = 0
        self.watchdog_trips += 1
        self.go_safe()

    def go_safe(self) -> None:
        """The watchdog's action: safe outputs, and no motion state kept that a later command
        (an ENABLE after the re-arm) could resume."""

    def _on_packet(self, packet: wire.Packet) -> bytes:
        message = packet.message
        if not wire.is_request(message.TYPE):
            return self._error(packet, wire.ErrorCode.UNKNOWN_TYPE)
        self.frames_ok += 1
        self.requests[message.NAME] += 1
        # The watchdog expired before this frame even if no tick has looked since.
        self._check_watchdog(self.world.now_s)
        self.last_frame_s = self.world.now_s
        self.feed()
        if isinstance(message, wire.Hello):
            self._cache = None  # a new session: never answer its seqs from the old one's cache
        elif self._cache is not None and self._cache[:2] == (packet.seq, message.TYPE):
            return self._cache[2]
        try:
            reply = self._dispatch(message)
        except EmulatedRefusal as refusal:
            frame = self._error(packet, wire.ErrorCode(refusal.code))
        else:
            frame = wire.encode(reply, packet.seq)
        self._cache = (packet.seq, message.TYPE, frame)
        return frame

    def _error(self, packet: wire.Packet, code: wire.ErrorCode) -> bytes:
        reply = wire.ErrorReply(int(code), packet.message.TYPE, self.status())
        return wire.encode(reply, packet.seq)

    def feed(self) -> None:
        """Every valid frame feeds the plant board's watchdog too."""

    def _dispatch(self, message: wire.Message) -> wire.Message:
        if not isinstance(message, _ANY_STATE):
            if self.state is BoardState.TRIPPED:
                raise _refusal(wire.ErrorCode.WATCHDOG_TRIPPED)
            if self.state is not BoardState.ARMED:
                raise _refusal(wire.ErrorCode.NOT_CONFIGURED)
        match message:
            case wire.Hello():
                if self.state is BoardState.BOOT:
                    self.state = BoardState.IDENTIFIED
                return wire.HelloReply(
                    self._kind_reported(),
                    wire.PROTOCOL_VERSION,
                    *FIRMWARE_VERSION,
                    int(self.features),
                    self.max_step_rate_sps,
                )
            case wire.Configure(watchdog_ms=ms, vacuum_safe_on=safe, valve_null_mv=null):
                if not 10 <= ms <= 10000 or safe not in (0, 1):
                    raise _refusal(wire.ErrorCode.OUT_OF_RANGE)
                self.watchdog_ms = ms
                self.vacuum_safe_on = bool(safe)
                self.valve_null_mv = null
                self.state = BoardState.ARMED
                self.configure()
                return self.ack()
            case wire.Ping():
                return self.ack()
            case wire.GetStats():
                return wire.Stats(
                    _sat16(self.frames_ok),
                    _sat16(self.crc_errors),
                    _sat16(self.framing_errors),
                    _sat16(self.watchdog_trips),
                    _sat16(self.boots),
                )
            case wire.Stream(period_us=period):
                if period and not _MIN_STREAM_PERIOD_US <= period <= 1_000_000:
                    raise _refusal(wire.ErrorCode.OUT_OF_RANGE)
                self.stream_period_us = period
                self._next_sample_s = self.world.now_s
                return self.ack()
        return self.handle(message)

    def configure(self) -> None:
        """CONFIGURE accepted: pass the watchdog and safe state to the plant."""

    def handle(self, message: wire.Message) -> wire.Message:
        """The board's own commands; ``EmulatedRefusal`` to answer ERROR."""
        raise _refusal(wire.ErrorCode.WRONG_BOARD)

    def ack(self) -> wire.Ack:
        return wire.Ack(self.status())

    def status(self) -> int:
        flags = wire.Status(0)
        if self.state is BoardState.ARMED:
            flags |= wire.Status.ARMED
        if self.state is BoardState.TRIPPED:
            flags |= wire.Status.WATCHDOG_TRIPPED
        if self.stream_period_us:
            flags |= wire.Status.STREAMING
        return int(flags | self.outputs())

    def outputs(self) -> wire.Status:
        return wire.Status(0)

    def sample(self) -> wire.Message:
        raise NotImplementedError


class PulseBoardFirmware(BoardFirmware):
    """The Uno: step pulses and enables, the valve, the BTL6, the vacuum relay and sensor."""

    kind = wire.BoardKind.PULSE
    features = (
        wire.Features.STEP_PULSES
        | wire.Features.VALVE
        | wire.Features.TRANSDUCER
        | wire.Features.PRESSURE
        | wire.Features.VACUUM
    )

    def __init__(self, world: World, config: HarvestdConfig) -> None:
        self.max_step_rate_sps = config.drivers.emulator.max_step_rate_hz
        self._transducer = config.drivers.transducer
        self._pressure = config.drivers.pressure_sensor
        super().__init__(world, config)

    def power_on(self) -> None:
        board = self.world.pulse_board
        self.enabled = 0
        self.rates = (0, 0)
        # The inputs (for tests): each ClearPath's HLFB deasserted, and the e-stop loop open.
        self.servo_fault = [False, False]
        self.estop_open = False
        self._estop_seen = False
        # The step registers read 0 at boot.
        self.offset = (-self.world.pan.generated, -self.world.tilt.generated)
        board.stop_pulses()
        board.valve_hold()
        board.set_vacuum(False)

    def feed(self) -> None:
        self.world.pulse_board.ping()

    def configure(self) -> None:
        board = self.world.pulse_board
        board.set_watchdog_ms(self.watchdog_ms)
        board.vacuum_safe_on = self.vacuum_safe_on

    def go_safe(self) -> None:
        # Stopped means stopped: the rates are gone, not only the pulses (docs/protocol.md 5).
        self.rates = (0, 0)
        # The plant's own watchdog normally acted already, at the same substep.
        if self.world.pulse_board.watchdog_deadline_s() is not None:
            self.world.pulse_board.trip_watchdog()

    def _apply_rates(self) -> None:
        pan, tilt = self.rates
        self.world.pulse_board.set_step_rates(
            pan if self.enabled & 1 else 0, tilt if self.enabled & 2 else 0
        )

    def _moving(self) -> bool:
        return any(
            axis.mode == POSITION and axis.generated != axis.target_counts
            for axis in (self.world.pan, self.world.tilt)
        )

    def _faulted(self) -> bool:
        """As the firmware: the e-stop open, or an enabled axis's HLFB deasserted."""
        return self.estop_open or any(
            fault and self.enabled & (1 << axis) for axis, fault in enumerate(self.servo_fault)
        )

    def tick(self) -> bytes:
        # The firmware's inputs: an axis whose servo dropped out gets no more pulses; an open
        # e-stop stops both, holds the valve and puts the vacuum in its safe state.
        rates = list(self.rates)
        for index, axis in enumerate((self.world.pan, self.world.tilt)):
            if self.estop_open or (self.servo_fault[index] and self.enabled & (1 << index)):
                rates[index] = 0
                if axis.mode == POSITION:
                    axis.stop()  # cancels that axis's MOVE_TO
        if self.estop_open and not self._estop_seen:
            self.world.pulse_board.valve_hold()
            self.world.pulse_board.set_vacuum(self.vacuum_safe_on)
        self._estop_seen = self.estop_open
        if tuple(rates) != self.rates:
            self.rates = (rates[0], rates[1])
            self._apply_rates()
        return super().tick()

    def outputs(self) -> wire.Status:
        flags = wire.Status(0)
        if self.enabled & 1:
            flags |= wire.Status.PAN_ENABLED
            if self.servo_fault[0]:
                flags |= wire.Status.PAN_FAULT
        if self.enabled & 2:
            flags |= wire.Status.TILT_ENABLED
            if self.servo_fault[1]:
                flags |= wire.Status.TILT_FAULT
        if self.estop_open:
            flags |= wire.Status.ESTOP
        if self._moving():
            flags |= wire.Status.MOVING
        if self.world.vacuum.on:
            flags |= wire.Status.VACUUM_ON
        return flags

    def _analog(self, position_m: float, vacuum_kpa: float) -> tuple[int, int]:
        transducer = round(self._transducer.millivolts(position_m))
        pressure = round(self._pressure.millivolts(vacuum_kpa))
        return max(0, min(0xFFFF, transducer)), max(0, min(0xFFFF, pressure))

    def sample(self) -> wire.Message:
        # Read the inputs without the plant board's frame bookkeeping: a stream is not a frame
        # from the host and must not feed the watchdog.
        world = self.world
        transducer, pressure = self._analog(world.carriage.transducer_m(), world.vacuum.read_kpa())
        return wire.AnalogSample(transducer, pressure, self.status(), self.board_us)

    def handle(self, message: wire.Message) -> wire.Message:
        board = self.world.pulse_board
        ceiling = self.max_step_rate_sps
        match message:
            case wire.Enable(mask=mask):
                if mask & ~0b11:
                    raise _refusal(wire.ErrorCode.OUT_OF_RANGE)
                self.enabled = mask
                if not mask & 1:
                    self.rates = (0, self.rates[1])
                if not mask & 2:
                    self.rates = (self.rates[0], 0)
                self._apply_rates()
            case wire.SetRates(pan_sps=pan, tilt_sps=tilt):
                if abs(pan) > ceiling or abs(tilt) > ceiling:
                    raise _refusal(wire.ErrorCode.OUT_OF_RANGE)
                if (pan or tilt) and self._faulted():
                    raise _refusal(wire.ErrorCode.SERVO_FAULT)
                self.rates = (pan, tilt)
                self._apply_rates()
            case wire.MoveTo(pan_counts=pan, tilt_counts=tilt, max_sps=max_sps):
                if not 0 < max_sps <= ceiling:
                    raise _refusal(wire.ErrorCode.OUT_OF_RANGE)
                if self._faulted():
                    raise _refusal(wire.ErrorCode.SERVO_FAULT)
                # The firmware's ramp: up to max_sps at its own acceleration; a disabled axis
                # stays.
                for axis in (self.world.pan, self.world.tilt):
                    axis.move_rate_hz = min(float(max_sps), axis.cap_hz)
                    axis.move_accel_hz_s = float(MOVE_ACCEL_SPS2)
                    axis.move_min_hz = float(min(MOVE_MIN_SPS, max_sps))
                here_pan, here_tilt = board.position_counts()
                self.rates = (0, 0)
                board.move_to_counts(
                    pan - self.offset[0] if self.enabled & 1 else here_pan,
                    tilt - self.offset[1] if self.enabled & 2 else here_tilt,
                )
            case wire.SetPosition(pan_counts=pan, tilt_counts=tilt):
                if self._moving():
                    raise _refusal(wire.ErrorCode.BUSY)
                here_pan, here_tilt = board.position_counts()
                self.offset = (pan - here_pan, tilt - here_tilt)
            case wire.ValveSetpoint(transducer_mv=mv):
                if mv > VALVE_MAX_MV:
                    raise _refusal(wire.ErrorCode.OUT_OF_RANGE)
                board.set_valve_setpoint(self._transducer.position_m(mv))
            case wire.ValveVolts(command_mv=mv):
                if not VALVE_MIN_MV <= mv <= VALVE_MAX_MV:
                    raise _refusal(wire.ErrorCode.OUT_OF_RANGE)
                board.set_valve_volts(mv / 1000.0)
            case wire.ValveHold():
                board.valve_hold()
            case wire.SetVacuum(on=on):
                if on not in (0, 1):
                    raise _refusal(wire.ErrorCode.OUT_OF_RANGE)
                board.set_vacuum(bool(on))
            case wire.ReadAnalog():
                transducer, pressure = self._analog(
                    board.read_transducer_m(), board.read_vacuum_kpa()
                )
                return wire.Analog(transducer, pressure, self.status(), self.board_us)
            case _:
                raise _refusal(wire.ErrorCode.WRONG_BOARD)
        return self.ack()


class CounterBoardFirmware(BoardFirmware):
    """The Teensy: counts the step pulses."""

    kind = wire.BoardKind.COUNTER
    features = wire.Features.COUNTS

    def power_on(self) -> None:
        # Its counters live in RAM.
        self.world.counter_board.zero_counts()

    def _counts(self) -> tuple[int, int]:
        return self.world.counter_board.read_counts()

    def sample(self) -> wire.Message:
        pan, tilt = self._counts()
        return wire.CountsSample(pan, tilt, self.status(), self.board_us)

    def handle(self, message: wire.Message) -> wire.Message:
        match message:
            case wire.ReadCounts():
                pan, tilt = self._counts()
                return wire.Counts(pan, tilt, self.status(), self.board_us)
            case wire.ZeroCounts():
                self.world.counter_board.zero_counts()
                return self.ack()
            case _:
                raise _refusal(wire.ErrorCode.WRONG_BOARD)


def garbage(rng: random.Random, n: int) -> bytes:
    """``n`` random bytes, as line noise."""
    return bytes(rng.getrandbits(8) for _ in range(n))
