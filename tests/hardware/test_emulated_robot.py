"""The serial devices over the emulated boards: commands move the simulated plant as asked
(read from the world's truth), an unplug mid-motion raises LinkLost and the board ends with its
pulses stopped, a replug and a board reset are recovered."""

from __future__ import annotations

import asyncio
import math
import pathlib

import pytest

from harvestd.drivers import open_robot, wire
from harvestd.drivers.limits import steps_per_s
from harvestd.drivers.robot import load_backend
from harvestd.drivers.sim.emulated import EmulatedRobot, open_emulated_robot
from harvestd.errors import ConfigError, LinkLost, NotFitted, SensorFault
from tests.hardware.emulated_rig import (
    call_until_link_lost,
    emulated_config,
    pulses_stopped_since,
    unplug_when,
    wait_for,
)


async def test_the_registry_reaches_the_emulated_backend() -> None:
    config = emulated_config()
    async with load_backend("emulated")(config) as robot:
        assert isinstance(robot, EmulatedRobot)
        reading = await robot.counter.read()
        assert (reading.pan_counts, reading.tilt_counts) == (0, 0)


async def test_velocity_commands_move_the_joints_as_commanded() -> None:
    config = emulated_config()
    arm = config.arm
    async with open_emulated_robot(config) as robot:
        await robot.counter.zero()
        start = robot.world.joint_truth()
        pan_rad_s, tilt_rad_s = 0.20, -0.12
        pan_sps = steps_per_s(pan_rad_s, arm.pan, arm.max_step_rate_hz)
        tilt_sps = steps_per_s(tilt_rad_s, arm.tilt, arm.max_step_rate_hz)
        await robot.servos.set_velocity(pan_rad_s, tilt_rad_s)
        t0 = asyncio.get_running_loop().time()
        await asyncio.sleep(0.4)
        # The board received exactly the step rates the conversion gives.
        assert robot.pulse_board.firmware.rates == (pan_sps, tilt_sps)
        assert (robot.world.pan.commanded_hz, robot.world.tilt.commanded_hz) == (
            pan_sps,
            tilt_sps,
        )
        await robot.servos.stop()
        t1 = asyncio.get_running_loop().time()
        await asyncio.sleep(0.1)
        truth = robot.world.joint_truth()
        moved_pan = truth.pan_rad - start.pan_rad
        moved_tilt = truth.tilt_rad - start.tilt_rad
        span = t1 - t0
        # The joints went the commanded way, by the commanded rate x time (the host's timing
        # of start and stop is known to a few ms; backlash and lag cost a little more).
        assert moved_pan == pytest.approx(pan_rad_s * span, abs=0.01)
        assert moved_tilt == pytest.approx(tilt_rad_s * span, abs=0.01)
        reading = await robot.counter.read()
        assert reading.pan_counts / arm.pan.counts_per_rad == pytest.approx(
            pan_sps / arm.pan.counts_per_rad * span, abs=0.01
        )
        assert reading.pan_counts == robot.world.pan.counted
        assert reading.tilt_counts == robot.world.tilt.counted
        assert math.copysign(1, reading.tilt_counts) == math.copysign(1, tilt_sps)


async def test_velocity_is_clamped_to_the_joint_limit() -> None:
    config = emulated_config()
    async with open_emulated_robot(config) as robot:
        await robot.servos.set_velocity(100.0, -100.0)
        limit = config.arm.pan.max_velocity_rad_s * config.arm.pan.counts_per_rad
        assert robot.world.pan.commanded_hz == pytest.approx(round(limit))
        await robot.servos.stop()


async def test_position_mode_reaches_the_target_from_the_counter_zero() -> None:
    config = emulated_config()
    async with open_emulated_robot(config) as robot:
        await robot.servos.set_velocity(0.1, 0.1)
        await asyncio.sleep(0.1)
        await robot.servos.stop()
        await asyncio.sleep(0.05)
        await robot.counter.zero()  # the zero is here, not where the board's register is
        here = robot.world.joint_truth()
        await robot.servos.move_to(0.05, -0.04)
        world = robot.world
        await wait_for(lambda: world.pan.is_idle() and world.tilt.is_idle(), 3.0, "the move")
        reading = await robot.counter.read()
        assert reading.pan_counts == round(0.05 * config.arm.pan.counts_per_rad)
        assert reading.tilt_counts == round(-0.04 * config.arm.tilt.counts_per_rad)
        truth = robot.world.joint_truth()
        assert truth.pan_rad - here.pan_rad == pytest.approx(0.05, abs=0.001)
        # Tilt reversed (it came up, now goes down): the gearbox's backlash is taken up first.
        backlash = math.radians(config.sim.servos.tilt_backlash_deg)
        assert truth.tilt_rad - here.tilt_rad == pytest.approx(-0.04 + backlash, abs=0.001)


async def test_carriage_and_vacuum_through_the_pulse_board() -> None:
    config = emulated_config()
    async with open_emulated_robot(config) as robot:
        await robot.prismatic.set_target(0.30)
        await wait_for(
            lambda: abs(robot.world.carriage.position_m - 0.30) < 0.01, 3.0, "the carriage"
        )
        await asyncio.sleep(0.05)
        position = await robot.prismatic.read_position()
        assert position.position_m == pytest.approx(robot.world.carriage.position_m, abs=0.002)
        await robot.prismatic.hold()
        assert robot.prismatic.has_transducer
        assert robot.vacuum.has_pressure_sensor
        await robot.vacuum.set(True)
        await asyncio.sleep(0.3)
        assert robot.world.vacuum.on
        pressure = await robot.vacuum.read_pressure()
        assert pressure.vacuum_kpa == pytest.approx(robot.world.vacuum.read_kpa(), abs=0.3)
        assert pressure.vacuum_kpa > 0.0
        await robot.vacuum.set(False)
        assert not robot.world.vacuum.on


async def test_a_faulted_transducer_reading_is_a_sensor_fault() -> None:
    # A BTL6 that has lost its magnet drives its output out of range.
    config = emulated_config("drivers: {transducer: {valid_max_mv: 600}}")
    async with open_emulated_robot(config) as robot:
        await robot.prismatic.set_target(0.3)
        await wait_for(lambda: robot.world.carriage.position_m > 0.05, 3.0, "the carriage")
        await asyncio.sleep(0.03)
        with pytest.raises(SensorFault, match="BTL6 reads"):
            await robot.prismatic.read_position()


async def test_sensors_not_fitted_are_refused() -> None:
    config = emulated_config(
        "arm: {prismatic: {transducer_fitted: false}}\n"
        "pick: {vacuum: {pressure_sensor_fitted: false}}"
    )
    async with open_emulated_robot(config) as robot:
        with pytest.raises(NotFitted):
            await robot.prismatic.read_position()
        with pytest.raises(NotFitted):
            await robot.vacuum.read_pressure()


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
