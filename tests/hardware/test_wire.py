"""The codec: round trips of every message, the CRC's test vector, resync after garbage, and no
exception but ``DecodeError`` on any input bytes."""

from __future__ import annotations

import struct

import pytest
from hypothesis import given
from hypothesis import strategies as st

from harvestd.drivers import wire
from tests.hardware.strategies import MESSAGES, SEQS


def test_crc16_is_ccitt_false() -> None:
    assert wire.crc16(b"123456789") == 0x29B1
    assert wire.crc16(b"") == 0xFFFF


def test_documented_example_frame() -> None:
    assert wire.encode(wire.SetRates(1000, -5), 7).hex(" ") == (
        "05 11 07 e8 03 01 07 fb ff ff ff 4e 1e 00"
    )


def test_type_ranges_separate_requests_replies_and_unsolicited() -> None:
    for type_byte, cls in wire.MESSAGES.items():
        assert type_byte == cls.TYPE
        kinds = [wire.is_request(type_byte), wire.is_reply(type_byte)]
        kinds.append(wire.is_unsolicited(type_byte))
        assert sum(kinds) == 1, cls.NAME
        assert wire.wire_size(cls) == wire.body_size(cls) + 6
        assert 4 + wire.body_size(cls) <= wire.MAX_PAYLOAD


@given(st.binary(max_size=600))
def test_cobs_round_trip_has_no_zero(data: bytes) -> None:
    encoded = wire.cobs_encode(data)
    assert 0 not in encoded
    assert wire.cobs_decode(encoded) == data


@given(MESSAGES, SEQS)
def test_every_message_round_trips(message: wire.Message, seq: int) -> None:
    frame = wire.encode(message, seq)
    assert frame.endswith(b"\x00")
    assert frame.count(0) == 1
    assert len(frame) == wire.wire_size(type(message))
    assert wire.decode_frame(frame[:-1]) == wire.Packet(seq, message)


@given(st.lists(st.tuples(MESSAGES, SEQS), max_size=8), st.integers(1, 7))
def test_reader_splits_a_stream_fed_in_pieces(
    items: list[tuple[wire.Message, int]], piece: int
) -> None:
    stream = b"".join(wire.encode(m, s) for m, s in items)
    reader = wire.FrameReader()
    out: list[wire.Packet | wire.DecodeError] = []
    for i in range(0, len(stream), piece):
        out += reader.feed(stream[i : i + piece])
    assert out == [wire.Packet(s, m) for m, s in items]


@given(st.binary(max_size=300))
def test_decode_frame_raises_only_decode_errors(data: bytes) -> None:
    try:
        packet = wire.decode_frame(data)
    except wire.DecodeError:
        return
    # What decodes must re-encode to the very same bytes.
    assert wire.encode(packet.message, packet.seq) == data + b"\x00"


@given(st.lists(st.binary(max_size=120), max_size=10))
def test_reader_never_raises_on_any_bytes(chunks: list[bytes]) -> None:
    reader = wire.FrameReader()
    for chunk in chunks:
        for item in reader.feed(chunk):
            assert isinstance(item, wire.Packet | wire.DecodeError)


@given(st.binary(max_size=400), st.lists(st.tuples(MESSAGES, SEQS), min_size=1, max_size=5))
def test_resync_after_garbage(garbage: bytes, items: list[tuple[wire.Message, int]]) -> None:
    """Garbage then a delimiter: every frame after it decodes. Garbage glued to the first frame
    (no delimiter in between) costs at most that frame."""
    frames = [wire.encode(m, s) for m, s in items]
    expected = [wire.Packet(s, m) for m, s in items]

    reader = wire.FrameReader()
    out = reader.feed(garbage + b"\x00" + b"".join(frames))
    assert [p for p in out if isinstance(p, wire.Packet)][-len(items) :] == expected

    glued = wire.FrameReader().feed(garbage + b"".join(frames))
    packets = [p for p in glued if isinstance(p, wire.Packet)]
    tail = expected[1:]
    assert packets[len(packets) - len(tail) :] == tail


def test_bad_crc_is_a_crc_error_and_the_next_frame_survives() -> None:
    good = wire.encode(wire.Ack(int(wire.Status.ARMED)), 9)
    payload = bytearray(wire.cobs_decode(wire.encode(wire.SetRates(10, 20), 3)[:-1]))
    payload[3] ^= 0x10  # a body byte changed on the line; the CRC is the original one
    bad = wire.cobs_encode(bytes(payload)) + b"\x00"
    out = wire.FrameReader().feed(bad + good)
    assert isinstance(out[0], wire.CrcError)
    assert out[1] == wire.Packet(9, wire.Ack(int(wire.Status.ARMED)))


def test_overlong_frame_is_dropped_and_reading_resumes() -> None:
    reader = wire.FrameReader()
    out = reader.feed(b"\x01" * (wire.MAX_ENCODED + 40))
    out += reader.feed(b"\x02" * 10 + b"\x00" + wire.encode(wire.Ping(), 4))
    assert isinstance(out[0], wire.FramingError)
    assert out[-1] == wire.Packet(4, wire.Ping())
    assert reader.garbage_bytes == wire.MAX_ENCODED + 40 + 10


def _framed(payload: bytes) -> bytes:
    """``payload`` with a good CRC, COBS-encoded (no delimiter)."""
    return wire.cobs_encode(payload + wire.crc16(payload).to_bytes(2, "big"))


@pytest.mark.parametrize(
    ("frame", "error"),
    [
        (b"", wire.FramingError),
        (b"\x03\x01", wire.FramingError),  # COBS code past the end
        (b"\x02\x05", wire.FramingError),  # shorter than a header and a CRC
        (_framed(b"\x7e\x01"), wire.UnknownType),
        (_framed(b"\x11\x01\x00"), wire.BadBody),  # SET_RATES with a 1-byte body
    ],
)
def test_typed_decode_errors(frame: bytes, error: type[wire.DecodeError]) -> None:
    with pytest.raises(error):
        wire.decode_frame(frame)


def test_encode_refuses_values_that_do_not_fit() -> None:
    with pytest.raises(wire.EncodeError, match="SET_RATES"):
        wire.encode(wire.SetRates(2**31, 0), 1)
    with pytest.raises(wire.EncodeError, match="seq"):
        wire.encode(wire.Ping(), 256)
    assert struct.calcsize(wire.SetRates.FORMAT) == 8
