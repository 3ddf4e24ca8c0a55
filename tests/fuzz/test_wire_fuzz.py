"""Fuzzing the serial protocol: mutated valid frames and CRC-valid junk decode to a message or a
``DecodeError``, nothing else; and an armed pulse board fed malformed frames moves nothing.

(Random bytes into the decoder and the reader are in ``tests/hardware/test_wire.py``.)
"""

from __future__ import annotations

from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from harvestd.config import HarvestdConfig
from harvestd.drivers import wire
from harvestd.drivers.sim.carriage import HOLD
from harvestd.drivers.sim.firmware import PulseBoardFirmware
from harvestd.drivers.sim.world import World
from tests.fuzz.mutations import EDITS, apply_edits
from tests.hardware.strategies import MESSAGES, SEQS

FUZZ = settings(max_examples=300, deadline=None)

# Requests that would move something if they got through, with values that would.
MOTION = st.sampled_from(
    [
        wire.SetRates(20000, -15000),
        wire.MoveTo(40000, -30000, 20000),
        wire.ValveSetpoint(9000),
        wire.ValveVolts(9500),
        wire.SetVacuum(1),
        wire.Enable(0b11),
    ]
)


@st.composite
def mutated(draw: st.DrawFn, messages: st.SearchStrategy[wire.Message] = MESSAGES) -> bytes:
    """A valid frame (without its delimiter) after a few random edits."""
    return apply_edits(wire.encode(draw(messages), draw(SEQS))[:-1], draw(EDITS))


def _decode(frame: bytes) -> wire.Packet | wire.DecodeError:
    try:
        return wire.decode_frame(frame)
    except wire.DecodeError as exc:
        return exc


@FUZZ
@given(mutated())
def test_a_mutated_frame_decodes_only_if_it_is_a_valid_frame(frame: bytes) -> None:
    result = _decode(frame)
    if isinstance(result, wire.DecodeError):
        assert result.frame == frame or len(frame) > wire.MAX_ENCODED
        return
    # The edits happened to make another valid frame: it is one, byte for byte.
    assert wire.encode(result.message, result.seq) == frame + b"\x00"


@FUZZ
@given(MESSAGES, SEQS, st.data())
def test_every_single_bit_error_in_a_payload_is_a_crc_error(
    message: wire.Message, seq: int, data: st.DataObject
) -> None:
    payload = bytearray(wire.cobs_decode(wire.encode(message, seq)[:-1]))
    bit = data.draw(st.integers(0, len(payload) * 8 - 1))
    payload[bit // 8] ^= 1 << (bit % 8)
    result = _decode(wire.cobs_encode(bytes(payload)))
    assert isinstance(result, wire.CrcError), f"a flipped bit {bit} of {message.NAME} passed"


@FUZZ
@given(st.integers(0, 255), SEQS, st.binary(max_size=wire.MAX_PAYLOAD + 8))
def test_crc_valid_junk_is_a_message_or_a_typed_error(
    type_byte: int, seq: int, body: bytes
) -> None:
    payload = bytes((type_byte, seq)) + body
    payload += wire.crc16(payload).to_bytes(2, "big")
    frame = wire.cobs_encode(payload)
    result = _decode(frame)
    if isinstance(result, wire.UnknownType):
        assert type_byte not in wire.MESSAGES
    elif isinstance(result, wire.BadBody):
        assert len(body) != wire.body_size(wire.MESSAGES[type_byte])
    elif isinstance(result, wire.DecodeError):
        assert isinstance(result, wire.FramingError)
        assert len(frame) > wire.MAX_ENCODED
    else:
        assert result.seq == seq
        assert type(result.message) is wire.MESSAGES[type_byte]
        assert wire.encode(result.message, seq) == frame + b"\x00"


@FUZZ
@given(st.lists(mutated() | st.binary(max_size=40), max_size=6), MESSAGES, SEQS)
def test_the_reader_resynchronises_after_junk(
    junk: list[bytes], message: wire.Message, seq: int
) -> None:
    reader = wire.FrameReader()
    for chunk in junk:
        for item in reader.feed(chunk + b"\x00"):
            assert isinstance(item, wire.Packet | wire.DecodeError)
    # Whatever came before, the next delimited frame is read as sent.
    assert reader.feed(b"\x00" + wire.encode(message, seq)) == [wire.Packet(seq, message)]


def _armed_pulse_board() -> tuple[World, PulseBoardFirmware]:
    """A pulse board after the host's handshake: identified, configured, both axes enabled."""
    config = HarvestdConfig()
    world = World(config, start_s=0.0)
    board = PulseBoardFirmware(world, config)
    for seq, message in enumerate(
        (wire.Hello(), wire.Configure(1000, 0, 5000), wire.Enable(0b11)), start=1
    ):
        reply = board.receive(wire.encode(message, seq))
        assert wire.decode_frame(reply[:-1]).message.NAME == "ACK" or seq == 1
    return world, board


def _malformed(frame: bytes) -> bool:
    return isinstance(_decode(frame), wire.DecodeError)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(st.lists(mutated(MOTION) | st.binary(min_size=1, max_size=40), min_size=1, max_size=8))
def test_an_armed_pulse_board_fed_malformed_frames_moves_nothing(frames: list[bytes]) -> None:
    chunks = [f for chunk in frames for f in chunk.split(b"\x00") if f]
    assume(chunks and all(_malformed(f) for f in chunks))
    world, board = _armed_pulse_board()
    ok_before = board.frames_ok
    errors_before = board.crc_errors + board.framing_errors
    t = 0.0
    for chunk in chunks:
        t += 0.005
        world.advance_to(t)
        board.receive(b"\x00" + chunk + b"\x00")
    world.advance_to(t + 0.05)  # within the board's 1 s watchdog: only the frames could act
    assert board.frames_ok == ok_before
    assert board.crc_errors + board.framing_errors == errors_before + len(chunks)
    assert (world.pan.pulse_hz, world.tilt.pulse_hz) == (0.0, 0.0)
    assert world.carriage.mode == HOLD
    assert not world.vacuum.on
    assert all(s.pan_pulse_hz == 0.0 and s.tilt_pulse_hz == 0.0 for s in world.trace)


def test_the_same_motion_frames_intact_do_move_the_board() -> None:
    # The control for the test above: the board is really armed and these frames really act.
    world, board = _armed_pulse_board()
    for seq, message in enumerate((wire.SetRates(20000, -15000), wire.SetVacuum(1)), start=10):
        board.receive(wire.encode(message, seq))
    world.advance_to(0.05)
    assert world.pan.pulse_hz > 0.0
    assert world.tilt.pulse_hz < 0.0
    assert world.vacuum.on
