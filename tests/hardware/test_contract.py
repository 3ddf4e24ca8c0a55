"""The driver contract: the same tests against the ``sim`` backend (in process, on virtual time)
and the ``emulated`` one (the real serial code against emulated boards over pseudo-ttys, on the
wall clock). Every effect is read from the simulated plant or through the counter, never from
what a device says it sent.

What is tested here is tested once: the backends' own suites keep only what one backend has
(the sim's latencies and safe-state timing, the serial link's framing, retries, unplugs).
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager

import pytest

from harvestd.config import HarvestdConfig
from harvestd.drivers import open_robot
from harvestd.drivers.limits import joint_counts, steps_per_s
from harvestd.drivers.sim.backend import SimRobot
from harvestd.errors import DriverError, InvalidCommand, LinkLost, NotFitted, SensorFault
from tests.hardware.emulated_rig import emulated_config, pulses_stopped_since

# The emulated boards answer over ptys on the wall clock (`make pytest`: with the wall clock's).
BACKENDS = [
    pytest.param("sim", marks=pytest.mark.looptime),
    pytest.param("emulated", marks=pytest.mark.wallclock),
]

pytestmark = pytest.mark.parametrize("kind", BACKENDS)


def contract_config(kind: str, extra: str = "") -> HarvestdConfig:
    """The emulated test configuration (short timeouts, a 100 ms watchdog) on ``kind``."""
    config = emulated_config(extra)
    return config.model_copy(update={"drivers": config.drivers.model_copy(update={"kind": kind})})


@asynccontextmanager
async def robot_on(kind: str, extra: str = "") -> AsyncIterator[SimRobot]:
    """The robot on ``kind`` through the one entry point, ``open_robot``."""
    async with open_robot(contract_config(kind, extra)) as robot:
        assert isinstance(robot, SimRobot)
        yield robot


async def settle(robot: SimRobot, seconds: float) -> None:
    """Wait, then bring the plant to now."""
    await asyncio.sleep(seconds)
    robot.world.advance_to(asyncio.get_running_loop().time())


async def until(
    robot: SimRobot, condition: Callable[[], bool], timeout_s: float, what: str
) -> None:
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    while True:
        robot.world.advance_to(loop.time())
        if condition():
            return
        if loop.time() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        await asyncio.sleep(0.002)


async def test_velocity_is_sent_as_step_rates_and_clamped_to_the_limits(kind: str) -> None:
    async with robot_on(kind) as robot:
        world = robot.world
        arm = world.config.arm
        await robot.servos.set_velocity(0.2, -0.12)
        await settle(robot, 0.05)
        assert world.pan.commanded_hz == steps_per_s(0.2, arm.pan, arm.max_step_rate_hz)
        assert world.tilt.commanded_hz == steps_per_s(-0.12, arm.tilt, arm.max_step_rate_hz)
        await robot.servos.set_velocity(100.0, -100.0)
        await settle(robot, 0.05)
        assert world.pan.commanded_hz == round(arm.pan.max_velocity_rad_s * arm.pan.counts_per_rad)
        assert world.tilt.commanded_hz == -round(
            arm.tilt.max_velocity_rad_s * arm.tilt.counts_per_rad
        )
        await robot.servos.stop()


async def test_stop_zeroes_the_velocity_as_the_counter_sees_it(kind: str) -> None:
    async with robot_on(kind) as robot:
        world = robot.world
        await robot.servos.set_velocity(0.2, -0.2)
        await settle(robot, 0.2)
        moving = await robot.counter.read()
        assert moving.pan_counts > 100
        assert moving.tilt_counts < -100
        await robot.servos.stop()
        await settle(robot, 0.1)
        stopped = await robot.counter.read()
        await settle(robot, 0.3)
        later = await robot.counter.read()
        assert (later.pan_counts, later.tilt_counts) == (stopped.pan_counts, stopped.tilt_counts)
        assert (later.pan_counts, later.tilt_counts) == (world.pan.counted, world.tilt.counted)
        assert world.pan.pulse_hz == world.tilt.pulse_hz == 0.0


async def test_the_counter_zeroes_and_counts_on_from_there(kind: str) -> None:
    async with robot_on(kind) as robot:
        arm = robot.world.config.arm
        await robot.servos.set_velocity(0.2, 0.0)
        await settle(robot, 0.2)
        await robot.servos.stop()
        await settle(robot, 0.1)
        assert (await robot.counter.read()).pan_counts > 100
        await robot.counter.zero()
        reading = await robot.counter.read()
        assert (reading.pan_counts, reading.tilt_counts) == (0, 0)
        await robot.servos.set_velocity(-0.1, 0.0)
        await settle(robot, 0.2)
        await robot.servos.stop()
        await settle(robot, 0.1)
        reading = await robot.counter.read()
        assert reading.pan_counts == robot.world.pan.counted
        expected = -0.1 * arm.pan.counts_per_rad * 0.2
        assert reading.pan_counts == pytest.approx(expected, rel=0.15)


async def test_move_to_is_from_the_counter_zero_and_stops_at_the_joint_limits(kind: str) -> None:
    async with robot_on(kind) as robot:
        world = robot.world
        arm = world.config.arm
        await robot.servos.set_velocity(0.1, 0.1)
        await settle(robot, 0.1)
        await robot.servos.stop()
        await settle(robot, 0.05)
        await robot.counter.zero()  # the zero is here, not where the pulse board's register is
        await robot.servos.move_to(0.05, -0.04)
        await settle(robot, 0.05)
        await until(robot, lambda: world.pan.is_idle() and world.tilt.is_idle(), 3.0, "the move")
        reading = await robot.counter.read()
        assert (reading.pan_counts, reading.tilt_counts) == (
            round(0.05 * arm.pan.counts_per_rad),
            round(-0.04 * arm.tilt.counts_per_rad),
        )
        since = world.now_s
        await robot.servos.move_to(arm.pan.min_rad - 0.3, arm.tilt.max_rad + 0.3)
        await settle(robot, 0.05)
        await until(robot, lambda: world.pan.is_idle() and world.tilt.is_idle(), 5.0, "the move")
        reading = await robot.counter.read()
        assert (reading.pan_counts, reading.tilt_counts) == (
            joint_counts(arm.pan.min_rad, arm.pan),
            joint_counts(arm.tilt.max_rad, arm.tilt),
        )
        peak = max(abs(s.pan_pulse_hz) for s in world.trace if s.t_s >= since)
        assert peak <= arm.pan.max_velocity_rad_s * arm.pan.counts_per_rad * 1.02


async def test_carriage_commands_are_clamped_to_the_stroke_and_the_valve_range(kind: str) -> None:
    async with robot_on(kind) as robot:
        world = robot.world
        axis = world.config.arm.prismatic
        # The serial set-point crosses the wire in whole millivolts of the BTL6 scale.
        one_mv_m = 1.0 / world.config.drivers.transducer.mv_per_m
        await robot.prismatic.set_target(axis.max_m + 5.0)
        await settle(robot, 0.02)
        assert world.carriage.setpoint_m == pytest.approx(axis.max_m, abs=one_mv_m)
        await robot.prismatic.set_target(axis.min_m - 1.0)
        await settle(robot, 0.02)
        assert world.carriage.setpoint_m == pytest.approx(axis.min_m, abs=one_mv_m)
        await robot.prismatic.set_valve(50.0)
        await settle(robot, 0.02)
        assert world.carriage.volts == axis.pi.output_max_v
        await robot.prismatic.set_valve(-50.0)
        await settle(robot, 0.02)
        assert world.carriage.volts == axis.pi.output_min_v
        await robot.prismatic.hold()


async def test_hold_stops_the_carriage_where_it_is_and_the_transducer_reads_it(kind: str) -> None:
    async with robot_on(kind) as robot:
        carriage = robot.world.carriage
        start = carriage.position_m
        await robot.prismatic.set_valve(8.0)
        await settle(robot, 0.15)
        assert carriage.speed_m_s > 0.0
        await robot.prismatic.hold()
        # The valve closes; the carriage brakes at its acceleration limit.
        await until(robot, lambda: carriage.speed_m_s == 0.0, 0.5, "the carriage to stop")
        held = carriage.position_m
        assert held - start > 0.005  # it was moving
        await settle(robot, 0.3)
        assert carriage.position_m == pytest.approx(held, abs=1e-6)
        assert carriage.speed_m_s == 0.0
        reading = await robot.prismatic.read_position()
        assert reading.position_m == pytest.approx(held, abs=0.002)


async def test_the_vacuum_switches_and_its_sensor_reads_the_plant(kind: str) -> None:
    async with robot_on(kind) as robot:
        vacuum = robot.world.vacuum
        assert robot.vacuum.has_pressure_sensor
        await robot.vacuum.set(True)
        await settle(robot, 0.3)
        assert vacuum.on
        pressure = await robot.vacuum.read_pressure()
        assert pressure.vacuum_kpa > 0.0
        assert pressure.vacuum_kpa == pytest.approx(vacuum.read_kpa(), abs=0.3)
        await robot.vacuum.set(False)
        await settle(robot, 0.02)
        assert not vacuum.on


async def test_sensors_not_fitted_are_refused_before_anything_is_asked(kind: str) -> None:
    extra = (
        "arm: {prismatic: {transducer_fitted: false}}\n"
        "pick: {vacuum: {pressure_sensor_fitted: false}, detach: {mode: open_loop}}"
    )
    async with robot_on(kind, extra) as robot:
        assert not robot.prismatic.has_transducer
        assert not robot.vacuum.has_pressure_sensor
        with pytest.raises(NotFitted, match="transducer_fitted"):
            await robot.prismatic.read_position()
        with pytest.raises(NotFitted, match="pressure_sensor_fitted"):
            await robot.vacuum.read_pressure()


async def test_a_transducer_reading_off_the_stroke_is_a_sensor_fault(kind: str) -> None:
    async with robot_on(kind) as robot:
        axis = robot.world.config.arm.prismatic
        # Within the BTL6's electrical range (9.8 V is 0.63 m) but 15 mm past the stroke's end.
        robot.world.carriage.position_m = axis.max_m + 0.015
        await settle(robot, 0.05)
        with pytest.raises(SensorFault, match="outside the stroke"):
            await robot.prismatic.read_position()


async def test_non_finite_arguments_are_refused_and_nothing_is_sent(kind: str) -> None:
    async with robot_on(kind) as robot:
        world = robot.world
        await robot.servos.set_velocity(0.1, -0.1)
        await robot.prismatic.set_target(0.2)
        await settle(robot, 0.05)
        rates = (world.pan.commanded_hz, world.tilt.commanded_hz)
        setpoint = world.carriage.setpoint_m
        nan, inf = math.nan, math.inf
        refused = [
            ("pan_rad_s", lambda: robot.servos.set_velocity(nan, 0.0)),
            ("tilt_rad_s", lambda: robot.servos.set_velocity(0.0, -inf)),
            ("pan_rad", lambda: robot.servos.move_to(inf, 0.0)),
            ("tilt_rad", lambda: robot.servos.move_to(0.0, nan)),
            ("position_m", lambda: robot.prismatic.set_target(nan)),
            ("volts", lambda: robot.prismatic.set_valve(inf)),
            ("on", lambda: robot.vacuum.set("yes")),  # type: ignore[arg-type]
        ]
        for argument, call in refused:
            with pytest.raises(InvalidCommand, match=rf": {argument} is .*nothing sent"):
                await call()
        await settle(robot, 0.05)
        assert (world.pan.commanded_hz, world.tilt.commanded_hz) == rates
        assert world.carriage.setpoint_m == setpoint
        assert not math.isnan(world.carriage.setpoint_m)
        assert not world.vacuum.on
        await robot.servos.stop()


async def test_an_idle_link_is_kept_alive_and_a_lost_one_lets_the_board_go_safe(
    kind: str,
) -> None:
    async with robot_on(kind) as robot:
        world = robot.world
        link = world.config.drivers.link
        budget_s = link.reply_timeout_ms / 1000.0 * (1 + link.retries)
        watchdog_s = link.watchdog_ms / 1000.0
        # (The emulated Uno's boot, before the host's first frame, may count one.)
        trips = world.pulse_board.watchdog_trips
        await robot.vacuum.set(True)
        await robot.servos.set_velocity(0.05, 0.0)
        await settle(robot, 1.0)  # no commands: only the keep-alive
        assert world.pulse_board.watchdog_trips == trips
        assert world.vacuum.on
        assert world.pan.pulse_hz > 0.0
        loop = asyncio.get_running_loop()
        lost_at = loop.time()
        world.faults.inject("link-loss", board="pulse")
        with pytest.raises(LinkLost, match="pulse board"):
            await robot.servos.stop()
        waited = loop.time() - lost_at
        assert budget_s - 1e-9 <= waited <= budget_s + 0.1
        await settle(robot, 0.3)
        world.faults.clear("link-loss")
        assert world.pulse_board.watchdog_trips > trips
        assert not world.vacuum.on  # pick.vacuum.safe_state: off
        # No frame reached the board after the loss (the stop never did; a frame already on
        # its way lands one link latency later): the pulses ran on until its watchdog stopped
        # them, within watchdog_ms of the loss.
        stopped = pulses_stopped_since(world, lost_at)
        config = world.config
        slack = (
            config.drivers.emulator.tick_s
            + config.sim.substep_s
            + config.sim.link.command_latency_s
            + 1e-9
        )
        assert 0.0 < stopped <= watchdog_s + slack


async def test_a_closed_device_refuses_and_a_second_close_does_nothing(kind: str) -> None:
    async with robot_on(kind) as robot:
        pass
    for device in robot.devices():
        assert not device.is_open
        await device.close()
    with pytest.raises(DriverError, match="after close"):
        await robot.servos.set_velocity(0.1, 0.1)
    with pytest.raises(DriverError, match="after close"):
        await robot.counter.read()
    with pytest.raises(DriverError, match="after close"):
        await robot.vacuum.set(True)
