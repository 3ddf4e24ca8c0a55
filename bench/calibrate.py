"""The camera calibration on the simulator, with the seeded extrinsics error on
(``sim.disturbances.camera_extrinsics``): (a) the recovered extrinsics' error against the
camera's true pose by number of poses, over several seeds; (b) a harvest's true figures before
and after calibrating. Virtual time.

    .venv/bin/python bench/calibrate.py [--seeds 5] [--poses 4 6 8 12 20] [--picks 60]
                                        [--harvest-seed 1]

(a) sweeps each seed once over the most poses asked for and solves each smaller count from the
observations at its own poses: the pose planner's farthest-point choice of N poses is the first
N of its choice of more, so each count sees exactly the poses ``harvestd calibrate --poses N``
visits (the frames at them differ only by their noise). A count under
``calibration.min_poses_seen`` is solved with that limit lowered to 3; a solution the limits
refuse is still counted, and the refusals listed. (b) runs ``harvestd sim``'s harvest with the
configured (wrong) extrinsics, then ``harvestd calibrate`` writing its file, then the harvest
again with the file included, as the robot's configuration does.

Writes bench/results/calibrate.json.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import save, say, show

from harvestd import clock
from harvestd.calibration.poses import calibration_poses
from harvestd.calibration.result import pose_error
from harvestd.calibration.solve import CalibrationRefused, Solution
from harvestd.calibration.sweep import Sweep
from harvestd.cli.calibrate_cmd import calibrate, run_sweep, solve_sweep
from harvestd.cli.sim_cmd import run_sim
from harvestd.config import HarvestdConfig
from harvestd.config.camera import ExtrinsicsConfig
from harvestd.config.loader import load_config
from harvestd.config.overrides import with_overrides


def _subset(poses: list[Any], sweep: Sweep, wanted: list[Any]) -> Sweep:
    """The part of ``sweep`` (over ``poses``) at the poses ``wanted``."""
    out = Sweep(len(wanted))
    for number, observation in zip(sweep.seen_at, sweep.observations, strict=True):
        if poses[number - 1] in wanted:
            out.observations.append(observation)
            out.seen_at.append(number)
    out.missed = [n for n, q in enumerate(poses, start=1) if q in wanted and n in sweep.missed]
    return out


def _solved(config: HarvestdConfig, sweep: Sweep) -> tuple[Solution | None, str | None]:
    try:
        return solve_sweep(config, sweep), None
    except CalibrationRefused as exc:
        return exc.solution, exc.reason


def by_poses(seeds: int, counts: list[int]) -> dict[str, Any]:
    """(a): per count, per seed, the recovered error and any refusal."""
    runs: dict[int, list[dict[str, Any]]] = {n: [] for n in counts}
    for seed in range(1, seeds + 1):
        config = with_overrides(
            HarvestdConfig(),
            {"sim": {"seed": seed}, "calibration": {"min_poses_seen": 3}},
        )
        most = calibration_poses(config, max(counts))
        run = clock.run(run_sweep(config, most), realtime=False)
        assert run.sweep is not None, run.fault
        assert run.true_extrinsics is not None
        true: ExtrinsicsConfig = run.true_extrinsics
        configured = pose_error(config.camera.extrinsics, true)
        for n in counts:
            part = _subset(most, run.sweep, calibration_poses(config, n))
            solution, refused = _solved(config, part)
            runs[n].append(
                {
                    "seed": seed,
                    "seen": len(part.observations),
                    "configured": configured,
                    "solved": pose_error(solution.extrinsics, true) if solution else None,
                    "rms_px": solution.rms_px if solution else None,
                    "refused": refused,
                }
            )
    return {str(n): r for n, r in runs.items()}


def _stats(values: list[float]) -> tuple[float, float]:
    return statistics.median(values), max(values)


def show_by_poses(result: dict[str, Any], seeds: int) -> None:
    rows = []
    for n, runs in result.items():
        solved = [r["solved"] for r in runs if r["solved"] is not None]
        mm = _stats([s["position_mm"] for s in solved])
        deg = _stats([s["angle_deg"] for s in solved])
        rows.append(
            [
                n,
                f"{statistics.median(r['seen'] for r in runs):.0f}",
                f"{mm[0]:.2f} / {mm[1]:.2f}",
                f"{deg[0]:.3f} / {deg[1]:.3f}",
                sum(r["refused"] is not None for r in runs),
            ]
        )
    first = next(iter(result.values()))
    mm = _stats([r["configured"]["position_mm"] for r in first])
    deg = _stats([r["configured"]["angle_deg"] for r in first])
    rows.append(
        ["configured", "-", f"{mm[0]:.2f} / {mm[1]:.2f}", f"{deg[0]:.3f} / {deg[1]:.3f}", "-"]
    )
    show(
        f"Recovered camera pose against the true one, {seeds} seeds (median / max)",
        ["poses", "seen", "position mm", "angle deg", "refused"],
        rows,
    )  # fmt: skip
    for n, runs in result.items():
        for r in runs:
            if r["refused"]:
                say(f"{n} poses, seed {r['seed']}: refused: {r['refused']}")


_FIGURES = ("tube_to_apple_mm", "true_error_mm")


def before_after(picks: int, seed: int) -> dict[str, Any]:
    """(b): the harvest with the configured extrinsics, the calibration, the harvest after."""
    with tempfile.TemporaryDirectory() as tmp:
        robot = Path(tmp) / "robot.yaml"
        robot.write_text(f"sim:\n  seed: {seed}\ninclude_optional: [calibration.yaml]\n")
        config = load_config(robot)
        before = clock.run(run_sim(config, picks, None), realtime=False)
        code, report, _ = calibrate(config, Path(tmp) / "calibration.yaml")
        if code != 0:
            raise SystemExit(f"calibration refused or faulted: {report['refused'] or report}")
        after = clock.run(run_sim(load_config(robot), picks, None), realtime=False)
    return {"before": before, "calibration": report, "after": after}


def _mm(figure: dict[str, Any]) -> str:
    if figure.get("mean") is None:
        return "-"
    return f"{figure['mean']:.2f} / {figure['p95']:.2f} / {figure['max']:.2f}"


def show_before_after(result: dict[str, Any], picks: int, seed: int) -> None:
    b, a = result["before"], result["after"]
    rows = []
    for key in _FIGURES:
        for part, name in ((b[key], "3-D"), (b[key]["yz"], "yz"), (b[key]["x"], "x")):
            after = a[key] if name == "3-D" else a[key][name]
            rows.append([f"{key} {name}, mean / p95 / max", _mm(part), _mm(after)])
    rows.append(
        [
            "picked",
            f"{b['picked']} of {b['picks_attempted']} ({b['success_rate'] * 100:.1f} %)",
            f"{a['picked']} of {a['picks_attempted']} ({a['success_rate'] * 100:.1f} %)",
        ]
    )
    show(
        f"A harvest of {picks} attempts, seed {seed}, before and after calibrating (mm)",
        ["figure", "configured extrinsics", "calibrated"],
        rows,
    )
    t = result["calibration"]["true_error"]
    say(
        "The calibration's camera pose against the true one: "
        f"{t['configured']['position_mm']:.2f} mm, {t['configured']['angle_deg']:.3f} deg "
        f"configured; {t['solved']['position_mm']:.2f} mm, {t['solved']['angle_deg']:.3f} deg "
        f"solved ({result['calibration']['seen']} of {result['calibration']['poses']} poses "
        "seen)."
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--poses", type=int, nargs="+", default=[4, 6, 8, 12, 20])
    parser.add_argument("--picks", type=int, default=60)
    parser.add_argument("--harvest-seed", type=int, default=1)
    args = parser.parse_args()
    counts = sorted(set(args.poses))
    a = by_poses(args.seeds, counts)
    show_by_poses(a, args.seeds)
    b = before_after(args.picks, args.harvest_seed)
    show_before_after(b, args.picks, args.harvest_seed)
    payload = {
        "seeds": args.seeds,
        "poses": counts,
        "picks": args.picks,
        "harvest_seed": args.harvest_seed,
        "by_poses": a,
        "harvest": b,
    }
    print(f"wrote {save('calibrate', payload)}")


if __name__ == "__main__":
    main()
