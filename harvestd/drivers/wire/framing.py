"""Frames on the wire: ``COBS(type, seq, body, crc16) 0x00``, encoded and decoded; nothing here
does I/O."""

from __future__ import annotations

import struct
from dataclasses import astuple, dataclass, field

from harvestd.drivers.wire.messages import MESSAGES, Message
from harvestd.errors import BadBody, CrcError, DecodeError, EncodeError, FramingError, UnknownType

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
