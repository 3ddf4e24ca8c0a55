"""The serial link against an emulated board over a pseudo-tty (wall clock, a second or so)."""

from __future__ import annotations

import asyncio
from contextlib import AsyncExitStack

import pytest
import structlog
from hypothesis import given, settings
from hypothesis import strategies as st

from harvestd.drivers import wire
from harvestd.drivers.serial.backend import make_links, open_links
from harvestd.drivers.serial.link import SerialLink
from harvestd.drivers.sim.emulated import open_emulated_boards
from harvestd.drivers.sim.firmware import CounterBoardFirmware, PulseBoardFirmware
from harvestd.drivers.sim.world import World
from harvestd.errors import BoardRefused, DeviceTimeout, LinkLost, WrongDevice
from tests.hardware.emulated_rig import (
    arm_and_move,
    emulated_config,
    pulse_link_rig,
    pulses_stopped_since,
    wait_for,
)
from tests.hardware.strategies import MESSAGES, SEQS
from tests.logcheck import crashes

# Paced by the wall clock: run after the others, among themselves (`make pytest`).
pytestmark = pytest.mark.wallclock


async def test_handshake_identifies_and_arms_the_board() -> None:
    async with pulse_link_rig(emulated_config()) as rig:
        hello = rig.link.hello
        assert hello is not None
        assert hello.kind == wire.BoardKind.PULSE
        assert hello.protocol_version == wire.PROTOCOL_VERSION
        assert rig.board.host_opens == 1
        # The port is opened exclusively: a second host cannot take it.
        intruder = emulated_config()
        second = make_links(intruder, pulse_path=str(rig.board.path)).pulse
        with pytest.raises(LinkLost, match="cannot open"):
            await second.open()
        ack = await rig.link.request(wire.Ping(), wire.Ack)
        assert ack.status & wire.Status.ARMED
        assert rig.board.firmware.watchdog_ms == 100


async def test_a_bad_crc_is_counted_and_survived() -> None:
    async with pulse_link_rig(emulated_config()) as rig:
        rig.board.corrupt_replies(1)
        ack = await rig.link.request(wire.Ping(), wire.Ack)
        assert ack.status & wire.Status.ARMED
        assert rig.link.stats.crc_errors + rig.link.stats.framing_errors == 1
        assert rig.link.stats.retries == 1
        assert rig.link.up


async def test_resync_after_random_garbage_on_the_line() -> None:
    async with pulse_link_rig(emulated_config()) as rig:
        for n in (1, 7, 64, 300):
            rig.board.send_garbage(n)
            await arm_and_move(rig.link, 100 * n, -n)
            assert rig.board.firmware.rates == (100 * n, -n)
        assert rig.link.stats.garbage_bytes > 0
        assert rig.link.up


async def test_a_lost_reply_is_retried_and_the_command_runs_once() -> None:
    async with pulse_link_rig(emulated_config()) as rig:
        await rig.link.request(wire.Enable(0b11), wire.Ack)
        before = rig.board.firmware.frames_ok
        rig.board.drop_replies(1)
        await rig.link.request(wire.SetRates(1234, 0), wire.Ack)
        assert rig.link.stats.timeouts == 1
        assert rig.link.stats.retries == 1
        # Two frames reached the board (the original and the retry); it ran the command once
        # and answered the retry from its cache.
        assert rig.board.firmware.frames_ok - before == 2
        assert rig.world.pan.commanded_hz == 1234


async def test_a_slow_reply_within_the_timeout_is_no_retry() -> None:
    async with pulse_link_rig(emulated_config()) as rig:
        rig.board.delay_replies(0.015)
        await rig.link.request(wire.Ping(), wire.Ack)
        assert rig.link.stats.retries == 0


async def test_silence_through_every_retry_is_link_lost_and_logged() -> None:
    config = emulated_config("drivers: {link: {retries: 1}}")
    async with pulse_link_rig(config) as rig:
        rig.board.delay_replies(1.0)
        with structlog.testing.capture_logs() as logs, pytest.raises(LinkLost, match="after 2"):
            await rig.link.request(wire.Ping(), wire.Ack)
        assert not rig.link.up
        lost = [entry for entry in logs if entry["event"] == "serial.lost"]
        assert lost, logs
        assert any(frame["what"] == "PING" for frame in lost[0]["frames"])
        with pytest.raises(LinkLost):  # fails at once while down
            await rig.link.request(wire.Ping(), wire.Ack)
        rig.board.delay_replies(0.0)
        await rig.link.wait_up(3.0)
        assert rig.link.stats.connects == 2


async def test_wrong_board_is_refused_and_never_driven() -> None:
    async with pulse_link_rig(emulated_config(), open_link=False) as rig:
        rig.board.answer_as(wire.BoardKind.COUNTER)
        with pytest.raises(WrongDevice, match="answers as the counter board"):
            await rig.link.open()
        firmware = rig.board.firmware
        assert set(firmware.requests) == {"HELLO"}
        assert firmware.state.value == "identified"  # never configured, never armed
        assert rig.link.state == "closed"
        assert not rig.board.host_open


async def test_a_silent_port_is_a_device_timeout() -> None:
    config = emulated_config("drivers: {link: {handshake_timeout_s: 0.2}}")
    async with pulse_link_rig(config, open_link=False) as rig:
        rig.board.delay_replies(5.0)
        with pytest.raises(DeviceTimeout, match="no answer to HELLO"):
            await rig.link.open()


async def test_board_watchdog_stops_the_pulses_once_the_host_falls_silent() -> None:
    config = emulated_config()
    async with pulse_link_rig(config) as rig:
        await arm_and_move(rig.link, 8000, -6000)
        await asyncio.sleep(0.05)
        assert rig.world.pan.pulse_hz != 0
        assert rig.world.tilt.pulse_hz != 0
        # The host stops sending anything (its heartbeat too) but leaves the port open.
        for task in rig.link._tasks:
            task.cancel()
        last_frame = rig.board.firmware.last_frame_s
        assert last_frame is not None
        await asyncio.sleep(0.2)
        watchdog_s = config.drivers.link.watchdog_ms / 1000.0
        stopped = pulses_stopped_since(rig.world, last_frame)
        assert watchdog_s - 0.002 <= stopped <= watchdog_s + config.sim.substep_s + 1e-9
        assert rig.world.pulse_board.watchdog_trips >= 1
        assert rig.board.firmware.state.value == "tripped"


async def test_a_tripped_board_refuses_motion_and_the_link_rearms_it() -> None:
    async with pulse_link_rig(emulated_config()) as rig:
        rig.board.firmware._trip()
        with pytest.raises(BoardRefused, match="WATCHDOG_TRIPPED"):
            await rig.link.request(wire.SetRates(10, 10), wire.Ack)
        await rig.link.wait_up(1.0)
        assert rig.link.stats.watchdog_trips == 1
        await rig.link.request(wire.SetRates(10, 10), wire.Ack)
        assert rig.board.firmware.state.value == "armed"


def _stop_heartbeat(link: SerialLink) -> None:
    """The host stops feeding the board (its supervisor still runs, to re-arm it)."""
    for task in link._tasks:
        if task.get_name().endswith(":heartbeat"):
            task.cancel()


async def test_a_crashed_heartbeat_is_logged_as_it_happens_and_once() -> None:
    """A bug in the link's PING (an error no driver raises) ends its heartbeat: the log says so
    the moment it ends (the board's watchdog will trip, and this is why), not only when the
    link is closed, and not again then."""
    with structlog.testing.capture_logs() as logs:
        async with pulse_link_rig(emulated_config()) as rig:

            async def ping() -> None:
                raise ZeroDivisionError("ping")

            rig.link._keepalive._ping = ping  # type: ignore[method-assign]
            await wait_for(lambda: bool(crashes(logs)), 1.0, "the crash logged")
            at_once = list(logs)
    assert crashes(at_once) == [("serial:pulse board:heartbeat", "ZeroDivisionError: ping")]
    assert crashes(logs) == crashes(at_once)


async def test_a_watchdog_trip_mid_motion_is_not_resumed_by_the_rearm() -> None:
    async with pulse_link_rig(emulated_config()) as rig:
        world, firmware = rig.world, rig.board.firmware
        rig.link.on_restore(lambda: [wire.Enable(0b11)])  # the enables, and nothing else
        await arm_and_move(rig.link, 1000, -800)
        await wait_for(lambda: world.pan.generated > 0, 1.0, "the pulses")
        _stop_heartbeat(rig.link)
        await wait_for(lambda: firmware.state.value == "tripped", 1.0, "the watchdog")
        stopped_at = (world.pan.generated, world.tilt.generated)
        # The next frame sees the trip; the link re-arms the board on the same port and sends
        # the enables again, but no motion command.
        await rig.link.request(wire.Ping(), wire.Ack)
        await rig.link.wait_up(2.0)
        assert rig.board.host_opens == 1
        assert firmware.state.value == "armed"
        assert firmware.enabled == 0b11
        for _ in range(5):  # fed by hand now: stay armed, and give pulses time to show
            await rig.link.request(wire.Ping(), wire.Ack)
            await asyncio.sleep(0.02)
        assert firmware.state.value == "armed"
        assert world.pan.pulse_hz == world.tilt.pulse_hz == 0.0
        assert (world.pan.generated, world.tilt.generated) == stopped_at


def test_a_frame_after_the_watchdog_expired_finds_the_board_tripped() -> None:
    # No tick between the deadline and the frame: the board still went safe at the deadline
    # and an ENABLE does not bring back the rates it had.
    config = emulated_config()
    world = World(config)
    firmware = PulseBoardFirmware(world, config)
    requests = [wire.Hello(), wire.Configure(100, 0, 5000), wire.Enable(0b11)]
    requests.append(wire.SetRates(1000, 0))
    for seq, message in enumerate(requests, start=1):
        firmware.receive(wire.encode(message, seq))
    world.advance_to(0.05)
    assert world.pan.pulse_hz == 1000.0
    world.advance_to(0.25)
    [reply] = wire.FrameReader().feed(firmware.receive(wire.encode(wire.Enable(0b11), 9)))
    assert isinstance(reply, wire.Packet)
    assert isinstance(reply.message, wire.ErrorReply)
    assert reply.message.code == wire.ErrorCode.WATCHDOG_TRIPPED
    assert firmware.rates == (0, 0)
    firmware.receive(wire.encode(wire.Configure(100, 0, 5000), 10))
    firmware.receive(wire.encode(wire.Enable(0b11), 11))
    world.advance_to(0.3)
    assert world.pan.pulse_hz == 0.0


async def test_the_ring_keeps_each_frame_as_it_was_on_the_line() -> None:
    async with pulse_link_rig(emulated_config()) as rig:
        await rig.link.request(wire.SetRates(1234, -5), wire.Ack)
        ring = rig.link.ring()
        assert {"tx", "rx"} <= {entry.direction for entry in ring}
        for entry in ring:
            packet = wire.decode_frame(bytes.fromhex(entry.raw))
            assert (packet.seq, packet.message.NAME) == (entry.seq, entry.what)
        sent = [e for e in ring if e.direction == "tx" and e.what == "SET_RATES"]
        assert wire.decode_frame(sent[-1].frame).message == wire.SetRates(1234, -5)
        rig.board.send_garbage(40)
        await rig.link.request(wire.Ping(), wire.Ack)
        with structlog.testing.capture_logs() as logs:
            rig.link._log_fault("serial.test", "a fault")
        [logged] = logs
        assert logged["frames"] == [
            {"t_s": e.t_s, "direction": e.direction, "seq": e.seq, "what": e.what, "raw": e.raw}
            for e in rig.link.ring()
        ]


async def test_board_reset_is_noticed_and_the_link_rehandshakes() -> None:
    async with pulse_link_rig(emulated_config()) as rig:
        restored: list[str] = []
        rig.link.on_restore(lambda: [wire.Stream(10_000)] if not restored.append("x") else [])
        rig.board.reset()
        await wait_for(lambda: not rig.link.up, 1.0, "the link to notice the reset")
        await rig.link.wait_up(2.0)
        assert rig.link.stats.board_resets == 1
        assert restored  # the set-up was sent again
        assert rig.board.firmware.stream_period_us == 10_000
        assert rig.board.host_opens == 1  # no reopen: the port stayed open


async def test_swapped_cables_are_refused_before_anything_is_driven() -> None:
    config = emulated_config()
    world = World(config, start_s=asyncio.get_running_loop().time())
    async with open_emulated_boards(config, world) as (pulse, counter):
        swapped = make_links(config, pulse_path=str(counter.path), counter_path=str(pulse.path))
        async with AsyncExitStack() as stack:
            with pytest.raises(WrongDevice, match=r"counter board on .*answers as the pulse"):
                await open_links(stack, swapped)
        assert set(pulse.firmware.requests) <= {"HELLO"}
        assert set(counter.firmware.requests) <= {"HELLO"}
        assert world.pan.commanded_hz == 0.0


_CONFIG = emulated_config()
_CHUNKS = st.one_of(
    st.binary(max_size=40),
    st.tuples(MESSAGES, SEQS).map(lambda m: wire.encode(*m)),
    st.sampled_from([wire.encode(wire.Hello(), 1), wire.encode(wire.Configure(100, 0, 5000), 2)]),
)


@settings(max_examples=150, deadline=None)
@given(st.lists(_CHUNKS, max_size=12))
def test_firmware_survives_any_bytes_and_answers_every_frame(chunks: list[bytes]) -> None:
    config = _CONFIG
    world = World(config)
    for firmware in (PulseBoardFirmware(world, config), CounterBoardFirmware(world, config)):
        line = wire.FrameReader()  # splits the bytes as the board does
        packets = requests = replies = 0
        for chunk in chunks:
            decoded = [p for p in line.feed(chunk) if isinstance(p, wire.Packet)]
            packets += len(decoded)
            requests += sum(wire.is_request(p.message.TYPE) for p in decoded)
            for item in wire.FrameReader().feed(firmware.receive(chunk)):
                assert isinstance(item, wire.Packet)  # it only ever sends valid frames
                assert wire.is_reply(item.message.TYPE)
                replies += 1
        assert firmware.frames_ok == requests
        assert replies == packets  # one reply per frame that decodes, ERROR included
