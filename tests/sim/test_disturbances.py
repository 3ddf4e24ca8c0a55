"""The seeded disturbances (docs/simulation.md, Disturbances): each does what it says at its
documented size, each switches off, and ``sim.disturbances.enabled: false`` turns all off."""

from __future__ import annotations

import asyncio
import itertools
import statistics

import numpy as np
import pytest
from sim_helpers import make_config, quiet_world

from harvestd import clock
from harvestd.carriage import Carriage as HostCarriage
from harvestd.carriage import OverrunTable
from harvestd.config import HarvestdConfig
from harvestd.config.sim import DisturbancesConfig, SchedulerSimConfig
from harvestd.control.loop import Ticker
from harvestd.drivers.sim.backend import SimRobot, open_sim_robot
from harvestd.drivers.sim.camera import SimCamera
from harvestd.drivers.sim.carriage import Carriage
from harvestd.drivers.sim.devices import HostLink
from harvestd.drivers.sim.geometry import CameraGeometry
from harvestd.drivers.sim.scene import Apple
from harvestd.drivers.sim.scheduler import WakeJitter, lateness_s
from harvestd.drivers.sim.truth import WorldTruth
from harvestd.drivers.sim.world import World
from harvestd.feedback import Feedback

OFF = "sim: {disturbances: {enabled: false}}\n"


def _pct(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), 100.0 * q))


# --- the switchboard ---------------------------------------------------------------------------


def test_every_disturbance_is_on_by_default_and_enabled_false_turns_all_off() -> None:
    names = [n for n in DisturbancesConfig.model_fields if n != "enabled"]
    assert names
    assert all(DisturbancesConfig().on(n) for n in names)
    assert not any(DisturbancesConfig(enabled=False).on(n) for n in names)
    assert not DisturbancesConfig(wake_jitter=False).on("wake_jitter")
    assert DisturbancesConfig(wake_jitter=False).on("link_jitter")
    with pytest.raises(ValueError, match="no disturbance named 'jitter'"):
        DisturbancesConfig().on("jitter")


# --- wake-up jitter ----------------------------------------------------------------------------


def test_the_lateness_distribution_has_the_documented_percentiles() -> None:
    config = SchedulerSimConfig()
    rng = np.random.default_rng(3)
    draws = [lateness_s(config, rng) for _ in range(50_000)]
    assert min(draws) >= config.floor_s
    assert _pct(draws, 0.5) == pytest.approx(0.05e-3, abs=0.01e-3)  # docs: p50 0.05 ms
    assert _pct(draws, 0.99) == pytest.approx(0.2e-3, abs=0.05e-3)  # docs: p99 0.2 ms
    spikes = sum(1 for d in draws if d > 1.0e-3)
    assert 0.3 * config.spike_probability < spikes / len(draws) < config.spike_probability


async def _ticker_lateness(config: HarvestdConfig, ticks: int) -> list[float]:
    async with open_sim_robot(config), Ticker(0.005, 10) as ticker:
        for _ in range(ticks):
            await ticker.next()
    return ticker.stats.lateness_s


def test_the_control_loop_wakes_late_on_virtual_time_by_the_seeded_jitter() -> None:
    late = clock.run(_ticker_lateness(make_config(), 2000), realtime=False)
    again = clock.run(_ticker_lateness(make_config(), 2000), realtime=False)
    other = clock.run(_ticker_lateness(make_config("sim: {seed: 2}\n"), 2000), realtime=False)
    # the virtual clock keeps whole microseconds: the lateness is the draw to 1 us.
    assert min(late) >= SchedulerSimConfig().floor_s - 1e-6
    assert _pct(late, 0.5) == pytest.approx(0.05e-3, abs=0.015e-3)
    assert 0.1e-3 < _pct(late, 0.99) < 0.5e-3
    assert late == again  # seeded
    assert late != other
    perfect = clock.run(_ticker_lateness(make_config(OFF), 200), realtime=False)
    assert max(perfect) < 1e-9  # on its deadline (to float rounding)


def test_jitter_is_refused_on_a_wall_clock_loop_and_gone_after_the_robot_closes() -> None:
    jitter = WakeJitter(SchedulerSimConfig(), np.random.default_rng(1))

    async def on_the_wall_clock() -> None:
        with jitter.installed(asyncio.get_running_loop()):
            pass

    with pytest.raises(ValueError, match="virtual-time loop only"):
        clock.run(on_the_wall_clock(), realtime=True)

    async def after_close() -> float:
        loop = asyncio.get_running_loop()
        async with open_sim_robot(make_config()):
            assert "call_at" in vars(loop)
        assert "call_at" not in vars(loop)
        t0 = loop.time()
        await asyncio.sleep(0.01)
        return loop.time() - t0

    assert clock.run(after_close(), realtime=False) == pytest.approx(0.01, abs=1e-9)


# --- the link's latency spread -------------------------------------------------------------


def _delays(config: HarvestdConfig, commands: int) -> list[tuple[int, float, float]]:
    """(index, written, acted) of ``commands`` frames written 0.5 ms apart on one line."""
    world = World(config)
    world.pulse_board.set_watchdog_ms(1.0e9)
    line = HostLink(world, config)
    acted: list[tuple[int, float]] = []
    for i in range(commands):
        written = i * 0.0005
        world.advance_to(written)
        line.send(written, lambda i=i: acted.append((i, world.now_s)))
    world.advance_to(commands * 0.0005 + 0.1)
    return [(i, j * 0.0005, t) for (i, t), j in zip(acted, range(commands), strict=True)]


def test_commands_take_a_seeded_spread_of_latency_and_never_overtake_each_other() -> None:
    config = make_config()
    link = config.sim.link
    dt = config.sim.substep_s
    acts = _delays(config, 400)
    assert [i for i, _, _ in acts] == list(range(400))  # in the order written
    delays = [acted - i * 0.0005 for i, _, acted in acts]
    assert min(delays) >= link.command_latency_s - 1e-9
    assert max(delays) <= link.command_latency_s + link.command_latency_spread_s + dt + 1e-9
    assert max(delays) - min(delays) > 0.5 * link.command_latency_spread_s
    assert _delays(config, 400) == acts  # seeded
    fixed = {round(acted - i * 0.0005, 9) for i, _, acted in _delays(make_config(OFF), 400)}
    assert max(fixed) <= link.command_latency_s + dt  # one latency, to the next substep
    assert min(fixed) >= link.command_latency_s - 1e-9


# --- the camera's frames ----------------------------------------------------------------------


async def _captures(config: HarvestdConfig, n: int) -> tuple[list[tuple[float, float, float]], int]:
    """(asked, stamp, returned) loop times of ``n`` captures, and the frames dropped."""
    loop = asyncio.get_running_loop()
    out = []
    async with open_sim_robot(config) as robot:
        robot.world.replace_apples([])
        camera = robot.camera
        assert isinstance(camera, SimCamera)
        for _ in range(n):
            asked = loop.time()
            frame = await camera.capture()
            out.append((asked, frame.stamp_s, loop.time()))
            await asyncio.sleep(0.004)
        return out, camera.dropped


SMALL = (  # a small picture: these tests are about timing
    "camera: {intrinsics: {width_px: 64, height_px: 48, fx_px: 46, fy_px: 46, cx_px: 32, "
    "cy_px: 24}}\n"
)


def test_frames_are_stamped_when_exposed_arrive_late_and_some_are_dropped() -> None:
    config = make_config(SMALL)
    cam = config.sim.camera
    period = 1.0 / config.camera.fps
    shots, dropped = clock.run(_captures(config, 300), realtime=False)
    stamps = [stamp for _, stamp, _ in shots]
    # Exposures on the camera's own grid, never before the capture was asked for.
    phase = stamps[0] % period
    assert all(abs((s - phase) / period - round((s - phase) / period)) < 1e-3 for s in stamps)
    assert all(stamp >= asked - 1e-9 for asked, stamp, _ in shots)
    # Delivered at least the readout latency after the exposure, some much later.
    lates = [back - stamp for _, stamp, back in shots]
    assert min(lates) >= cam.frame_latency_s - 1e-9
    assert statistics.mean(lates) == pytest.approx(cam.frame_latency_s + cam.late_mean_s, abs=0.003)
    # About drop_probability of them lost: the capture took a frame period more.
    assert 0.3 * cam.drop_probability * 300 <= dropped <= 3.0 * cam.drop_probability * 300
    skipped = sum(1 for asked, stamp, _ in shots if stamp - asked > period + 1e-6)
    assert skipped == dropped

    still, none = clock.run(_captures(make_config(SMALL + OFF), 20), realtime=False)
    assert none == 0
    assert all(asked == stamp == back for asked, stamp, back in still)


# --- the camera's calibration error -----------------------------------------------------------


def test_the_camera_renders_from_its_true_pose_not_the_configured_one() -> None:
    config = make_config()
    world = World(config)
    true, configured = world.camera_extrinsics, config.camera.extrinsics
    moved = [abs(getattr(true, f) - getattr(configured, f)) for f in ("x_m", "y_m", "z_m")]
    turned = [
        abs(getattr(true, f) - getattr(configured, f)) for f in ("roll_deg", "pitch_deg", "yaw_deg")
    ]
    # One seeded draw of sigma 3 mm and 0.3 deg per axis: off, but by no more than ~4 sigma.
    assert 0.0 < max(moved) <= 4 * config.sim.camera.extrinsics_sigma_m
    assert 0.0 < max(turned) <= 4 * config.sim.camera.extrinsics_sigma_deg
    assert WorldTruth(world).camera_extrinsics() == true
    assert World(make_config("sim: {seed: 2}\n")).camera_extrinsics != true

    apple = Apple(0, np.array([1.0, 0.1, 0.0]), 0.04, (200, 30, 30))
    world.replace_apples([apple])
    camera = SimCamera(world, config)

    async def shoot() -> None:
        async with camera:
            await camera.capture()

    clock.run(shoot(), realtime=False)
    (seen,) = camera.last_truth
    cam = config.camera

    def projected(extrinsics: object) -> tuple[float, float]:
        geometry = CameraGeometry(cam.model_copy(update={"extrinsics": extrinsics}))
        return geometry.pixel(geometry.to_optical(apple.centre_m))

    assert seen.centre_px == pytest.approx(projected(true), abs=1e-6)
    assert max(abs(a - b) for a, b in zip(seen.centre_px, projected(configured), strict=True)) > 0.5

    assert World(make_config(OFF)).camera_extrinsics == configured
    assert (
        World(make_config("sim: {disturbances: {camera_extrinsics: false}}\n")).camera_extrinsics
        == configured
    )


# --- the carriage's overrun -------------------------------------------------------------------


def _stop_past(travel_m: float, *, travel_overrun: bool) -> float:
    """How far past a set-point ``travel_m`` from rest the S2 stops (no spread), m."""
    cfg = make_config().sim.carriage.model_copy(update={"s2_overrun_spread_m": 0.0})
    plant = Carriage(cfg, 0.0, 0.61, np.random.default_rng(0), travel_overrun=travel_overrun)
    plant.set_setpoint(travel_m)
    plant.run(2500, 0.001, [])
    assert plant.speed_m_s == 0.0
    return plant.position_m - travel_m


def test_the_s2_overruns_a_long_leg_more_than_a_short_one() -> None:
    travels = (0.01, 0.02, 0.05, 0.1, 0.2, 0.3)
    past = [_stop_past(t, travel_overrun=True) for t in travels]
    assert all(b > a - 1e-6 for a, b in itertools.pairwise(past))  # grows ...
    assert past[-1] == pytest.approx(past[-2], abs=1e-4)  # ... until full speed
    assert past[-1] - past[0] > 0.003
    # The paper's 0.111 / 0.208 / 0.311 m for 0.1 / 0.2 / 0.3 m: about 1 cm past, never short.
    assert all(0.006 <= p <= 0.014 for p in past[3:])
    # Switched off, every leg overruns as a full-speed one.
    flat = [_stop_past(t, travel_overrun=False) for t in travels]
    assert max(flat) - min(flat) < 0.001
    assert flat[0] == pytest.approx(past[-1], abs=0.001)
    assert quiet_world(OFF).carriage.travel_overrun is False


def test_the_overrun_table_learns_per_band_of_travel() -> None:
    table = OverrunTable(prior_m=0.010, bound_m=0.05)
    assert table.overrun_m(0.3) == 0.010  # nothing learnt: the prior
    table.learn(-0.25, 0.011)  # a long leg, either direction
    assert table.overrun_m(0.01) == 0.011  # the nearest learnt band
    table.learn(0.015, 0.006)
    assert table.overrun_m(-0.012) == 0.006
    assert table.overrun_m(0.3) == 0.011
    assert table.overrun_m(0.04) == 0.006  # nearest: the short band (a tie goes shorter)
    table.learn(0.3, 0.2)
    assert table.overrun_m(0.3) == 0.05  # clamped to the bound
    table.forget()
    assert table.overrun_m(0.3) == 0.010


def test_the_overrun_table_averages_a_bands_latest_legs() -> None:
    table = OverrunTable(prior_m=0.010, bound_m=0.05, legs=3)
    for overrun in (0.020, 0.008, 0.011, 0.014):  # the first falls out of the window
        table.learn(0.3, overrun)
    assert table.overrun_m(0.3) == pytest.approx((0.008 + 0.011 + 0.014) / 3)
    table.learn(0.015, 0.004)  # another band keeps its own legs
    assert table.overrun_m(0.01) == pytest.approx(0.004)
    assert table.overrun_m(0.3) == pytest.approx(0.011)
    with pytest.raises(ValueError, match="legs"):
        OverrunTable(prior_m=0.010, bound_m=0.05, legs=0)


def test_the_host_lands_short_and_long_moves_within_tolerance() -> None:
    config = make_config()
    tolerance = config.control.prismatic_tolerance_m
    targets = (0.30, 0.32, 0.05, 0.06, 0.45, 0.44, 0.10, 0.50)

    async def main() -> list[tuple[float, float]]:
        out = []
        async with open_sim_robot(config) as robot:
            assert isinstance(robot, SimRobot)
            feedback = Feedback(config, robot)
            carriage = HostCarriage(config, robot, feedback)
            for target in targets:
                await carriage.move(target, timeout_s=5.0)
                await asyncio.sleep(0.3)
                out.append((target, robot.world.joint_truth().prismatic_m))
        return out

    for target, true in clock.run(main(), realtime=False):
        assert abs(true - target) <= tolerance + 0.0015  # + what a BTL6 reading may be off
