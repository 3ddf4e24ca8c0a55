"""The calibration on the simulated robot, end to end: the synthetic camera draws the marker
plate where the plant's chain puts it, seen from the camera's true pose (the configured one
plus the seeded extrinsics error, ``sim.disturbances.camera_extrinsics``); the session's marker
finder finds it in the rendered frames; the solver gets the robot's joint readings (the
counter corrected for the backlash, the carriage transducer), not the truth."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from harvestd import clock
from harvestd.calibration.poses import calibration_poses
from harvestd.calibration.result import pose_error
from harvestd.cli import main
from harvestd.cli.calibrate_cmd import EXIT_REFUSED, calibrate
from harvestd.config import HarvestdConfig
from harvestd.config.loader import load_config
from harvestd.drivers import Frame, open_robot
from harvestd.drivers.sim.backend import SimRobot
from harvestd.drivers.sim.world import World
from harvestd.errors import NotReady
from harvestd.perception.marker import MarkerNotSeen, MarkerResult
from harvestd.planner import Sighting
from harvestd.session import PickSession
from tests.cli.json_docs import emitted, undocumented

CONFIG = HarvestdConfig()


async def _no_apples(frame: Frame) -> list[Sighting]:
    return []


async def _never_seen(frame: Frame) -> MarkerResult:
    return MarkerNotSeen("a finder that never sees the marker")


def test_calibrating_the_simulated_robot_recovers_the_seeded_camera_pose(tmp_path: Path) -> None:
    out = tmp_path / "calibration.yaml"
    code, report, sweep = calibrate(CONFIG, out)
    assert code == 0, report["refused"]
    assert sweep is not None
    assert report["seen"] >= CONFIG.calibration.min_poses_seen
    assert report["final_state"] == "idle"
    # The camera's true pose of this seed, from a fresh world (the draw depends on the seed
    # alone); the robot's configuration laid over with the file the calibration wrote.
    true = World(CONFIG).camera_extrinsics
    robot = tmp_path / "robot.yaml"
    robot.write_text("include: [calibration.yaml]\n")
    included = load_config(robot)
    calibrated = included.camera.extrinsics
    assert World(included).camera_extrinsics == true  # the simulated camera stays put
    before = pose_error(CONFIG.camera.extrinsics, true)
    after = pose_error(calibrated, true)
    assert before["position_mm"] > 2.0  # the seeded error is there to be recovered
    assert after["position_mm"] <= 1.0
    assert after["angle_deg"] <= 0.2
    assert report["true_error"]["solved"] == pytest.approx(after, abs=1e-3)  # file rounding
    assert undocumented(emitted(report), "`harvestd calibrate --json`") == []


def test_a_sweep_that_never_sees_the_marker_is_refused_and_homes() -> None:
    async def attempt() -> tuple[int, int, float]:
        async with open_robot(CONFIG) as robot:
            assert isinstance(robot, SimRobot)
            session = PickSession(CONFIG, robot, _no_apples, find_marker=_never_seen)
            async with session:
                await session.home()
                result = await session.calibrate(calibration_poses(CONFIG)[:3])
                assert session.state == "idle"
                home = robot.world.joint_truth()
                return len(result.observations), len(result.missed), abs(home.pan_rad)

    seen, missed, pan = clock.run(attempt(), realtime=False)
    assert (seen, missed) == (0, 3)
    assert pan < 5e-3  # home again (backlash)


def test_an_unhomed_faulted_or_blind_session_does_not_move_for_a_calibration() -> None:
    async def attempt() -> None:
        async with open_robot(CONFIG) as robot:
            assert isinstance(robot, SimRobot)
            poses = calibration_poses(CONFIG)
            blind = PickSession(CONFIG, robot, _no_apples)
            async with blind:
                await blind.home()
                before = robot.world.joint_truth()
                with pytest.raises(NotReady, match="no marker finder"):
                    await blind.calibrate(poses)
                assert robot.world.joint_truth() == pytest.approx(before, abs=1e-6)
        async with open_robot(CONFIG) as robot:
            assert isinstance(robot, SimRobot)
            session = PickSession(CONFIG, robot, _no_apples, find_marker=_never_seen)
            async with session:
                before = robot.world.joint_truth()
                with pytest.raises(NotReady, match="state is unhomed"):
                    await session.calibrate(poses)
                await session.home()
                await session.estop("test")
                with pytest.raises(NotReady, match="faulted"):
                    await session.calibrate(poses)
                assert robot.world.joint_truth() == pytest.approx(before, abs=1e-6)

    clock.run(attempt(), realtime=False)


def test_no_marker_fitted_is_a_config_error_before_anything_moves(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    config = tmp_path / "c.yaml"
    config.write_text("marker:\n  fitted: false\n")
    assert main(["calibrate", "--config", str(config)]) == 2
    assert "marker.fitted: false" in capsys.readouterr().err
    assert not (tmp_path / "calibration.yaml").exists()


def test_a_refused_solution_writes_nothing(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    config = tmp_path / "c.yaml"
    config.write_text("calibration:\n  poses: 6\n  min_poses_seen: 3\n  max_rms_px: 0.01\n")
    assert main(["calibrate", "--config", str(config), "--json"]) == EXIT_REFUSED
    report = json.loads(capsys.readouterr().out)
    assert "calibration.max_rms_px" in report["refused"]
    assert report["written"] is None
    assert report["solution"]["rms_px"] > 0.01
    assert not (tmp_path / "calibration.yaml").exists()
    assert undocumented(emitted(report), "`harvestd calibrate --json`") == []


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
