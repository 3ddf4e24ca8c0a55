"""The paper's Table II re-run in simulation, measured at rest: the true error of the tube mouth
(mm) for its three validation cases x the three pan/tilt laws, over seeds, at the paper's pace
and at "fastest", with ablations that turn one error source off at a time.

The targets are FK(the paper's listed joint values) (DESIGN.md: its listed tilt values do not
follow from eq. 2 for its listed points), so all three cases lie within the joint limits. The
error is the plant's truth where the mouth comes to rest (``World.rest_mouth_m``: the servos'
lag and the gearboxes' backlash played out), not what the counter says; the robot's own
figure (``MotionResult.error_m``) is kept beside it.

    .venv/bin/python bench/paper_table.py [--seeds 10]
"""

from __future__ import annotations

import argparse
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
# One error source off at a time (at "fastest").
ABLATIONS: dict[str, dict[str, Any]] = {
    "all on": {},
    "backlash off": {"sim": {"servos": {"pan_backlash_deg": 0.0, "tilt_backlash_deg": 0.0}}},
}

Errors = dict[str, list[float]]  # "true" / "measured": one figure (mm) per seed


async def one_move(
    config: HarvestdConfig, joints_deg: tuple[float, float, float]
) -> tuple[float, float]:
    """The true error at rest and the measured error of one move from home to the case, mm."""
    model = ArmModel.from_config(config.arm)
    pan, tilt, d = joints_deg
    target = forward(model.links, Joints(math.radians(pan), math.radians(tilt), d))
    async with open_sim_robot(config) as robot:
        feedback = Feedback(config, robot)
        carriage = Carriage(config, robot, feedback)
        await feedback.zero_at_home()
        motion = await move_to(config, robot, feedback, carriage, target)
        rest = robot.world.rest_mouth_m()
    wanted = (target.x_m, target.y_m, target.z_m)
    return 1e3 * math.dist((rest.x_m, rest.y_m, rest.z_m), wanted), 1e3 * motion.error_m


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
                true, measured = clock.run(one_move(config, joints), realtime=False)
                errors["true"].append(true)
                errors["measured"].append(measured)
            out[law][str(case)] = errors
    return out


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
            "paces": PACES,
            "paper_mm": PAPER_MM,
        },
    )
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
