"""``harvestd calibrate``: the camera's extrinsics (and the marker's offset) from the marker seen
at poses spread over the workspace; refused or written to the calibration file."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any, NamedTuple

from harvestd import clock
from harvestd.calibration.poses import calibration_poses
from harvestd.calibration.result import pose_error, result_yaml, solution_json, write_result
from harvestd.calibration.solve import CalibrationRefused, Solution, solve
from harvestd.calibration.sweep import Sweep
from harvestd.cli.common import (
    EXIT_FAULT,
    EXIT_OK,
    add_config_option,
    add_json_option,
    at_least_one,
    config_from,
    print_json,
)
from harvestd.config import HarvestdConfig
from harvestd.config.camera import ExtrinsicsConfig
from harvestd.config.overrides import with_overrides
from harvestd.control.kinematics import ArmModel, Joints
from harvestd.drivers import Frame, open_robot
from harvestd.drivers.sim.truth import plant_truth
from harvestd.errors import ConfigError, Fault
from harvestd.perception.geometry import intrinsics_from_config
from harvestd.planner import Sighting
from harvestd.session import PickSession
from harvestd.vision import PerceptionRunner

EXIT_REFUSED = 6  # the solution did not meet the calibration's limits; nothing written


def register(sub: Any) -> None:
    p: argparse.ArgumentParser = sub.add_parser(
        "calibrate",
        help="calibrate the camera's extrinsics from the end-effector's marker",
        description="Home the arm, move it through poses spread over the workspace (within "
        "the joint limits less calibration's margins), find the marker in frames taken at "
        "rest at each, and solve the camera's extrinsics (and, with calibration.solve_marker, the "
        "marker's offset on the tube). "
        "A solution that breaks a calibration: limit is refused (exit 6, nothing written); "
        "else it is written to calibration.output, which the robot's configuration includes. "
        "Runs the configured robot itself (stop the daemon first); on the simulated robot, "
        "on virtual time. Exit 4 if a fault ended the sweep.",
    )
    add_config_option(p)
    p.add_argument(
        "--poses", type=at_least_one, metavar="N", help="poses to visit (default: config)"
    )
    p.add_argument("--output", metavar="FILE", help="where to write (default: calibration.output)")
    p.add_argument("--preview", action="store_true", help="solve and report, but write nothing")
    add_json_option(p)
    p.set_defaults(func=_calibrate)


def output_path(args: argparse.Namespace, config: HarvestdConfig) -> Path:
    """``--output``, else ``calibration.output`` beside the configuration file."""
    if args.output is not None:
        return Path(args.output)
    base = Path(args.config).parent if getattr(args, "config", None) else Path.cwd()
    return base / config.calibration.output


async def _no_apples(frame: Frame) -> list[Sighting]:
    return []  # a calibration looks for the marker, not for apples


class SweepRun(NamedTuple):
    """A sweep on the configured robot: what it saw (None if a fault ended it), the final
    state, the fault, and the camera's true pose if the robot is simulated (else None)."""

    sweep: Sweep | None
    state: str
    fault: str | None
    true_extrinsics: ExtrinsicsConfig | None


async def run_sweep(config: HarvestdConfig, poses: list[Joints]) -> SweepRun:
    """Home and sweep on the configured robot, the marker found by the perception's finder
    (``PerceptionRunner.find_marker``)."""
    async with open_robot(config) as robot, PerceptionRunner(config) as locate:
        truth = plant_truth(robot)
        true = truth.camera_extrinsics() if truth is not None else None
        session = PickSession(config, robot, _no_apples, find_marker=locate.find_marker)
        async with session:
            try:
                await session.home()
                return SweepRun(await session.calibrate(poses), session.state, None, true)
            except Fault as exc:
                return SweepRun(None, session.state, exc.reason, true)


def solve_sweep(config: HarvestdConfig, result: Sweep) -> Solution:
    """The solution of ``result``'s observations; ``CalibrationRefused`` if it is poor."""
    return solve(
        ArmModel.from_config(config.arm).links,
        intrinsics_from_config(config.camera.intrinsics),
        config.camera.extrinsics,
        config.marker,
        result.observations,
        config.calibration,
    )


def _calibrate(args: argparse.Namespace) -> int:
    config = config_from(args)
    if args.poses is not None:
        config = with_overrides(config, {"calibration": {"poses": args.poses}})
    code, report, result = calibrate(config, output_path(args, config), preview=args.preview)
    if args.json:
        print_json(report)
    else:
        print(format_report(report, result))
    return code


def calibrate(
    config: HarvestdConfig, out: Path, preview: bool = False
) -> tuple[int, dict[str, Any], Sweep | None]:
    """Sweep, solve, and (unless ``preview`` or refused) write ``out``: (the exit code, the
    report of ``harvestd calibrate --json``, the sweep). ``ConfigError`` before anything moves
    if no marker is fitted or the workspace holds too few safe poses."""
    if not config.marker.fitted:
        raise ConfigError(["marker.fitted: false: calibration needs the end-effector's marker"])
    poses = calibration_poses(config)
    realtime = config.drivers.kind == "serial" or config.sim.realtime
    run = clock.run(run_sweep(config, poses), realtime=realtime)
    result, true = run.sweep, run.true_extrinsics
    report: dict[str, Any] = {
        "poses": len(poses),
        "seen": len(result.seen_at) if result else 0,
        "missed": result.missed if result else [],
        "final_state": run.state,
        "fault": run.fault,
        "refused": None,
        "written": None,
        "solution": None,
        "true_error": None,
    }
    code = EXIT_OK
    solution: Solution | None = None
    if result is None:
        code = EXIT_FAULT
    else:
        try:
            solution = solve_sweep(config, result)
        except CalibrationRefused as exc:
            report["refused"] = exc.reason
            solution = exc.solution
            code = EXIT_REFUSED
        else:
            if not preview:
                mount = config.sim.camera.mount or config.camera.extrinsics
                text = result_yaml(
                    solution, f"{len(result.seen_at)} poses seen", mount if true else None
                )
                write_result(out, text)
                report["written"] = str(out)
    if solution is not None:
        report["solution"] = solution_json(solution, config.camera.extrinsics)
    if true is not None:
        report["true_error"] = {
            "configured": pose_error(config.camera.extrinsics, true),
            "solved": pose_error(solution.extrinsics, true) if solution is not None else None,
        }
    return code, report, result


def format_report(r: dict[str, Any], result: Sweep | None) -> str:
    """The report as a small table for a person."""
    rows = [
        (
            "poses seen",
            f"{r['seen']} of {r['poses']}" + (f" (missed {r['missed']})" if r["missed"] else ""),
        )
    ]
    s = r["solution"]
    if s is not None:
        e, c = s["extrinsics"], s["change"]
        rows += [
            ("camera x, y, z", "{:.4f}, {:.4f}, {:.4f} m".format(e["x_m"], e["y_m"], e["z_m"])),
            ("  change", "{:+.2f}, {:+.2f}, {:+.2f} mm".format(*c["position_mm"])),
            (
                "camera roll, pitch, yaw",
                "{:.3f}, {:.3f}, {:.3f} deg".format(e["roll_deg"], e["pitch_deg"], e["yaw_deg"]),
            ),
            ("  change", "{:+.3f}, {:+.3f}, {:+.3f} deg".format(*c["angles_deg"])),
            ("1-sigma position", "{:.2f}, {:.2f}, {:.2f} mm".format(*s["sigma_position_mm"])),
            ("1-sigma angles", "{:.3f}, {:.3f}, {:.3f} deg".format(*s["sigma_angles_deg"])),
            (
                "marker on the tube",
                "{:.4f}, {:.4f}, {:.4f} m".format(*s["marker_m"])
                + ("" if s["marker_solved"] else " (held)"),
            ),
            (
                "corner RMS",
                f"{s['rms_px']:.3f} px, {s['rms_mm']:.2f} mm "
                f"(configured: {s['start_rms_px']:.2f} px)",
            ),
        ]
        if result is not None:
            rows += [
                (f"  pose {n}", f"{px:.3f} px, {mm:.2f} mm")
                for n, px, mm in zip(
                    result.seen_at, s["pose_rms_px"], s["pose_rms_mm"], strict=True
                )
            ]
    t = r["true_error"]
    if t is not None:
        rows += [
            (
                f"true error, {name}",
                "{position_mm:.2f} mm, {angle_deg:.3f} deg".format(**t[name]),
            )
            for name in ("configured", "solved")
            if t[name] is not None
        ]
    rows += [
        ("final state", r["final_state"]),
        ("fault", r["fault"] or "none"),
        ("refused", r["refused"] or "no"),
        ("written", r["written"] or "nothing"),
    ]
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k.ljust(width)}  {v}".rstrip() for k, v in rows)
