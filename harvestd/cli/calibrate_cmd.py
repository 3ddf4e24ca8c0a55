"""``harvestd calibrate``: the camera's extrinsics (and the marker's offset) from the marker seen
at poses spread over the workspace; refused or written to the calibration file."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from harvestd import clock
from harvestd.calibration.finder import marker_finder
from harvestd.calibration.poses import calibration_poses
from harvestd.calibration.result import result_yaml, solution_json, write_result
from harvestd.calibration.solve import CalibrationRefused, Solution, solve
from harvestd.calibration.sweep import MarkerFinder, Sweep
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
from harvestd.config.overrides import with_overrides
from harvestd.control.kinematics import ArmModel, Joints
from harvestd.drivers import Frame, open_robot
from harvestd.errors import Fault
from harvestd.perception.geometry import intrinsics_from_config
from harvestd.planner import Sighting
from harvestd.session import PickSession

EXIT_REFUSED = 6  # the solution did not meet the calibration's limits; nothing written


def register(sub: Any) -> None:
    p: argparse.ArgumentParser = sub.add_parser(
        "calibrate",
        help="calibrate the camera's extrinsics from the end-effector's marker",
        description="Home the arm, move it through poses spread over the workspace (within "
        "the joint limits less calibration's margins), find the marker in frames taken at "
        "rest at each, and solve the camera's extrinsics and the marker's offset on the tube. "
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


async def run_sweep(
    config: HarvestdConfig, poses: list[Joints], find: MarkerFinder
) -> tuple[Sweep | None, str, str | None]:
    """Home and sweep on the configured robot: (the sweep, the final state, the fault)."""
    async with open_robot(config) as robot:
        session = PickSession(config, robot, _no_apples)
        async with session:
            try:
                await session.home()
                return await session.calibrate(poses, find), session.state, None
            except Fault as exc:
                return None, session.state, exc.reason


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
    poses = calibration_poses(config)  # a ConfigError here: nothing has moved
    find = marker_finder(config)
    out = output_path(args, config)
    realtime = config.drivers.kind == "serial" or config.sim.realtime
    result, state, fault = clock.run(run_sweep(config, poses, find), realtime=realtime)
    report: dict[str, Any] = {
        "poses": len(poses),
        "seen": len(result.seen_at) if result else 0,
        "missed": result.missed if result else [],
        "final_state": state,
        "fault": fault,
        "refused": None,
        "written": None,
        "solution": None,
    }
    code = EXIT_OK
    if result is None:
        code = EXIT_FAULT
    else:
        try:
            solution = solve_sweep(config, result)
        except CalibrationRefused as exc:
            report["refused"] = exc.reason
            if exc.solution is not None:
                report["solution"] = solution_json(exc.solution, config.camera.extrinsics)
            code = EXIT_REFUSED
        else:
            report["solution"] = solution_json(solution, config.camera.extrinsics)
            if not args.preview:
                write_result(out, result_yaml(solution, f"{len(result.seen_at)} poses seen"))
                report["written"] = str(out)
    if args.json:
        print_json(report)
    else:
        print(format_report(report, result))
    return code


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
    rows += [
        ("final state", r["final_state"]),
        ("fault", r["fault"] or "none"),
        ("refused", r["refused"] or "no"),
        ("written", r["written"] or "nothing"),
    ]
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k.ljust(width)}  {v}".rstrip() for k, v in rows)
