"""The paper's Table II re-run in simulation, measured at rest: the true error of the tube mouth
(mm) for its three validation cases x the three pan/tilt laws, over seeds, at the paper's pace
and at "fastest", with ablations that turn one error source off at a time.

The targets are FK(the paper's listed joint values) (its listed tilt values do not follow
from eq. 2 for its listed points), so all three cases lie within the joint limits. The
error is the plant's truth where the mouth comes to rest (``World.rest_mouth_m``: the servos'
lag and the gearboxes' backlash played out), not what the counter says; the robot's own
figure (``MotionResult.error_m``) is kept beside it. A last table measures as the paper did,
with the camera: the end-effector's marker seen after the move (``perception.marker``), through
the camera's configured extrinsics, with the simulator's seeded calibration error on and off.

    .venv/bin/python bench/paper_table.py [--seeds 10]
"""

from __future__ import annotations

import argparse
import asyncio
import math
import statistics
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import save, say, show

from harvestd import clock
from harvestd.carriage import Carriage
from harvestd.config import HarvestdConfig
from harvestd.config.overrides import with_overrides
from harvestd.control.kinematics import ArmModel, Joints, forward
from harvestd.drivers.sim.backend import open_sim_robot
from harvestd.feedback import Feedback
from harvestd.motion import move_to
from harvestd.perception.marker import MarkerSeen, find_marker

# Paper, Section IV.A: listed joint values (deg, deg, m) and Table II (mm).
CASES = {1: (-11.5, 8.6, 0.0), 2: (-19.8, -23.1, 0.0), 3: (8.6, 8.6, 0.0)}
PAPER_MM = {
    "open_loop": (7.1, 14.7, 10.8),
    "position": (6.2, 8.6, 2.9),
    "lyapunov": (4.8, 8.0, 1.9),
}
LAWS = ("open_loop", "position", "lyapunov")
# The paper's moves took about 2 s; "fastest" is the shortest t_f the joint limits allow.
PACES: dict[str, dict[str, Any]] = {
    "paper": {"control": {"trajectory": {"duration_s": 2.0}}},
    "fastest": {"control": {"trajectory": {"duration_s": "fastest"}}},
}
# One error source off at a time (at "fastest"). Without backlash in the gearboxes the host
# is told so too: its backlash model would otherwise correct for play that is not there.
NO_BACKLASH = {
    "sim": {"servos": {"pan_backlash_deg": 0.0, "tilt_backlash_deg": 0.0}},
    "arm": {"pan": {"backlash_deg": 0.0}, "tilt": {"backlash_deg": 0.0}},
}
NO_JITTER = {"sim": {"disturbances": {"wake_jitter": False, "link_jitter": False}}}
NO_CALIBRATION_ERROR = {"sim": {"disturbances": {"camera_extrinsics": False}}}
ABLATIONS: dict[str, dict[str, Any]] = {
    "all on": {},
    "backlash off": NO_BACKLASH,
    "jitter off": NO_JITTER,
    "every disturbance off": {"sim": {"disturbances": {"enabled": False}}},
}
# The paper's own measurement: a camera on the end-effector's marker (Lyapunov, "fastest").
CAMERA_CASES: dict[str, dict[str, Any]] = {
    "calibration error on": {},
    "calibration error off": NO_CALIBRATION_ERROR,
}
MARKER_REST_S = 0.3  # the arm comes to rest before the frame

Errors = dict[str, list[float]]  # "true" / "measured": one figure (mm) per seed


async def one_move(
    config: HarvestdConfig, joints_deg: tuple[float, float, float], *, camera: bool = False
) -> tuple[float, float, float | None]:
    """One move from home to the case: the true error at rest, the measured error, and (with
    ``camera``) the error the marker shows through the configured extrinsics, mm (None: not
    seen)."""
    model = ArmModel.from_config(config.arm)
    pan, tilt, d = joints_deg
    target = forward(model.links, Joints(math.radians(pan), math.radians(tilt), d))
    wanted = (target.x_m, target.y_m, target.z_m)
    by_marker = None
    async with open_sim_robot(config) as robot:
        robot.world.replace_apples([])  # the paper's lab: no tree in front of the marker
        feedback = Feedback(config, robot)
        carriage = Carriage(config, robot, feedback)
        await feedback.zero_at_home()
        motion = await move_to(config, robot, feedback, carriage, target)
        rest = robot.world.rest_mouth_m()
        if camera:
            await asyncio.sleep(MARKER_REST_S)
            frame = await robot.camera.capture()
            seen = find_marker(
                frame.rgb, frame.depth_m, frame.intrinsics, config.marker, config.camera.extrinsics
            )
            if isinstance(seen, MarkerSeen):
                by_marker = 1e3 * math.dist(seen.mouth_base_m, wanted)
    true = 1e3 * math.dist((rest.x_m, rest.y_m, rest.z_m), wanted)
    return true, 1e3 * motion.error_m, by_marker


def configured(*overrides: Mapping[str, Any]) -> HarvestdConfig:
    config = HarvestdConfig()
    for o in overrides:
        config = with_overrides(config, dict(o))
    return config


def run(seeds: int, *overrides: Mapping[str, Any]) -> dict[str, dict[str, Errors]]:
    """Per law, per case: the true and measured errors over ``seeds`` seeds."""
    out: dict[str, dict[str, Errors]] = {}
    for law in LAWS:
        out[law] = {}
        for case, joints in CASES.items():
            errors: Errors = {"true": [], "measured": []}
            for seed in range(1, seeds + 1):
                config = configured(*overrides, {"sim": {"seed": seed}, "control": {"law": law}})
                true, measured, _ = clock.run(one_move(config, joints), realtime=False)
                errors["true"].append(true)
                errors["measured"].append(measured)
            out[law][str(case)] = errors
    return out


def camera_run(seeds: int, *overrides: Mapping[str, Any]) -> Errors:
    """Lyapunov at "fastest", every case: the true error and the marker's, over seeds."""
    errors: Errors = {"true": [], "marker": [], "unseen": []}
    for case, joints in CASES.items():
        for seed in range(1, seeds + 1):
            config = configured(PACES["fastest"], *overrides, {"sim": {"seed": seed}})
            true, _, marker = clock.run(one_move(config, joints, camera=True), realtime=False)
            errors["true"].append(true)
            if marker is None:
                errors["unseen"].append(float(case))
            else:
                errors["marker"].append(marker)
    return errors


def spread(values: list[float]) -> str:
    sd = statistics.stdev(values) if len(values) > 1 else 0.0
    return f"{statistics.mean(values):.2f} ± {sd:.2f}"


def every_case(by_case: dict[str, Errors], key: str) -> list[float]:
    return [e for errors in by_case.values() for e in errors[key]]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=10, help="seeds per law and case")
    args = parser.parse_args()
    if args.seeds < 2:
        parser.error(f"--seeds must be at least 2 (a standard deviation), got {args.seeds}")
    by_pace = {pace: run(args.seeds, o) for pace, o in PACES.items()}
    rows: list[list[object]] = []
    for pace, results in by_pace.items():
        for law in LAWS:
            row: list[object] = [law, pace]
            for case in ("1", "2", "3"):
                paper = PAPER_MM[law][int(case) - 1]
                row.append(f"{spread(results[law][case]['true'])} ({paper})")
            row.append(spread(every_case(results[law], "true")))
            row.append(spread(every_case(results[law], "measured")))
            rows.append(row)
    show(
        f"True error of the tube mouth at rest, mm: mean ± sd over {args.seeds} seeds "
        "(the paper's Table II in brackets); the robot's own measured figure beside it",
        ["law", "pace", "case 1", "case 2", "case 3", "all cases", "measured"],
        rows,
    )
    by_ablation = {
        name: by_pace["fastest"] if not o else run(args.seeds, PACES["fastest"], o)
        for name, o in ABLATIONS.items()
    }
    show(
        f"True error at rest, mm, all three cases at 'fastest' (mean ± sd over {args.seeds} "
        "seeds), one error source off at a time",
        ["law", *ABLATIONS],
        [
            [law, *(spread(every_case(r[law], "true")) for r in by_ablation.values())]
            for law in LAWS
        ],
    )
    by_camera = {name: camera_run(args.seeds, o) for name, o in CAMERA_CASES.items()}
    show(
        f"Lyapunov at 'fastest', all three cases ({args.seeds} seeds): the true error at rest "
        "and what the camera measures on the end-effector's marker, as the paper measured, mm",
        ["camera", "true", "by the marker", "not seen"],
        [
            [name, spread(e["true"]), spread(e["marker"]), len(e["unseen"])]
            for name, e in by_camera.items()
        ],
    )
    say(
        "Paper: Table II of the paper, measured with a code on the end-effector seen by the camera."
    )
    path = save(
        "paper_table",
        {
            "seeds": args.seeds,
            "errors_mm": by_pace,
            "ablations_mm": by_ablation,
            "ablations": ABLATIONS,
            "camera_mm": by_camera,
            "paces": PACES,
            "paper_mm": PAPER_MM,
        },
    )
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
