"""How much faster than real time the simulated robot runs, this tree beside another.

Virtual seconds simulated per wall second (the "speed-up") in three cases:

- plant alone: the ``World`` driven directly at 200 Hz in a pick-like cycle (approach with the
  vacuum off, hold and return with it on), no event loop;
- plant + 200 Hz controller: the same cycle through the sim devices on the virtual-time loop
  (each tick: read the counter, the BTL6 and the pressure, command both servos);
- full harvest: ``harvestd sim --picks N`` (``run_sim``), the camera rendering every capture at
  the configured 1280x720.

Each measurement runs in a fresh interpreter with ``PYTHONPATH`` set to the tree it measures;
``--against DIR`` (a checkout of another commit, e.g. ``git worktree add /tmp/base <commit>``)
measures that tree too, alternating the two run by run so both see the same load. The median
of ``--runs`` runs is reported.

    .venv/bin/python bench/sim_speed.py [--against DIR] [--runs 3] [--seconds 20] [--picks 60]

Prints a table and writes bench/results/sim_speed.json.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import save, show

from harvestd import clock
from harvestd.cli.sim_cmd import run_sim
from harvestd.config import HarvestdConfig
from harvestd.drivers.sim.backend import open_sim_robot
from harvestd.drivers.sim.world import World

RATE_HZ = 200.0
CYCLE_S = 4.0  # approach 2 s (vacuum off), hold 1 s, return 1 s (vacuum on)
ROOT = Path(__file__).resolve().parent.parent
CASES = ("plant alone", "plant + 200 Hz controller", "full harvest, camera on")


def _cycle(elapsed_s: float) -> tuple[bool, float, float, float]:
    """The pick-like cycle at ``elapsed_s``: vacuum on, carriage set-point (m), pan and tilt
    joint velocities (rad/s)."""
    vacuum = elapsed_s % CYCLE_S >= 2.0
    w = 2.0 * math.pi * elapsed_s / CYCLE_S
    return vacuum, 0.3 if vacuum else 0.05, 0.3 * math.sin(w), 0.2 * math.cos(w)


def _plant_alone(config: HarvestdConfig, seconds: float) -> float:
    """Virtual seconds run: the plant's own API at 200 Hz, no loop, no link."""
    world = World(config)
    board, counter = world.pulse_board, world.counter_board
    pan_per_rad, tilt_per_rad = config.arm.pan.counts_per_rad, config.arm.tilt.counts_per_rad
    vacuum = False
    ticks = round(seconds * RATE_HZ)
    for k in range(ticks):
        t = k / RATE_HZ
        want_vacuum, carriage_m, pan_rad_s, tilt_rad_s = _cycle(t)
        world.advance_to(t)
        if want_vacuum != vacuum:
            vacuum = want_vacuum
            board.set_vacuum(vacuum)
            board.set_valve_setpoint(carriage_m)
        board.ping()
        counter.read_counts()
        board.read_transducer_m()
        board.read_vacuum_kpa()
        board.set_step_rates(pan_rad_s * pan_per_rad, tilt_rad_s * tilt_per_rad)
    world.advance_to(ticks / RATE_HZ)
    return ticks / RATE_HZ


async def _controller(config: HarvestdConfig, seconds: float) -> float:
    """Virtual seconds run: the cycle through the sim devices on the virtual-time loop."""
    async with open_sim_robot(config) as robot:
        loop = asyncio.get_running_loop()
        start = next_tick = loop.time()
        vacuum = False
        while (now := loop.time()) - start < seconds:
            want_vacuum, carriage_m, pan_rad_s, tilt_rad_s = _cycle(now - start)
            if want_vacuum != vacuum:
                vacuum = want_vacuum
                await robot.vacuum.set(vacuum)
                await robot.prismatic.set_target(carriage_m)
            await robot.counter.read()
            await robot.prismatic.read_position()
            await robot.vacuum.read_pressure()
            await robot.servos.set_velocity(pan_rad_s, tilt_rad_s)
            next_tick += 1.0 / RATE_HZ
            await asyncio.sleep(max(0.0, next_tick - loop.time()))
        return loop.time() - start


def _harvest(config: HarvestdConfig, picks: int) -> float:
    """Virtual seconds run: one ``harvestd sim --picks`` harvest."""
    result = clock.run(run_sim(config, picks, None), realtime=False)
    return float(result["sim_time_s"])


def measure(case: str, seconds: float, picks: int) -> dict[str, float]:
    """One run of ``case`` in this interpreter: virtual s, wall s, speed-up."""
    config = HarvestdConfig()
    t0 = time.perf_counter()
    if case == CASES[0]:
        virtual_s = _plant_alone(config, seconds)
    elif case == CASES[1]:
        virtual_s = clock.run(_controller(config, seconds), realtime=False)
    else:
        virtual_s = _harvest(config, picks)
    wall_s = time.perf_counter() - t0
    return {"virtual_s": virtual_s, "wall_s": wall_s, "speedup": virtual_s / wall_s}


def _run_in(tree: Path, case: str, seconds: float, picks: int) -> dict[str, float]:
    """``measure`` in a fresh interpreter that imports harvestd from ``tree``."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    args = ["--one", case, "--seconds", str(seconds), "--picks", str(picks)]
    out = subprocess.run(
        [sys.executable, __file__, *args], env=env, check=True, capture_output=True, text=True
    )
    figures: dict[str, float] = json.loads(out.stdout.strip().splitlines()[-1])
    return figures


def _git_head(tree: Path) -> str:
    out = subprocess.run(
        ["git", "-C", str(tree), "log", "-1", "--format=%h"], capture_output=True, text=True
    )
    return out.stdout.strip() or str(tree)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--seconds", type=float, default=20.0, help="virtual s, first two cases")
    parser.add_argument("--picks", type=int, default=60, help="picks of the full harvest")
    parser.add_argument("--against", type=Path, help="another tree to measure beside this one")
    parser.add_argument("--cases", default="0,1,2", help="which cases, by index")
    parser.add_argument("--one", choices=CASES, help=argparse.SUPPRESS)  # a worker's run
    args = parser.parse_args()
    if args.one is not None:
        print(json.dumps(measure(args.one, args.seconds, args.picks)))
        return
    trees = {"this tree": ROOT}
    if args.against is not None:
        trees["against"] = args.against.resolve()
    rows: list[dict[str, Any]] = []
    for case in (CASES[int(i)] for i in args.cases.split(",")):
        runs: dict[str, list[dict[str, float]]] = {name: [] for name in trees}
        for _ in range(args.runs):
            for name, tree in trees.items():
                runs[name].append(_run_in(tree, case, args.seconds, args.picks))
        for name, tree in trees.items():
            speeds = [r["speedup"] for r in runs[name]]
            rows.append(
                {
                    "case": case,
                    "tree": name,
                    "commit": _git_head(tree),
                    "runs": args.runs,
                    "virtual_s_per_run": runs[name][0]["virtual_s"],
                    "wall_s_median": statistics.median(r["wall_s"] for r in runs[name]),
                    "speedup_median": statistics.median(speeds),
                    "speedup_min": min(speeds),
                    "speedup_max": max(speeds),
                }
            )
    show(
        f"Speed-up: virtual seconds simulated per wall second, median of {args.runs} runs",
        ["case", "tree", "commit", "median x", "min x", "max x", "virtual s", "wall s"],
        [
            [
                r["case"],
                r["tree"],
                r["commit"],
                f"{r['speedup_median']:.1f}",
                f"{r['speedup_min']:.1f}",
                f"{r['speedup_max']:.1f}",
                f"{r['virtual_s_per_run']:.1f}",
                f"{r['wall_s_median']:.2f}",
            ]
            for r in rows
        ],
    )
    config = HarvestdConfig()
    out = save(
        "sim_speed",
        {
            "substep_s": config.sim.substep_s,
            "camera_px": [config.camera.intrinsics.width_px, config.camera.intrinsics.height_px],
            "rows": rows,
        },
    )
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
