"""The real firmware in the loop: the Uno's .elf on simavr, the counter core behind its own pty.

Every assertion on motion is on what the simulated AVR's pins did (the harness's step edges)
or on the plant that moved on them; the host side is harvestd's unchanged serial code, or a
bare client where the test must own every byte on the line.
"""

from __future__ import annotations

import asyncio
import math
import random
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

import pytest

from harvestd.drivers import wire
from harvestd.drivers.robot import load_backend
from harvestd.drivers.sim.avr import (
    AvrHarness,
    FirmwareRobot,
    RawPort,
    open_firmware_robot,
    open_harness,
)
from harvestd.errors import BoardRefused, Fault, FaultKind
from harvestd.planner import Sighting
from harvestd.ports import Locator
from harvestd.session import PickSession
from tests.hardware.emulated_rig import wait_for
from tests.hardware.firmware_rig import firmware_config
from tests.pick.test_harvest import _approach_point

# Paced by the wall clock: run after the others, among themselves (`make pytest`).
pytestmark = pytest.mark.wallclock

CONFIG = firmware_config()


@asynccontextmanager
async def raw_pulse_board() -> AsyncIterator[tuple[AvrHarness, RawPort]]:
    """The harness, and the pulse board's port opened by hand (it resets, then says READY)."""
    async with open_harness(CONFIG) as harness:
        port = RawPort(harness.pulse_path)
        try:
            ready = await port.wait_ready()
            assert ready == wire.Ready(int(wire.BoardKind.PULSE), wire.PROTOCOL_VERSION)
            yield harness, port
        finally:
            port.close()


async def _arm(port: RawPort, watchdog_ms: int) -> None:
    assert isinstance(await port.request(wire.Hello()), wire.HelloReply)
    ack = await port.request(wire.Configure(watchdog_ms, 0, 0))
    assert isinstance(ack, wire.Ack)
    assert ack.status & wire.Status.ARMED


async def test_the_registry_reaches_the_firmware_backend() -> None:
    assert load_backend("firmware") is open_firmware_robot


async def test_handshake_reports_both_boards_and_the_protocol_version() -> None:
    async with open_firmware_robot(CONFIG) as robot:
        pulse, counter = robot.links.pulse.hello, robot.links.counter.hello
        assert pulse is not None
        assert counter is not None
        assert (pulse.kind, pulse.protocol_version) == (wire.BoardKind.PULSE, 1)
        assert (pulse.firmware_major, pulse.firmware_minor) == (1, 0)
        assert pulse.max_step_rate_sps == 50000
        assert wire.Features(pulse.features) == (
            wire.Features.STEP_PULSES
            | wire.Features.VALVE
            | wire.Features.TRANSDUCER
            | wire.Features.PRESSURE
            | wire.Features.VACUUM
        )
        assert (counter.kind, counter.protocol_version) == (wire.BoardKind.COUNTER, 1)
        assert wire.Features(counter.features) == wire.Features.COUNTS
        assert counter.max_step_rate_sps == 0
        # The Uno reset when the host opened its port and said READY after its boot.
        assert robot.links.pulse.stats.connects == 1


async def test_streams_arrive_and_the_counts_are_the_avr_pulses() -> None:
    async with open_firmware_robot(CONFIG) as robot:
        harness, world = robot.harness, robot.world
        before = (robot.links.counter.stats.samples, robot.links.pulse.stats.samples)
        await robot.servos.set_velocity(0.2, -0.1)
        await asyncio.sleep(0.4)
        await robot.servos.stop()
        await asyncio.sleep(0.1)
        after = (robot.links.counter.stats.samples, robot.links.pulse.stats.samples)
        # 200 Hz counts and 100 Hz analog for ~0.5 s (generous for a loaded machine).
        assert after[0] - before[0] >= 40
        assert after[1] - before[1] >= 20
        state = harness.state
        assert state is not None
        reading = await robot.counter.read()
        pan_steps, tilt_steps = state.steps
        assert pan_steps > 0 > tilt_steps
        # The counter core counted exactly the edges the AVR produced.
        assert (reading.pan_counts, reading.tilt_counts) == (pan_steps, tilt_steps)
        # The plant moved on those pulses: 0.2 rad/s for 0.4 s is about 0.08 rad of pan.
        assert world.pan.generated == pan_steps
        assert abs(world.pan.joint_rad - world.pan.joint_offset_rad) > 0.04


async def test_watchdog_trips_on_the_pins_and_latches_until_configure() -> None:
    async with raw_pulse_board() as (harness, port):
        await _arm(port, 50)
        await port.request(wire.Enable(0b11))
        await port.request(wire.SetRates(20000, -20000))
        await asyncio.sleep(0.3)  # silent host: the board trips 50 ms after the last frame
        state = harness.state
        assert state is not None
        # Every pulse since the SET_RATES, in the AVR's own time: 50 ms (+ the 1 ms tick) of
        # 20 kHz, whatever the host's scheduling did meanwhile.
        assert 950 <= state.steps[0] <= 1040
        assert -1040 <= state.steps[1] <= -950
        await harness.step_stats()
        await asyncio.sleep(0.05)
        assert (await harness.step_stats())[0].edges == 0  # stopped for good
        refused = await port.request(wire.SetRates(100, 100))
        assert isinstance(refused, wire.ErrorReply)
        assert refused.code == wire.ErrorCode.WATCHDOG_TRIPPED
        assert refused.status & wire.Status.WATCHDOG_TRIPPED
        stats = await port.request(wire.GetStats())
        assert isinstance(stats, wire.Stats)
        assert stats.watchdog_trips == 1
        # Re-armed: an ENABLE makes no pulses (the rates were zeroed by the trip).
        await _arm(port, 1000)
        ack = await port.request(wire.Enable(0b11))
        assert isinstance(ack, wire.Ack)
        assert not ack.status & wire.Status.WATCHDOG_TRIPPED
        await asyncio.sleep(0.1)
        assert (await harness.step_stats())[0].edges == 0
        await port.request(wire.SetRates(1000, 0))
        await asyncio.sleep(0.1)
        assert (await harness.step_stats())[0].edges > 50


async def test_the_host_rearms_after_a_trip_and_the_servos_stay_still() -> None:
    async with open_firmware_robot(CONFIG) as robot:
        harness, link = robot.harness, robot.links.pulse
        await robot.servos.set_velocity(0.2, -0.1)
        await wait_for(lambda: (harness.state or _no_state()).steps[0] > 100, 2.0, "pulses")
        for task in link._tasks:  # the host falls silent on the pulse board's port
            if task.get_name().endswith(":heartbeat"):
                task.cancel()
        await _until_still(harness)  # the board tripped: its pulses stopped
        await harness.step_stats()
        ack = await link.request(wire.Ping(), wire.Ack)  # sees the trip: re-arm on the same port
        assert isinstance(ack, wire.Ack)
        assert ack.status & wire.Status.WATCHDOG_TRIPPED
        await link.wait_up(3.0)
        assert link.stats.watchdog_trips == 1
        assert link.stats.board_resets == 0  # the same port: the Uno was not reset
        await asyncio.sleep(0.2)
        pan, tilt = await harness.step_stats()
        assert pan.edges == tilt.edges == 0  # still after the re-arm
        await robot.servos.set_velocity(0.1, 0.0)
        await asyncio.sleep(0.1)
        assert (await harness.step_stats())[0].edges > 0
        await robot.servos.stop()


def _no_state() -> object:
    raise AssertionError("no report from the harness yet")


def _steps(harness: AvrHarness) -> tuple[int, int]:
    return harness.state.steps if harness.state is not None else (0, 0)


async def _until_still(harness: AvrHarness, timeout_s: float = 5.0) -> None:
    """Until the AVR has made no step for 50 ms (of the wall clock it is paced to)."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    while loop.time() < deadline:
        before = _steps(harness)
        await asyncio.sleep(0.05)
        if _steps(harness) == before:
            return
    raise AssertionError("the pulses never stopped")


@pytest.mark.parametrize("axis", [0, 1])
async def test_an_hlfb_fault_stops_that_axis_and_the_host_sees_it(axis: int) -> None:
    async with open_firmware_robot(CONFIG) as robot:
        harness = robot.harness
        await robot.servos.set_velocity(0.1, 0.1)
        await asyncio.sleep(0.15)  # past the HLFB grace after ENABLE
        harness.servo_fault(axis, True)
        await asyncio.sleep(0.05)
        await harness.step_stats()
        await asyncio.sleep(0.1)
        stats = await harness.step_stats()
        assert stats[axis].edges == 0  # no pulses into a dropped-out servo
        assert stats[1 - axis].edges > 0  # the other axis runs on
        flag = wire.Status.PAN_FAULT if axis == 0 else wire.Status.TILT_FAULT
        with pytest.raises(BoardRefused) as refused:
            await robot.servos.set_velocity(0.1, 0.1)
        assert refused.value.fault_kind is FaultKind.SERVO_FAULT
        assert refused.value.status & flag
        harness.servo_fault(axis, False)
        await asyncio.sleep(0.05)  # the firmware sees HLFB asserted again
        await robot.servos.stop()


@asynccontextmanager
async def _mid_approach() -> AsyncIterator[tuple[FirmwareRobot, PickSession, asyncio.Task[Any]]]:
    """A pick under way on the firmware robot: the AVR making pan pulses."""
    async with open_firmware_robot(CONFIG) as robot:
        session = PickSession(CONFIG, robot, _no_detection)
        async with session:
            pick = asyncio.create_task(session.pick_at(_approach_point()))
            state = robot.harness
            await wait_for(lambda: (state.state or _no_state()).steps[0] != 0, 5.0, "motion")
            yield robot, session, pick


async def test_an_hlfb_fault_mid_approach_ends_safe_and_named() -> None:
    async with _mid_approach() as (robot, session, pick):
        robot.harness.servo_fault(1, True)
        with pytest.raises(Fault) as fault:
            await asyncio.wait_for(pick, 10.0)
        assert fault.value.kind is FaultKind.SERVO_FAULT
        assert session.state == "faulted"
        assert session.records[-1].outcome == "fault"
        await robot.harness.step_stats()
        await asyncio.sleep(0.1)
        pan, tilt = await robot.harness.step_stats()
        assert pan.edges == tilt.edges == 0
        assert not robot.world.vacuum.on or CONFIG.pick.vacuum.safe_state == "on"


async def test_the_estop_input_ends_safe_and_named() -> None:
    async with _mid_approach() as (robot, session, pick):
        robot.harness.estop(True)
        await asyncio.sleep(0.01)
        await robot.harness.step_stats()
        await asyncio.sleep(0.05)
        pan, tilt = await robot.harness.step_stats()
        # The firmware stopped both axes itself (its input is debounced for 2 ms).
        assert pan.edges == tilt.edges == 0
        with pytest.raises(Fault) as fault:
            await asyncio.wait_for(pick, 10.0)
        assert fault.value.kind is FaultKind.ESTOP
        assert session.state == "faulted"
        assert session.records[-1].outcome == "fault"
        robot.harness.estop(False)


async def _no_detection(frame: object) -> list[Sighting]:
    raise AssertionError("these picks are given their target; nothing detects")


async def test_fuzzed_and_corrupted_frames_move_nothing_and_are_counted() -> None:
    rng = random.Random(15)
    async with raw_pulse_board() as (harness, port):
        await _arm(port, 5000)
        await port.request(wire.Enable(0b11))
        await harness.step_stats()
        # Corrupted copies of a real command: never answered, never executed.
        for n in range(30):
            frame = bytearray(wire.encode(wire.SetRates(30000, -30000), 100 + n))
            index = rng.randrange(len(frame) - 1)
            flipped = frame[index] ^ (1 << rng.randrange(8))
            frame[index] = flipped or 0x55
            port.write(b"\x00" + bytes(frame))
        # Line noise, long runs without a delimiter included.
        for _ in range(40):
            port.write(bytes(rng.getrandbits(8) for _ in range(rng.randrange(1, 120))))
            await asyncio.sleep(0.002)
        answered = await port.read_for(0.2)
        assert all(not isinstance(p.message, wire.Ack) or p.seq < 100 for p in answered)
        port.write(b"\x00")
        pan, tilt = await harness.step_stats()
        stats = await port.request(wire.GetStats())
        assert isinstance(stats, wire.Stats)
        assert stats.crc_errors + stats.framing_errors >= 30
        assert isinstance(await port.request(wire.Ping()), wire.Ack)
        # Random bytes can make a valid frame only by a 1-in-65536 CRC accident; a command
        # that moves needs a valid SET_RATES or MOVE_TO on top: nothing moved.
        assert pan.edges == tilt.edges == 0


async def test_duplicate_requests_are_answered_from_the_cache() -> None:
    async with raw_pulse_board() as (harness, port):
        await _arm(port, 5000)
        await port.request(wire.Enable(0b11))
        await harness.step_stats()
        frame = wire.encode(wire.MoveTo(1500, -700, 20000), 77)
        port.write(frame)
        first = [p.message for p in await port.read_for(0.05) if p.seq == 77]
        assert len(first) == 1
        assert isinstance(first[0], wire.Ack)
        assert first[0].status & wire.Status.MOVING
        await wait_for(lambda: _steps(harness) == (1500, -700), 5.0, "the move's end")
        await asyncio.sleep(0.02)  # no request in between
        port.write(b"\x00" + frame)  # a late retry: answered from the cache, not executed
        again = [p.message for p in await port.read_for(0.05) if p.seq == 77]
        # Executed again, it would find the axes there and answer without MOVING.
        assert again == first
        pan, tilt = await harness.step_stats()
        assert (pan.edges, tilt.edges) == (1500, 700)
        # The same seq with another type is a new request.
        port.write(wire.encode(wire.Ping(), 77))
        fresh = [p.message for p in await port.read_for(0.05) if p.seq == 77]
        assert len(fresh) == 1
        assert isinstance(fresh[0], wire.Ack)
        assert not fresh[0].status & wire.Status.MOVING


async def test_move_to_ramps_on_the_pins_and_lands_exactly() -> None:
    async with raw_pulse_board() as (harness, port):
        await _arm(port, 5000)
        await port.request(wire.Enable(0b11))
        await harness.step_stats()
        ack = await port.request(wire.MoveTo(12000, -3000, 30000))
        assert isinstance(ack, wire.Ack)
        assert ack.status & wire.Status.MOVING
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        while True:
            status = await port.request(wire.Ping())
            assert isinstance(status, wire.Ack)
            if not status.status & wire.Status.MOVING:
                break
            assert loop.time() - t0 < 5.0
            await asyncio.sleep(0.02)
        pan, tilt = await harness.step_stats()
        assert (pan.edges, tilt.edges) == (12000, 3000)
        state = harness.state
        assert state is not None
        assert state.steps == (12000, -3000)
        # Trapezoid at 200k steps/s^2 to 30k steps/s: 12000 steps take ~0.55 s of AVR time.
        assert 0.5 < (pan.last_cycle - pan.first_cycle) / 16e6 < 0.65


# On a loaded two-core machine the host's loop stalls (the camera renders in it, perception
# starts its workers; more than 2 s seen in a full `make test`): the real firmware keeps its own
# time and its watchdog sees the stall, and the tracking and staleness bounds trip on the
# host's late ticks (the emulated boards fail the same way here). This harvest allows for both
# (the watchdog at its 10 s maximum); its final approach errors are still held to 20 mm, and
# the watchdog's own behaviour is tested above.
HARVEST = firmware_config(
    "drivers: {link: {watchdog_ms: 10000, heartbeat_ms: 25}}\n"
    "control: {tracking_error_limit_m: 0.15, feedback_timeout_periods: 20}"
)


async def test_a_harvest_of_three_apples_end_to_end() -> None:
    from harvestd.drivers.serial.backend import make_camera
    from harvestd.drivers.sim.world import World
    from harvestd.vision import PerceptionRunner

    async with PerceptionRunner(HARVEST) as locate:
        # The first detection starts the perception workers, which holds the loop for
        # seconds here: done before the boards are armed, whose watchdogs would see it.
        camera = make_camera(HARVEST, World(HARVEST, asyncio.get_running_loop().time()))
        async with camera:
            await locate(await camera.capture())
        async with open_firmware_robot(HARVEST) as robot:
            await _harvest_three(robot, locate)


async def _harvest_three(robot: FirmwareRobot, locate: Locator) -> None:
    session = PickSession(HARVEST, robot, locate)
    async with session:
        summary = await session.harvest(5)
    picked = [r for r in summary.records if r.outcome == "picked"]
    assert len(picked) >= 3, [(r.outcome, r.fault) for r in summary.records]
    for record in picked:
        assert record.approach_error_m is not None
        assert record.approach_error_m < 0.02
    # The arm moved on the AVR's pulses, and the counter core counted every one.
    reading = await robot.counter.read()
    state = robot.harness.state
    assert state is not None
    assert (reading.pan_counts, reading.tilt_counts) == state.steps
    assert math.isfinite(robot.world.pan.joint_rad)
