"""A long harvest on the defaults: success rate, cycle time per apple with its phase breakdown,
the detach time's spread, and the accuracy (measured: the robot's belief; true: from the
plant), beside the paper's 0.3 s detect, ~2.0 s approach and 1.0 s open-loop detach (Section
IV.B). Virtual time; the platform moves on when a tree section is picked clean. The detach mode
measured is stated (the default, pressure, or the paper's open_loop with --detach).

    .venv/bin/python bench/harvest.py [--picks 200] [--seed 1] [--detector colour|learned]
        [--release hold_and_return|tube] [--detach open_loop|pressure] [--lookout on|off]

Per picked apple: the harvest time over the apples in the bin (failures paid for), and the
mean, p50 and p95 of a picked apple's own cycle (its record: every try, its share of the
survey). Writes bench/results/harvest.json, or harvest_DETECTOR_RELEASE_MODE.json with the
options given (e.g. harvest_tube.json with --release tube).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import save, say, show

from harvestd import clock
from harvestd.cli.sim_cmd import run_sim
from harvestd.config import HarvestdConfig
from harvestd.config.overrides import with_overrides
from harvestd.picklog import PickLog
from harvestd.records import PHASES
from harvestd.report import Distribution

PAPER_S = {"detect": 0.3, "approach": 2.0, "detach": 1.0}


def _mm(figure: dict[str, Any] | None) -> str:
    """mean / p95 / max of a summary's error figure, mm ("-" where it was not measured)."""
    if not figure or figure.get("mean") is None:
        return "-"
    return f"{figure['mean']:.1f} / {figure['p95']:.1f} / {figure['max']:.1f} mm"


def _s(seconds: float | None) -> str:
    return "-" if seconds is None else f"{seconds:.2f} s"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--picks", type=int, default=200)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument(
        "--detector", choices=("colour", "learned"), help="default: the built-in default's"
    )
    parser.add_argument(
        "--release", choices=("hold_and_return", "tube"), help="default: the built-in default's"
    )
    parser.add_argument(
        "--detach", choices=("open_loop", "pressure"), help="default: the built-in default's"
    )
    parser.add_argument(
        "--lookout",
        choices=("on", "off"),
        help="pick.lookout (perception beside the motion); default: the built-in default's",
    )
    args = parser.parse_args()
    overrides: dict[str, object] = {"sim": {"seed": args.seed}}
    if args.detector:
        overrides["perception"] = {"detector": args.detector}
    pick: dict[str, object] = {}
    if args.release:
        pick["release"] = args.release
    if args.detach:
        pick["detach"] = {"mode": args.detach}
    if args.lookout:
        pick["lookout"] = {"enabled": args.lookout == "on"}
    if pick:
        overrides["pick"] = pick
    config = with_overrides(HarvestdConfig(), overrides)
    with tempfile.TemporaryDirectory() as tmp:
        db = str(Path(tmp) / "picks.db")
        summary = clock.run(run_sim(config, args.picks, db), realtime=False)
        with PickLog(db, readonly=True) as log:
            records = log.picks()
            picked = [r for r in records if r.outcome == "picked"]
    per_picked = Distribution.of([r.cycle_s for r in picked])
    # A queue planned from a look (pick.lookout) charges its picks no detect time.
    from_look = sum(r.phases_s.get("detect") == 0.0 for r in records)
    err = summary["approach_error_mm"]
    not_picked = {k: v for k, v in summary["outcomes"].items() if v and k != "picked"}
    show(
        f"A harvest of {args.picks} attempts, seed {args.seed}, {config.perception.detector} "
        f"detector, release {config.pick.release}, {config.pick.detach.mode} detach",
        ["figure", "value"],
        [
            ["picked", f"{summary['picked']} of {summary['picks_attempted']}"],
            ["success rate", f"{summary['success_rate'] * 100:.1f} %"],
            ["not picked", ", ".join(f"{v} {k}" for k, v in not_picked.items()) or "none"],
            ["cycle per attempt, mean / p95", f"{summary['cycle_s']['mean']:.2f} / "
             f"{summary['cycle_s']['p95']:.2f} s"],
            ["harvest time per picked apple", f"{summary['harvest_s_per_picked']:.2f} s"],
            ["a picked apple's cycle, mean / p50 / p95",
             " / ".join(_s(v) for v in (per_picked.mean, per_picked.p50, per_picked.p95))],
            ["detach, mean / p50 / p95 / max", " / ".join(
                f"{summary['detach_s'][k]:.2f}" for k in ("mean", "p50", "p95", "max")) + " s"],
            ["approach error, measured (robot's belief), mean / p95 / max", _mm(err)],
            ["true error (plant: mouth at rest to target)", _mm(summary["true_error_mm"])],
            ["tube to apple (plant: at the detach)", _mm(summary["tube_to_apple_mm"])],
            ["picks planned from a look (detect 0 s)", f"{from_look} of {len(records)}"],
            ["picked within 20 mm of the apple",
             f"{(summary['picked_within_20mm'] or 0) * 100:.0f} %"],
        ],
    )  # fmt: skip
    phases = summary["phases_s"]
    rows = [
        [p, "-" if phases[p] is None else f"{phases[p]:.2f}", PAPER_S.get(p, "-")] for p in PHASES
    ]
    show(
        "Mean phase durations against the paper's (Section IV.B)",
        ["phase", "sim s", "paper s"],
        rows,
    )
    say(
        f"Simulated {summary['sim_time_s']:.0f} s in {summary['wall_time_s']:.1f} s of wall "
        "time (the wall time depends on the machine and its load)."
    )
    options = (args.detector, args.release if args.release != "hold_and_return" else None)
    lookout = "lookout_off" if args.lookout == "off" else None
    name = "_".join(["harvest", *(a for a in (*options, args.detach, lookout) if a)])
    payload = {
        "picks": args.picks,
        "lookout": config.pick.lookout.enabled,
        "seed": args.seed,
        "detector": config.perception.detector,
        "release": config.pick.release,
        "detach": config.pick.detach.mode,
        "planned_from_a_look": from_look,
        "per_picked_s": {
            "harvest": summary["harvest_s_per_picked"],
            "mean": per_picked.mean,
            "p50": per_picked.p50,
            "p95": per_picked.p95,
        },
        "summary": summary,
    }
    print(f"wrote {save(name, payload)}")


if __name__ == "__main__":
    main()
