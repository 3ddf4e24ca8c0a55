"""The sim devices and backend: lifecycle, safe state on close, stamps, not-fitted sensors."""

from __future__ import annotations

import asyncio
import math

import pytest
from sim_helpers import make_config

from harvestd import clock
from harvestd.drivers import open_robot
from harvestd.drivers.limits import joint_counts, steps_per_s
from harvestd.drivers.sim.backend import SimRobot, open_sim_robot
from harvestd.drivers.sim.devices import SimCounter, SimPrismatic, SimVacuum
from harvestd.drivers.sim.world import World
from harvestd.errors import ConfigError, DriverError, NotFitted, SensorFault


def test_closing_the_robot_leaves_the_plant_safe_and_close_is_idempotent() -> None:
    config = make_config()

    async def main() -> tuple[World, float]:
        loop = asyncio.get_running_loop()
        async with open_robot(config) as robot:
            assert isinstance(robot, SimRobot)
            await robot.servos.set_velocity(0.3, -0.3)
            await robot.prismatic.set_valve(8.0)
            await robot.vacuum.set(True)
            await asyncio.sleep(0.2)
            world = robot.world
            closed_at = loop.time()
        for device in robot.devices():
            await device.close()  # a second close does nothing
        await asyncio.sleep(0.5)
        world.advance_to(asyncio.get_running_loop().time())
        with pytest.raises(DriverError):
            await robot.servos.set_velocity(0.1, 0.1)
        return world, closed_at

    world, closed_at = clock.run(main(), realtime=False)
    # The close sent the safe state: the pulses stopped one link latency after it (a substep
    # of resolution), long before the board's watchdog would have acted.
    latency = config.sim.link.command_latency_s
    moving = [s.t_s for s in world.trace if s.pan_pulse_hz != 0.0 or s.tilt_pulse_hz != 0.0]
    assert closed_at + latency - config.sim.substep_s <= moving[-1] <= closed_at + latency
    soon = closed_at + 2 * latency
    after = [s for s in world.trace if s.t_s >= soon]
    assert all(s.vacuum_on is False for s in after)  # pick.vacuum.safe_state: off
    assert all(math.isnan(s.valve_volts) for s in after)  # the valve holds
    last = world.trace[-1]
    assert last.pan_shaft_rad_s == last.tilt_shaft_rad_s == 0.0
    assert world.carriage.speed_m_s == 0.0


def test_commands_are_clamped_to_the_arm_limits_as_on_the_serial_backend() -> None:
    config = make_config()
    arm = config.arm

    async def main() -> None:
        async with open_sim_robot(config) as robot:
            world = robot.world

            async def settle(seconds: float) -> None:
                """Wait, then bring the plant to now (commands act after the link latency)."""
                await asyncio.sleep(seconds)
                world.advance_to(asyncio.get_running_loop().time())

            # Past the joint limits (from the counter's zero, at home): the move stops at them.
            await robot.servos.move_to(arm.pan.min_rad - 0.3, arm.tilt.max_rad + 0.3)
            await settle(0.1)
            while not (world.pan.is_idle() and world.tilt.is_idle()):
                await settle(0.05)
            reading = await robot.counter.read()
            assert (reading.pan_counts, reading.tilt_counts) == (
                joint_counts(arm.pan.min_rad, arm.pan),
                joint_counts(arm.tilt.max_rad, arm.tilt),
            )
            # Too fast: capped at the joints' velocity limit, in whole steps/s.
            await robot.servos.set_velocity(100.0, -100.0)
            await settle(0.01)
            pan_cap = round(arm.pan.max_velocity_rad_s * arm.pan.counts_per_rad)
            assert world.pan.commanded_hz == pan_cap
            assert world.tilt.commanded_hz == steps_per_s(-100.0, arm.tilt, arm.max_step_rate_hz)
            await robot.servos.stop()
            # Beyond the stroke: the set-point sent is the stroke's end, and it ends there.
            await robot.prismatic.set_target(arm.prismatic.max_m + 5.0)
            await settle(0.01)
            assert world.carriage.setpoint_m == arm.prismatic.max_m
            await settle(3.0)
            assert world.carriage.position_m == pytest.approx(arm.prismatic.max_m, abs=0.01)
            await robot.prismatic.set_target(arm.prismatic.min_m - 1.0)
            await settle(0.01)
            assert world.carriage.setpoint_m == arm.prismatic.min_m
            # A raw valve command outside the PI's output range.
            await robot.prismatic.set_valve(50.0)
            await settle(0.01)
            assert world.carriage.volts == arm.prismatic.pi.output_max_v
            await robot.prismatic.set_valve(-50.0)
            await settle(0.01)
            assert world.carriage.volts == arm.prismatic.pi.output_min_v

    clock.run(main(), realtime=False)


def test_readings_are_stamped_when_sampled_and_arrive_after_the_read_latency() -> None:
    config = make_config()

    async def main() -> None:
        loop = asyncio.get_running_loop()
        async with open_sim_robot(config) as robot:
            await asyncio.sleep(0.1)
            t0 = loop.time()
            reading = await robot.counter.read()
            assert reading.stamp_s == t0
            assert loop.time() - t0 == pytest.approx(config.sim.link.read_latency_s)
            await robot.servos.set_velocity(0.5, 0.0)
            await asyncio.sleep(0.2)
            await robot.counter.zero()
            assert (await robot.counter.read()).pan_counts < 10

    clock.run(main(), realtime=False)


def test_sensors_that_are_not_fitted_say_so() -> None:
    config = make_config(
        "arm: {prismatic: {transducer_fitted: false}}\n"
        "pick: {vacuum: {pressure_sensor_fitted: false}}\n"
    )

    async def main() -> None:
        world = World(config, start_s=asyncio.get_running_loop().time())
        async with SimPrismatic(world, config) as axis, SimVacuum(world, config) as vacuum:
            assert not axis.has_transducer
            assert not vacuum.has_pressure_sensor
            with pytest.raises(NotFitted):
                await axis.read_position()
            with pytest.raises(NotFitted):
                await vacuum.read_pressure()

    clock.run(main(), realtime=False)


def test_a_transducer_reading_off_the_stroke_is_a_sensor_fault() -> None:
    config = make_config()

    async def main() -> None:
        world = World(config, start_s=asyncio.get_running_loop().time())
        async with SimPrismatic(world, config) as axis:
            world.carriage.position_m = 0.7  # a broken magnet reads past the end
            with pytest.raises(SensorFault, match="outside the stroke"):
                await axis.read_position()

    clock.run(main(), realtime=False)


def test_a_device_used_before_open_refuses() -> None:
    config = make_config()

    async def main() -> None:
        world = World(config)
        with pytest.raises(DriverError, match="before open"):
            await SimCounter(world, config).read()

    clock.run(main(), realtime=False)


def test_the_platform_moves_on_to_a_new_tree() -> None:
    config = make_config()

    async def main() -> None:
        loop = asyncio.get_running_loop()
        async with open_sim_robot(config) as robot:
            before = {a.apple_id for a in robot.world.scene.apples}
            assert robot.platform is not None
            t0 = loop.time()
            await robot.platform.advance()
            assert loop.time() - t0 == pytest.approx(config.sim.platform_move_s)
            after = {a.apple_id for a in robot.world.scene.apples}
            assert after
            assert not (before & after)

    clock.run(main(), realtime=False)


def test_the_sim_backend_refuses_a_camera_it_cannot_drive() -> None:
    config = make_config("camera: {kind: realsense}\n")

    async def main() -> None:
        async with open_robot(config):
            pass

    with pytest.raises(ConfigError, match=r"camera\.kind: 'realsense' cannot be used") as caught:
        clock.run(main(), realtime=False)
    assert len(caught.value.errors) == 1
