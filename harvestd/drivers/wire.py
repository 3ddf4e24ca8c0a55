"""The wire protocol to the pulse and counter boards, as pure functions (``docs/protocol.md``).

A frame on the wire is ``COBS(type, seq, body, crc16) 0x00``: COBS removes every zero byte, so
the 0x00 delimiter always marks a frame boundary and a receiver resynchronises at the next one
after any garbage. The CRC is CRC-16/CCITT-FALSE over type, seq and body, sent big-endian. Bodies
are fixed-layout little-endian structs, one per message type.

Nothing here does I/O. ``decode_frame`` raises only ``DecodeError``; ``FrameReader.feed`` never
raises and returns the errors as values.
"""

from __future__ import annotations

import struct
from dataclasses import astuple, dataclass, field
from enum import IntEnum, IntFlag
from typing import ClassVar

PROTOCOL_VERSION = 1
DELIMITER = 0x00
MAX_PAYLOAD = 64  # type + seq + body + crc; the Uno's receive buffer holds one such frame
MAX_ENCODED = MAX_PAYLOAD + MAX_PAYLOAD // 254 + 1


# ---------------------------------------------------------------- integrity and framing


def _crc_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return tuple(table)


_CRC_TABLE = _crc_table()


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, no final xor.
    ``crc16(b"123456789") == 0x29B1``."""
    crc = 0xFFFF
    for byte in data:
        crc = ((crc << 8) & 0xFFFF) ^ _CRC_TABLE[((crc >> 8) ^ byte) & 0xFF]
    return crc


def cobs_encode(data: bytes) -> bytes:
    """Consistent Overhead Byte Stuffing: the result holds no zero byte."""
    out = bytearray()
    block = bytearray()
    for byte in data:
        if byte == 0:
            out.append(len(block) + 1)
            out += block
            block.clear()
        else:
            block.append(byte)
            if len(block) == 254:
                out.append(255)
                out += block
                block.clear()
    out.append(len(block) + 1)
    out += block
    return bytes(out)


def cobs_decode(data: bytes) -> bytes:
    """Inverse of ``cobs_encode``; ``FramingError`` on a zero byte or a code past the end."""
    out = bytearray()
    index = 0
    while index < len(data):
        code = data[index]
        if code == 0:
            raise FramingError("zero byte inside a COBS frame")
        end = index + code
        if end > len(data):
            raise FramingError(f"COBS code {code} runs past the frame end")
        block = data[index + 1 : end]
        if 0 in block:
            raise FramingError("zero byte inside a COBS frame")
        out += block
        index = end
        if code != 255 and index < len(data):
            out.append(0)
    return bytes(out)


# ---------------------------------------------------------------- errors


class DecodeError(Exception):
    """A frame that is not a valid message. ``frame`` is the raw bytes between delimiters."""

    def __init__(self, message: str, frame: bytes = b"") -> None:
        super().__init__(message)
        self.frame = frame


class FramingError(DecodeError):
    """Bad COBS, or a frame too long or too short."""


class CrcError(DecodeError):
    """The CRC does not match: the frame was corrupted on the line."""


class UnknownType(DecodeError):
    """A type byte no message has."""


class BadBody(DecodeError):
    """The body's length or a field's value does not fit the message type."""


class EncodeError(ValueError):
    """A message field does not fit its wire type (the host's own mistake, never the line's)."""


# ---------------------------------------------------------------- enumerations


class BoardKind(IntEnum):
    """What a HELLO reply says the board is."""

    PULSE = 1  # Arduino Uno: step pulses, enables, valve, vacuum, analog inputs
    COUNTER = 2  # Teensy: counts the step pulses


class Status(IntFlag):
    """The status word every ACK, ANALOG and COUNTS carries (u16)."""

    ARMED = 1 << 0  # CONFIGURE accepted; the watchdog runs
    WATCHDOG_TRIPPED = 1 << 1  # went safe for want of commands; CONFIGURE re-arms
    STREAMING = 1 << 2
    PAN_ENABLED = 1 << 3
    TILT_ENABLED = 1 << 4
    PAN_FAULT = 1 << 5  # the servo's HLFB line reports a fault
    TILT_FAULT = 1 << 6
    MOVING = 1 << 7  # a MOVE_TO is running
    VACUUM_ON = 1 << 8
    ESTOP = 1 << 9  # the e-stop input is open


class Features(IntFlag):
    """What the firmware build drives, from HELLO_REPLY."""

    STEP_PULSES = 1 << 0
    VALVE = 1 << 1
    TRANSDUCER = 1 << 2
    PRESSURE = 1 << 3
    VACUUM = 1 << 4
    COUNTS = 1 << 5


class ErrorCode(IntEnum):
    """Why a board refused a request (ERROR reply)."""

    UNKNOWN_TYPE = 1
    BAD_LENGTH = 2
    OUT_OF_RANGE = 3
    NOT_CONFIGURED = 4
    WATCHDOG_TRIPPED = 5
    SERVO_FAULT = 6
    NOT_FITTED = 7
    WRONG_BOARD = 8
    BUSY = 9


# ---------------------------------------------------------------- messages


@dataclass(frozen=True, slots=True)
class Message:
    """Base of every message: ``TYPE`` is the type byte, ``FORMAT`` the body's struct layout."""

    TYPE: ClassVar[int]
    FORMAT: ClassVar[str] = ""
    NAME: ClassVar[str]


# Requests, host -> board (0x01-0x7F).


@dataclass(frozen=True, slots=True)
class Hello(Message):
    """Who are you? Answered by HELLO_REPLY, in any state."""

    TYPE = 0x01
    FORMAT = "<B"
    NAME = "HELLO"
    protocol_version: int = PROTOCOL_VERSION


@dataclass(frozen=True, slots=True)
class Configure(Message):
    """Arm the watchdog; set the vacuum's safe state and the valve's null command."""

    TYPE = 0x02
    FORMAT = "<HBh"
    NAME = "CONFIGURE"
    watchdog_ms: int
    vacuum_safe_on: int  # 0 or 1
    valve_null_mv: int


@dataclass(frozen=True, slots=True)
class Ping(Message):
    """Heartbeat: feeds the watchdog, answered by ACK."""

    TYPE = 0x03
    NAME = "PING"


@dataclass(frozen=True, slots=True)
class Stream(Message):
    """Push readings every ``period_us`` (pulse board: ANALOG, counter: COUNTS); 0 stops."""

    TYPE = 0x04
    FORMAT = "<I"
    NAME = "STREAM"
    period_us: int


@dataclass(frozen=True, slots=True)
class GetStats(Message):
    TYPE = 0x05
    NAME = "GET_STATS"


@dataclass(frozen=True, slots=True)
class Enable(Message):
    """Servo enable lines: bit 0 pan, bit 1 tilt."""

    TYPE = 0x10
    FORMAT = "<B"
    NAME = "ENABLE"
    mask: int


@dataclass(frozen=True, slots=True)
class SetRates(Message):
    """Step rates, steps/s; the sign is the direction line. Cancels a MOVE_TO."""

    TYPE = 0x11
    FORMAT = "<ii"
    NAME = "SET_RATES"
    pan_sps: int
    tilt_sps: int


@dataclass(frozen=True, slots=True)
class MoveTo(Message):
    """Position mode: step to these counts (the board's own position) at up to ``max_sps``."""

    TYPE = 0x12
    FORMAT = "<iiI"
    NAME = "MOVE_TO"
    pan_counts: int
    tilt_counts: int
    max_sps: int


@dataclass(frozen=True, slots=True)
class SetPosition(Message):
    """Make the board's own step position these counts (aligns it with the counter board)."""

    TYPE = 0x13
    FORMAT = "<ii"
    NAME = "SET_POSITION"
    pan_counts: int
    tilt_counts: int


@dataclass(frozen=True, slots=True)
class ValveSetpoint(Message):
    """S2 set-point mode: the carriage goes where the BTL6 reads ``transducer_mv``."""

    TYPE = 0x20
    FORMAT = "<H"
    NAME = "VALVE_SETPOINT"
    transducer_mv: int


@dataclass(frozen=True, slots=True)
class ValveVolts(Message):
    """Host-PI mode: the raw valve command, millivolts."""

    TYPE = 0x21
    FORMAT = "<h"
    NAME = "VALVE_VOLTS"
    command_mv: int


@dataclass(frozen=True, slots=True)
class ValveHold(Message):
    """Stop the carriage where it is. Allowed in every state."""

    TYPE = 0x22
    NAME = "VALVE_HOLD"


@dataclass(frozen=True, slots=True)
class SetVacuum(Message):
    TYPE = 0x23
    FORMAT = "<B"
    NAME = "VACUUM"
    on: int  # 0 or 1


@dataclass(frozen=True, slots=True)
class ReadAnalog(Message):
    TYPE = 0x24
    NAME = "READ_ANALOG"


@dataclass(frozen=True, slots=True)
class ReadCounts(Message):
    TYPE = 0x30
    NAME = "READ_COUNTS"


@dataclass(frozen=True, slots=True)
class ZeroCounts(Message):
    TYPE = 0x31
    NAME = "ZERO_COUNTS"


# Replies, board -> host (0x80-0xBF), carrying the request's seq.


@dataclass(frozen=True, slots=True)
class HelloReply(Message):
    TYPE = 0x81
    FORMAT = "<BBBBBBI"
    NAME = "HELLO_REPLY"
    kind: int  # BoardKind; kept as int so a foreign board is reported, not a decode error
    protocol_version: int
    firmware_major: int
    firmware_minor: int
    firmware_patch: int
    features: int  # Features
    max_step_rate_sps: int

    @property
    def firmware(self) -> str:
        return f"{self.firmware_major}.{self.firmware_minor}.{self.firmware_patch}"


@dataclass(frozen=True, slots=True)
class Ack(Message):
    TYPE = 0x82
    FORMAT = "<H"
    NAME = "ACK"
    status: int  # Status


@dataclass(frozen=True, slots=True)
class ErrorReply(Message):
    TYPE = 0x83
    FORMAT = "<BBH"
    NAME = "ERROR"
    code: int  # ErrorCode
    request_type: int
    status: int


@dataclass(frozen=True, slots=True)
class Stats(Message):
    """The board's own counters since boot (saturating at 65535)."""

    TYPE = 0x84
    FORMAT = "<HHHHH"
    NAME = "STATS"
    frames_ok: int
    crc_errors: int
    framing_errors: int
    watchdog_trips: int
    boots: int


@dataclass(frozen=True, slots=True)
class Analog(Message):
    """Pulse board inputs: BTL6 and pressure sensor, millivolts at the pins; board clock, us."""

    TYPE = 0x85
    FORMAT = "<HHHI"
    NAME = "ANALOG"
    transducer_mv: int
    pressure_mv: int
    status: int
    board_us: int


@dataclass(frozen=True, slots=True)
class Counts(Message):
    """Step pulses counted per axis since ZERO_COUNTS; board clock, us."""

    TYPE = 0x86
    FORMAT = "<iiHI"
    NAME = "COUNTS"
    pan_counts: int
    tilt_counts: int
    status: int
    board_us: int


# Unsolicited, board -> host (0xC0-0xFF); seq is the board's own running counter.


@dataclass(frozen=True, slots=True)
class Ready(Message):
    """Sent once at boot (after a reset-on-open): the board now listens."""

    TYPE = 0xC0
    FORMAT = "<BB"
    NAME = "READY"
    kind: int
    protocol_version: int


@dataclass(frozen=True, slots=True)
class AnalogSample(Analog):
    TYPE = 0xC1
    NAME = "ANALOG_STREAM"


@dataclass(frozen=True, slots=True)
class CountsSample(Counts):
    TYPE = 0xC2
    NAME = "COUNTS_STREAM"


MESSAGES: dict[int, type[Message]] = {
    cls.TYPE: cls
    for cls in (
        Hello,
        Configure,
        Ping,
        Stream,
        GetStats,
        Enable,
        SetRates,
        MoveTo,
        SetPosition,
        ValveSetpoint,
        ValveVolts,
        ValveHold,
        SetVacuum,
        ReadAnalog,
        ReadCounts,
        ZeroCounts,
        HelloReply,
        Ack,
        ErrorReply,
        Stats,
        Analog,
        Counts,
        Ready,
        AnalogSample,
        CountsSample,
    )
}


def is_request(type_byte: int) -> bool:
    return type_byte < 0x80


def is_reply(type_byte: int) -> bool:
    return 0x80 <= type_byte < 0xC0


def is_unsolicited(type_byte: int) -> bool:
    return type_byte >= 0xC0


# ---------------------------------------------------------------- frames


@dataclass(frozen=True, slots=True)
class Packet:
    """A decoded frame: the request id (0-255) and the message; ``frame`` is the bytes it was
    decoded from (between the delimiters, b"" when built by hand), kept for fault logs and not
    part of equality."""

    seq: int
    message: Message
    frame: bytes = field(default=b"", compare=False, repr=False)


def encode(message: Message, seq: int) -> bytes:
    """The wire bytes of one frame, delimiter included."""
    if not 0 <= seq <= 255:
        raise EncodeError(f"seq {seq} is not a byte")
    try:
        body = struct.pack(message.FORMAT, *astuple(message)) if message.FORMAT else b""
    except struct.error as exc:
        raise EncodeError(f"{message.NAME}: {exc}") from None
    payload = bytes((message.TYPE, seq)) + body
    payload += crc16(payload).to_bytes(2, "big")
    return cobs_encode(payload) + b"\x00"


def body_size(cls: type[Message]) -> int:
    return struct.calcsize(cls.FORMAT) if cls.FORMAT else 0


def wire_size(cls: type[Message]) -> int:
    """Bytes one frame of ``cls`` takes on the line (no leading delimiter)."""
    payload = 4 + body_size(cls)
    return payload + payload // 254 + 2


def decode_frame(frame: bytes) -> Packet:
    """One frame (the bytes between delimiters, without them). Raises only ``DecodeError``."""
    if len(frame) > MAX_ENCODED:
        raise FramingError(f"frame of {len(frame)} bytes is longer than {MAX_ENCODED}", frame)
    try:
        payload = cobs_decode(frame)
    except FramingError as exc:
        raise FramingError(str(exc), frame) from None
    if len(payload) < 4:
        raise FramingError(f"frame of {len(payload)} bytes is shorter than 4", frame)
    if crc16(payload[:-2]) != int.from_bytes(payload[-2:], "big"):
        raise CrcError("CRC mismatch", frame)
    type_byte, seq = payload[0], payload[1]
    cls = MESSAGES.get(type_byte)
    if cls is None:
        raise UnknownType(f"unknown message type 0x{type_byte:02x}", frame)
    body = payload[2:-2]
    if len(body) != body_size(cls):
        raise BadBody(f"{cls.NAME}: body of {len(body)} bytes, expected {body_size(cls)}", frame)
    values = struct.unpack(cls.FORMAT, body) if cls.FORMAT else ()
    return Packet(seq, cls(*values), frame)


class FrameReader:
    """Splits a byte stream at the delimiters and decodes each frame.

    A frame longer than ``MAX_ENCODED`` is dropped as soon as it overflows (its bytes are
    counted as garbage) and reading resumes at the next delimiter. Empty frames are ignored,
    so a sender may put a delimiter before a frame to flush a partial one.
    """

    def __init__(self) -> None:
        self._buffer = bytearray()
        self._overflowed = False
        self.garbage_bytes = 0

    def feed(self, data: bytes) -> list[Packet | DecodeError]:
        """Everything ``data`` completes, in order. Never raises."""
        out: list[Packet | DecodeError] = []
        start = 0
        while True:
            end = data.find(DELIMITER, start)
            chunk = data[start:] if end < 0 else data[start:end]
            if not self._overflowed:
                self._buffer += chunk
                if len(self._buffer) > MAX_ENCODED:
                    self.garbage_bytes += len(self._buffer)
                    out.append(FramingError("frame overflow", bytes(self._buffer[:16])))
                    self._buffer.clear()
                    self._overflowed = True
            else:
                self.garbage_bytes += len(chunk)
            if end < 0:
                return out
            if self._buffer and not self._overflowed:
                try:
                    out.append(decode_frame(bytes(self._buffer)))
                except DecodeError as exc:
                    self.garbage_bytes += len(self._buffer) + 1
                    out.append(exc)
            self._buffer.clear()
            self._overflowed = False
            start = end + 1
