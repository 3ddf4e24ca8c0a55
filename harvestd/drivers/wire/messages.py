"""The protocol's messages: one fixed-layout little-endian body per type, and the enumerations
their fields use (``docs/protocol.md``)."""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum, IntFlag
from typing import ClassVar

PROTOCOL_VERSION = 1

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
