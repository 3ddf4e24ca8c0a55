"""The serial backend over the emulated boards, what only it has: the BTL6's millivolt range,
an unplug mid-motion raises LinkLost and the board ends with its pulses stopped, a replug, a
watchdog trip and a board reset are recovered, the streams. What every backend does (clamping,
not-fitted sensors, refused arguments, stop, hold, vacuum, counter) is in test_contract.py."""

from __future__ import annotations

import asyncio
import pathlib

import pytest

from harvestd.drivers import open_robot, wire
from harvestd.drivers.sim.emulated import open_emulated_robot
from harvestd.errors import ConfigError, LinkLost, SensorFault
from tests.hardware.emulated_rig import (
    call_until_link_lost,
    emulated_config,
    pulses_stopped_since,
    unplug_when,
    wait_for,
)

# Paced by the wall clock: run after the others, among themselves (`make pytest`).
pytestmark = pytest.mark.wallclock


async def test_a_faulted_transducer_reading_is_a_sensor_fault() -> None:
    # A BTL6 that has lost its magnet drives its output out of range.
    config = emulated_config("drivers: {transducer: {valid_max_mv: 600}}")
    async with open_emulated_robot(config) as robot:
        await robot.prismatic.set_target(0.3)
        await wait_for(lambda: robot.world.carriage.position_m > 0.05, 3.0, "the carriage")
        await asyncio.sleep(0.03)
        with pytest.raises(SensorFault, match="BTL6 reads"):
            await robot.prismatic.read_position()


async def test_unplug_mid_motion_raises_link_lost_and_the_board_stops_the_pulses() -> None:
    config = emulated_config()
    async with open_emulated_robot(config) as robot:
        await robot.servos.set_velocity(0.3, 0.2)
        await robot.vacuum.set(True)
        cut = await unplug_when(robot, "pulse", lambda: robot.world.pan.pulse_hz != 0.0)
        lost = await call_until_link_lost(lambda: robot.servos.set_velocity(0.3, 0.2))
        assert "pulse board" in str(lost)
        with pytest.raises(LinkLost):
            await robot.prismatic.hold()
        await asyncio.sleep(0.25)
        last_frame = robot.pulse_board.firmware.last_frame_s
        assert last_frame is not None
        assert last_frame <= cut
        watchdog_s = config.drivers.link.watchdog_ms / 1000.0
        stopped = pulses_stopped_since(robot.world, last_frame)
        # The board checks its watchdog once per emulator tick, on the wall clock: allow that
        # tick and one plant substep beyond the watchdog time.
        slack = config.drivers.emulator.tick_s + config.sim.substep_s
        assert stopped <= watchdog_s + slack + 1e-9
        assert not robot.world.vacuum.on  # the configured safe state
        assert robot.world.pulse_board.watchdog_trips >= 1

        # Replugged: the link reconnects by itself (the Uno resets on open), the devices work.
        robot.pulse_board.replug()
        await robot.links.pulse.wait_up(3.0)
        assert robot.links.pulse.stats.connects == 2
        await robot.servos.set_velocity(-0.1, 0.0)
        await asyncio.sleep(0.05)
        assert robot.world.pan.pulse_hz < 0  # enabled again: the set-up was restored
        await robot.servos.stop()


async def test_a_watchdog_trip_mid_motion_leaves_the_servos_still_after_the_rearm() -> None:
    config = emulated_config()
    async with open_emulated_robot(config) as robot:
        world, link = robot.world, robot.links.pulse
        firmware = robot.pulse_board.firmware
        await robot.servos.set_velocity(0.2, -0.1)
        await wait_for(lambda: world.pan.generated > 0, 1.0, "the pulses")
        for task in link._tasks:  # the host falls silent on the pulse board's port
            if task.get_name().endswith(":heartbeat"):
                task.cancel()
        await wait_for(lambda: firmware.state.value == "tripped", 1.0, "the watchdog")
        stopped_at = (world.pan.generated, world.tilt.generated)
        await link.request(wire.Ping(), wire.Ack)  # sees the trip: re-arm on the same port
        await link.wait_up(2.0)
        assert robot.pulse_board.host_opens == 1
        assert firmware.enabled == 0b11  # the servos' set-up is restored
        for _ in range(5):
            await link.request(wire.Ping(), wire.Ack)
            await asyncio.sleep(0.02)
        assert firmware.state.value == "armed"
        assert world.pan.pulse_hz == world.tilt.pulse_hz == 0.0
        assert (world.pan.generated, world.tilt.generated) == stopped_at
        # Motion needs a new command, and then it moves.
        await robot.servos.set_velocity(0.2, 0.0)
        assert world.pan.pulse_hz > 0.0
        await robot.servos.stop()


async def test_each_stream_is_started_once_and_stopped_with_its_devices() -> None:
    config = emulated_config()
    async with open_emulated_robot(config) as robot:
        pulse, counter = robot.pulse_board.firmware, robot.counter_board.firmware
        assert counter.requests["STREAM"] == 1
        assert pulse.requests["STREAM"] == 1
        assert counter.stream_period_us == round(1e6 / config.drivers.counter_board.stream_hz)
        assert pulse.stream_period_us == round(1e6 / config.drivers.pulse_board.stream_hz)
        await robot.prismatic.close()
        assert pulse.stream_period_us > 0  # the vacuum still reads the pressure from it
        await robot.vacuum.close()
        assert pulse.stream_period_us == 0
        await robot.counter.close()
        assert counter.stream_period_us == 0
        assert robot.links.pulse.up  # stopped by request, not by a lost link


async def test_counter_board_unplug_and_reset_are_recovered() -> None:
    config = emulated_config()
    async with open_emulated_robot(config) as robot:
        robot.counter_board.unplug()
        await call_until_link_lost(robot.counter.read)
        # Still powered while unplugged: its watchdog stops the stream it was sending.
        firmware = robot.counter_board.firmware
        await wait_for(lambda: firmware.state.value == "tripped", 1.0, "the watchdog")
        assert firmware.stream_period_us == 0
        robot.counter_board.replug()
        await robot.links.counter.wait_up(3.0)
        await wait_for(lambda: robot.counter_board.firmware.stream_period_us > 0, 1.0, "stream")
        robot.counter_board.reset()
        await wait_for(lambda: not robot.links.counter.up, 1.0, "the reset to be seen")
        await robot.links.counter.wait_up(3.0)
        assert robot.links.counter.stats.board_resets == 1
        await robot.counter.read()
        assert robot.counter_board.firmware.stream_period_us == round(1e6 / 200.0)


async def test_streamed_counts_are_fresh_and_follow_the_plant() -> None:
    config = emulated_config()
    async with open_emulated_robot(config) as robot:
        await robot.servos.set_velocity(0.2, 0.0)
        await asyncio.sleep(0.1)
        polled_before = robot.counter_board.firmware.requests["READ_COUNTS"]
        loop = asyncio.get_running_loop()
        for _ in range(20):
            reading = await robot.counter.read()
            assert loop.time() - reading.stamp_s <= 2.0 / config.drivers.counter_board.stream_hz
            assert abs(reading.pan_counts - robot.world.pan.counted) <= 0.2 * 5730 * 0.011
            await asyncio.sleep(0.005)
        assert robot.counter_board.firmware.requests["READ_COUNTS"] == polled_before
        assert robot.links.counter.stats.samples > 20
        await robot.servos.stop()


@pytest.mark.parametrize("kind", ["emulated", "serial"])
async def test_serial_backends_on_virtual_time_are_refused_before_any_port_opens(
    kind: str, tmp_path: pathlib.Path
) -> None:
    import looptime

    # The serial backend's ports are paths that do not exist: it must refuse before opening.
    config = emulated_config(
        f"drivers: {{kind: {kind}, pulse_board: {{path: '{tmp_path}/none-p'}}, "
        f"counter_board: {{path: '{tmp_path}/none-c'}}}}"
    )
    loop = asyncio.get_running_loop()
    assert isinstance(loop, looptime.LoopTimeEventLoop)  # the plugin patches every test loop
    with loop.looptime_enabled(), pytest.raises(ConfigError, match=f"{kind} needs the wall clock"):
        async with open_robot(config):
            pass


def test_bytes_on_the_line_per_message_match_the_document() -> None:

    text = pathlib.Path("docs/protocol.md").read_text(encoding="utf-8")
    for cls in wire.MESSAGES.values():
        head = f"| 0x{cls.TYPE:02x} | {cls.NAME.lower()} |"
        rows = [line for line in text.splitlines() if line.lower().startswith(head)]
        assert rows, cls.NAME
        assert f"| {wire.wire_size(cls)} |" in rows[0], (cls.NAME, rows[0])
