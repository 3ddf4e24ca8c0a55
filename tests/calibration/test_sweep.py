"""The calibration's sweep on the simulated robot, as the session's command.

Until the synthetic camera draws the marker, the finder here measures it from the plant's
truth: the true joints through the plant's own chain, imaged by a "true" camera a few
millimetres and tenths of a degree off the configured one, plus pixel noise. The solver gets
the robot's joint readings (the counter, with the plant's backlash and quantisation), not the
truth."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from harvestd import clock
from harvestd.calibration.model import corners_in_tube
from harvestd.calibration.poses import calibration_poses
from harvestd.calibration.sweep import MarkerFinder, Sweep
from harvestd.cli import main
from harvestd.cli.calibrate_cmd import solve_sweep
from harvestd.config import HarvestdConfig
from harvestd.config.camera import ExtrinsicsConfig
from harvestd.drivers import Frame, open_robot
from harvestd.drivers.sim.backend import SimRobot
from harvestd.drivers.sim.geometry import ArmChain, CameraGeometry
from harvestd.drivers.sim.world import World
from harvestd.errors import NotReady
from harvestd.planner import Sighting
from harvestd.session import PickSession
from tests.calibration.synthetic import perturbed

CONFIG = HarvestdConfig()


async def _no_apples(frame: Frame) -> list[Sighting]:
    return []


def _truth_finder(
    world: World, camera: ExtrinsicsConfig, marker_m: tuple[float, float, float], seed: int
) -> MarkerFinder:
    chain = ArmChain.from_config(CONFIG.arm)
    geometry = CameraGeometry(CONFIG.camera.model_copy(update={"extrinsics": camera}))
    rng = np.random.default_rng(seed)
    tube = corners_in_tube(marker_m, CONFIG.marker.size_m)

    def find(frame: Frame) -> np.ndarray:
        frame_of_tube = chain.mouth_frame(*world.joint_truth())
        corners = tube @ frame_of_tube[:3, :3].T + frame_of_tube[:3, 3]
        pixels = np.array([geometry.pixel(p) for p in geometry.to_optical(corners)])
        return pixels + rng.normal(0.0, 0.3, pixels.shape)

    return find


async def _sweep(camera: ExtrinsicsConfig, marker_m: tuple[float, float, float]) -> Sweep:
    async with open_robot(CONFIG) as robot:
        assert isinstance(robot, SimRobot)
        session = PickSession(CONFIG, robot, _no_apples)
        async with session:
            await session.home()
            result = await session.calibrate(
                calibration_poses(CONFIG), _truth_finder(robot.world, camera, marker_m, 1)
            )
            assert session.state == "idle"
            home = robot.world.joint_truth()
            assert abs(home.pan_rad) < 5e-3  # backlash
            assert abs(home.tilt_rad) < 5e-3
            return result


def test_a_sweep_on_the_simulated_robot_recovers_the_camera() -> None:
    rng = np.random.default_rng(11)
    camera = perturbed(CONFIG.camera.extrinsics, rng)
    m = CONFIG.marker
    marker = (m.x_m + 0.004, m.y_m - 0.003, m.z_m + 0.002)
    result = clock.run(_sweep(camera, marker), realtime=False)
    assert result.missed == []
    assert result.seen_at == list(range(1, 13))
    solution = solve_sweep(CONFIG, result)
    e = solution.extrinsics
    error_mm = math.dist((e.x_m, e.y_m, e.z_m), (camera.x_m, camera.y_m, camera.z_m)) * 1e3
    start_mm = (
        math.dist(
            (
                CONFIG.camera.extrinsics.x_m,
                CONFIG.camera.extrinsics.y_m,
                CONFIG.camera.extrinsics.z_m,
            ),
            (camera.x_m, camera.y_m, camera.z_m),
        )
        * 1e3
    )
    # The corners fit to the noise once solved; the angles are recovered. The position is held
    # back by the joint readings' own error (the carriage reads ~1 mm off, pan/tilt carry the
    # backlash): here it stays within 5 mm, not the 1 mm of exact readings (test_solve.py).
    assert solution.start_rms_px > 5.0
    assert solution.rms_px < 0.8
    assert start_mm > 2.0
    assert error_mm <= 5.0
    assert abs(e.pitch_deg - camera.pitch_deg) <= 0.2
    assert abs(e.yaw_deg - camera.yaw_deg) <= 0.2
    assert abs(e.roll_deg - camera.roll_deg) <= 0.2


def test_an_unhomed_or_faulted_session_does_not_move_for_a_calibration() -> None:
    async def attempt() -> None:
        async with open_robot(CONFIG) as robot:
            assert isinstance(robot, SimRobot)
            session = PickSession(CONFIG, robot, _no_apples)
            find = _truth_finder(robot.world, CONFIG.camera.extrinsics, (0.0, 0.0, 0.0), 0)
            async with session:
                before = robot.world.joint_truth()
                with pytest.raises(NotReady, match="state is unhomed"):
                    await session.calibrate(calibration_poses(CONFIG), find)
                await session.home()
                await session.estop("test")
                with pytest.raises(NotReady, match="faulted"):
                    await session.calibrate(calibration_poses(CONFIG), find)
                assert robot.world.joint_truth() == pytest.approx(before, abs=1e-6)

    clock.run(attempt(), realtime=False)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--poses", "0"], "--poses"),
        (["--poses", "x"], "--poses"),
    ],
)
def test_bad_arguments_are_refused(
    argv: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as info:
        main(["calibrate", *argv])
    assert info.value.code == 2
    assert message in capsys.readouterr().err


def test_more_poses_than_the_workspace_holds_is_a_config_error(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    config = tmp_path / "c.yaml"
    config.write_text("calibration:\n  image_margin_px: 340.0\n")
    assert main(["calibrate", "--config", str(config), "--poses", "90"]) == 2
    assert "calibration.poses: 90 poses asked for, but only" in capsys.readouterr().err
