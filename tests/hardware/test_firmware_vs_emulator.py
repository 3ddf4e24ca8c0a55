"""The same conversation with the real pulse-board firmware (simavr) and its Python emulation
(``harvestd/drivers/sim/firmware.py``): every reply must agree in type, seq, error code and
status word. Values that depend on time or on the plant (``board_us``, analog readings, boot
counts) are left out, and so is MOVING (when a move ends depends on the ramp's timing).
"""

from __future__ import annotations

import asyncio

import pytest

from harvestd.drivers import wire
from harvestd.drivers.sim.avr import RawPort, open_harness
from harvestd.drivers.sim.firmware import PulseBoardFirmware
from harvestd.drivers.sim.world import World
from tests.hardware.firmware_rig import firmware_config

# Paced by the wall clock: run after the others, among themselves (`make pytest`).
pytestmark = pytest.mark.wallclock

CONFIG = firmware_config()

# (seq, message); a seq repeated right after is a retry (answered from the cache).
CONVERSATION: list[tuple[int, wire.Message]] = [
    (1, wire.SetRates(10, 10)),  # NOT_CONFIGURED
    (2, wire.Hello()),
    (3, wire.Ping()),
    (4, wire.Enable(0b11)),  # NOT_CONFIGURED
    (5, wire.Configure(5, 0, 0)),  # OUT_OF_RANGE: watchdog below 10 ms
    (6, wire.Configure(100, 2, 0)),  # OUT_OF_RANGE: a flag not 0/1
    (7, wire.Configure(5000, 0, -300)),
    (8, wire.Enable(0b100)),  # OUT_OF_RANGE
    (9, wire.Enable(0b11)),
    (10, wire.SetRates(50001, 0)),  # OUT_OF_RANGE: above the ceiling
    (11, wire.SetRates(0, -50001)),
    (12, wire.SetRates(1000, -1000)),
    (12, wire.SetRates(1000, -1000)),  # a retry
    (13, wire.ReadCounts()),  # WRONG_BOARD
    (14, wire.ZeroCounts()),  # WRONG_BOARD
    (15, wire.SetVacuum(2)),  # OUT_OF_RANGE
    (16, wire.SetVacuum(1)),
    (17, wire.ValveVolts(-10001)),  # OUT_OF_RANGE: beyond the DAC's -10..+10 V
    (18, wire.ValveVolts(2500)),
    (19, wire.ValveSetpoint(10001)),  # OUT_OF_RANGE
    (20, wire.ValveSetpoint(5000)),
    (21, wire.ValveHold()),
    (22, wire.Stream(499)),  # OUT_OF_RANGE
    (23, wire.Stream(1_000_001)),  # OUT_OF_RANGE
    (24, wire.MoveTo(100, 100, 0)),  # OUT_OF_RANGE: max_sps 0
    (25, wire.MoveTo(100, 100, 50001)),  # OUT_OF_RANGE
    (26, wire.SetRates(0, 0)),
    (27, wire.SetPosition(500, -500)),
    (28, wire.Ack(0)),  # UNKNOWN_TYPE: not a request
    (29, wire.Enable(0b01)),
    (30, wire.SetVacuum(0)),
    (31, wire.GetStats()),
]


def _key(message: wire.Message) -> tuple[object, ...]:
    match message:
        case wire.ErrorReply(code=code, request_type=request, status=status):
            return ("ERROR", code, request, status & ~wire.Status.MOVING)
        case wire.Ack(status=status):
            return ("ACK", status & ~wire.Status.MOVING)
        case wire.HelloReply():
            return ("HELLO_REPLY", *(v for v in vars_of(message)))
        case wire.Stats(frames_ok=ok, crc_errors=crc, framing_errors=bad, watchdog_trips=trips):
            return ("STATS", ok, crc, bad, trips)
    return (message.NAME,)


def vars_of(message: wire.Message) -> tuple[object, ...]:
    from dataclasses import astuple

    return astuple(message)


async def test_the_emulator_answers_as_the_firmware_does() -> None:
    world = World(CONFIG)
    emulator = PulseBoardFirmware(world, CONFIG)
    emulated: list[tuple[int, tuple[object, ...]]] = []
    for seq, message in CONVERSATION:
        reply = emulator.receive(wire.encode(message, seq))
        packets = [p for p in wire.FrameReader().feed(reply) if isinstance(p, wire.Packet)]
        assert len(packets) == 1, (message, packets)
        emulated.append((packets[0].seq, _key(packets[0].message)))

    real: list[tuple[int, tuple[object, ...]]] = []
    async with open_harness(CONFIG) as harness:
        port = RawPort(harness.pulse_path)
        try:
            await port.wait_ready()
            for seq, message in CONVERSATION:
                port.seq = (seq - 1) & 0xFF  # request() sends with seq + 1
                answer = await port.request(message)
                real.append((seq, _key(answer)))
        finally:
            port.close()

    differences = [
        (message, e, r)
        for (_, message), e, r in zip(CONVERSATION, emulated, real, strict=True)
        if e != r
    ]
    assert not differences, differences


async def test_hlfb_and_estop_answer_alike() -> None:
    """A servo fault, then the e-stop: the same refusals and status bits from both."""
    world = World(CONFIG)
    emulator = PulseBoardFirmware(world, CONFIG)

    def emulated(seq: int, message: wire.Message) -> tuple[object, ...]:
        packets = wire.FrameReader().feed(emulator.receive(wire.encode(message, seq)))
        assert len(packets) == 1
        assert isinstance(packets[0], wire.Packet)
        return _key(packets[0].message)

    setup: list[wire.Message] = [wire.Hello(), wire.Configure(5000, 0, 0), wire.Enable(0b11)]
    faulted: list[wire.Message] = [
        wire.SetRates(100, 100),  # SERVO_FAULT
        wire.SetRates(0, 0),  # a stop is always taken
        wire.MoveTo(10, 10, 1000),  # SERVO_FAULT
        wire.Ping(),
    ]
    async with open_harness(CONFIG) as harness:
        port = RawPort(harness.pulse_path)
        try:
            await port.wait_ready()
            for message in setup:
                emulated(port.seq + 1, message)
                await port.request(message)
            for what in ("hlfb", "estop"):
                if what == "hlfb":
                    harness.servo_fault(1, True)
                    emulator.servo_fault[1] = True
                else:
                    harness.servo_fault(1, False)
                    emulator.servo_fault[1] = False
                    harness.estop(True)
                    emulator.estop_open = True
                flag = wire.Status.TILT_FAULT if what == "hlfb" else wire.Status.ESTOP
                for _ in range(200):  # the firmware's grace after ENABLE and its debounce
                    ack = await port.request(wire.Ping())
                    if isinstance(ack, wire.Ack) and ack.status & flag:
                        break
                    await asyncio.sleep(0.01)
                emulator.tick()
                for message in faulted:
                    want = emulated(port.seq + 1, message)
                    got = _key(await port.request(message))
                    assert got == want, (what, message, got, want)
        finally:
            port.close()
