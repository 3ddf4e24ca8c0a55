"""The paper's Table II re-run in simulation: final (y, z, x) error of the tube mouth in mm for
its three validation cases x the three pan/tilt laws, 5 seeds each.

The targets are FK(the paper's listed joint values) (DESIGN.md: its listed tilt values do not
follow from eq. 2 for its listed points), so all three cases lie within the joint limits. The
error is the plant's truth (the true tube mouth after the move), not what the counter says.

    .venv/bin/python bench/paper_table.py [--seeds 5]
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import save, show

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


async def one_move(config: HarvestdConfig, joints_deg: tuple[float, float, float]) -> float:
    model = ArmModel.from_config(config.arm)
    pan, tilt, d = joints_deg
    target = forward(model.links, Joints(math.radians(pan), math.radians(tilt), d))
    async with open_sim_robot(config) as robot:
        feedback = Feedback(config, robot)
        carriage = Carriage(config, robot, feedback)
        await feedback.zero_at_home()
        await move_to(config, robot, feedback, carriage, target)
        true = robot.world.tube_mouth_m()
    return 1e3 * math.dist((true.x_m, true.y_m, true.z_m), (target.x_m, target.y_m, target.z_m))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5)
    args = parser.parse_args()
    base = HarvestdConfig()
    results: dict[str, dict[str, list[float]]] = {}
    for law in LAWS:
        results[law] = {}
        for case, joints in CASES.items():
            errors = []
            for seed in range(1, args.seeds + 1):
                config = with_overrides(base, {"sim": {"seed": seed}, "control": {"law": law}})
                errors.append(clock.run(one_move(config, joints), realtime=False))
            results[law][str(case)] = errors
    rows = []
    for law in LAWS:
        row: list[object] = [law]
        for case in ("1", "2", "3"):
            sim = statistics.mean(results[law][case])
            row.append(f"{sim:.1f} ({PAPER_MM[law][int(case) - 1]})")
        rows.append(row)
    show(
        f"Final error of the tube mouth, mm: simulation mean over {args.seeds} seeds "
        "(the paper's Table II in brackets)",
        ["law", "case 1", "case 2", "case 3"],
        rows,
    )
    path = save(
        "paper_table",
        {"seeds": args.seeds, "errors_mm": results, "paper_mm": PAPER_MM},
    )
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
