"""A calibration's result: the YAML file the robot's configuration includes, and the summary
``harvestd calibrate --json`` prints (docs/cli.md)."""

from __future__ import annotations

import math
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from harvestd.calibration.solve import Solution
from harvestd.config.camera import ExtrinsicsConfig
from harvestd.perception.geometry import optical_rotation


def result_yaml(solution: Solution, source: str, mount: ExtrinsicsConfig | None = None) -> str:
    """The file's text: ``camera.extrinsics`` whole, and the marker's centre if it was solved.
    ``source`` says what produced it (a comment). ``mount``: on the simulated robot, where its
    camera truly is mounted (``sim.camera.mount``), kept so that the simulated camera does not
    move with the configured one once the file is included."""
    data: dict[str, Any] = {"camera": {"extrinsics": _rounded(solution.extrinsics)}}
    if solution.marker_solved:
        x, y, z = solution.marker_m
        data["marker"] = {"x_m": round(x, 6), "y_m": round(y, 6), "z_m": round(z, 6)}
    if mount is not None:
        data["sim"] = {"camera": {"mount": mount.model_dump()}}
    head = (
        "# Written by harvestd calibrate; included by the robot's configuration "
        "(include_optional).\n"
        f"# {time.strftime('%Y-%m-%d %H:%M:%S')} {source}: {solution.poses} poses, corner RMS "
        f"{solution.rms_px:.3f} px ({solution.rms_mm:.2f} mm at the marker).\n"
    )
    return head + yaml.safe_dump(data, sort_keys=False)


def _rounded(extrinsics: ExtrinsicsConfig) -> dict[str, float]:
    return {k: round(float(v), 6) for k, v in extrinsics.model_dump().items()}


def write_result(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` whole or not at all (a temporary file renamed over it)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as stream:
            stream.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def solution_json(solution: Solution, start: ExtrinsicsConfig) -> dict[str, Any]:
    """The solution as ``harvestd calibrate --json`` has it (docs/cli.md)."""
    e = solution.extrinsics
    return {
        "extrinsics": _rounded(e),
        "change": {
            "position_mm": [
                (e.x_m - start.x_m) * 1e3,
                (e.y_m - start.y_m) * 1e3,
                (e.z_m - start.z_m) * 1e3,
            ],
            "angles_deg": [
                e.roll_deg - start.roll_deg,
                e.pitch_deg - start.pitch_deg,
                e.yaw_deg - start.yaw_deg,
            ],
        },
        "marker_m": list(solution.marker_m),
        "marker_solved": solution.marker_solved,
        "rms_px": solution.rms_px,
        "rms_mm": solution.rms_mm,
        "start_rms_px": solution.start_rms_px,
        "pose_rms_px": list(solution.pose_rms_px),
        "pose_rms_mm": list(solution.pose_rms_mm),
        "sigma_position_mm": list(solution.sigma_position_mm),
        "sigma_angles_deg": list(solution.sigma_angles_deg),
        "sigma_marker_mm": list(solution.sigma_marker_mm),
    }


def pose_error(e: ExtrinsicsConfig, true: ExtrinsicsConfig) -> dict[str, float]:
    """How far extrinsics ``e`` are from ``true``: the distance between the positions (mm) and
    the angle of the rotation that takes one orientation to the other (deg)."""

    def rotation(x: ExtrinsicsConfig) -> np.ndarray:
        return optical_rotation(
            math.radians(x.roll_deg), math.radians(x.pitch_deg), math.radians(x.yaw_deg)
        )

    relative = rotation(e).T @ rotation(true)
    cos_angle = (float(np.trace(relative)) - 1.0) / 2.0
    return {
        "position_mm": math.dist((e.x_m, e.y_m, e.z_m), (true.x_m, true.y_m, true.z_m)) * 1e3,
        "angle_deg": math.degrees(math.acos(max(-1.0, min(1.0, cos_angle)))),
    }
