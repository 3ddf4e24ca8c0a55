"""A calibration's result: the YAML file the robot's configuration includes, and the summary
``harvestd calibrate --json`` prints (docs/cli.md)."""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path
from typing import Any

import yaml

from harvestd.calibration.solve import Solution
from harvestd.config.camera import ExtrinsicsConfig


def result_yaml(solution: Solution, source: str) -> str:
    """The file's text: ``camera.extrinsics`` whole, and the marker's centre if it was solved.
    ``source`` says what produced it (a comment)."""
    data: dict[str, Any] = {"camera": {"extrinsics": _rounded(solution.extrinsics)}}
    if solution.marker_solved:
        x, y, z = solution.marker_m
        data["marker"] = {"x_m": round(x, 6), "y_m": round(y, 6), "z_m": round(z, 6)}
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
