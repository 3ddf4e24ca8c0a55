"""How much faster than real time the simulated robot runs, this tree beside another.

Virtual seconds simulated per wall second (the "speed-up") in three cases:

- plant alone: the ``World`` driven directly at 200 Hz in a pick-like cycle (approach with the
  vacuum off, hold and return with it on), no event loop;
- plant + 200 Hz controller: the same cycle through the sim devices on the virtual-time loop
  (each tick: read the counter, the BTL6 and the pressure, command both servos);
- full harvest: ``harvestd sim --picks N`` (``run_sim``), the camera rendering every capture at
  the configured 1280x720;
- virtual-time loop alone: a 200 Hz ticker on the same loop doing nothing else (for ten times
  as long: it is fast), the ceiling of the second case (what the event loop itself costs per
  tick).

For the full harvest the wall time is also split by where it went: the renderer (the static
layers of a new tree apart), the apple detector, the marker finder, and the rest (the plant,
the controller, the loop), each timed around its call.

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
import importlib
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

from _common import git_head, save, show

from harvestd import clock
from harvestd.cli.sim_cmd import run_sim
from harvestd.config import HarvestdConfig
from harvestd.drivers.sim.backend import open_sim_robot
from harvestd.drivers.sim.world import World

RATE_HZ = 200.0
CYCLE_S = 4.0  # approach 2 s (vacuum off), hold 1 s, return 1 s (vacuum on)
ROOT = Path(__file__).resolve().parent.parent
CASES = (
    "plant alone",
    "plant + 200 Hz controller",
    "full harvest, camera on",
    "virtual-time loop alone",
)
# Where a harvest's wall time goes: (label, module, class or None, function).
STAGES = (
    (
        "render, static layers of a new tree",
        "harvestd.drivers.sim.render",
        "Renderer",
        "_build_static",
    ),
    ("render (all of it)", "harvestd.drivers.sim.render", "Renderer", "render"),
    ("apple detector", "harvestd.vision", None, "sight_apples"),
    ("marker finder", "harvestd.vision", None, "find_tube_marker"),
)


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


def _timed_stages() -> dict[str, list[float]]:
    """Wrap each of ``STAGES`` so that its calls add their wall seconds and count to the
    returned {label: [seconds, calls]} (this interpreter only: each case runs in its own). A
    stage the tree does not have (an older commit's) is left out."""
    spent: dict[str, list[float]] = {}
    for label, module_name, owner_name, name in STAGES:
        module = importlib.import_module(module_name)
        owner = getattr(module, owner_name, None) if owner_name else module
        inner = getattr(owner, name, None)
        if inner is None:
            continue
        tally = spent.setdefault(label, [0.0, 0.0])

        def timed(*args: Any, _inner: Any = inner, _tally: list[float] = tally, **kw: Any) -> Any:
            t0 = time.perf_counter()
            try:
                return _inner(*args, **kw)
            finally:
                _tally[0] += time.perf_counter() - t0
                _tally[1] += 1

        setattr(owner, name, timed)
    return spent


async def _ticker(seconds: float) -> float:
    """Virtual seconds run: a 200 Hz deadline loop doing nothing but wait for its ticks."""
    loop = asyncio.get_running_loop()
    start = due = loop.time()
    while due - start < seconds:
        due += 1.0 / RATE_HZ
        await asyncio.sleep(due - loop.time())
    return loop.time() - start


def measure(case: str, seconds: float, picks: int) -> dict[str, Any]:
    """One run of ``case`` in this interpreter: virtual s, wall s, speed-up (and for the full
    harvest, the stages' {label: [wall s, calls]})."""
    config = HarvestdConfig()
    stages = _timed_stages() if case == CASES[2] else None
    t0 = time.perf_counter()
    if case == CASES[0]:
        virtual_s = _plant_alone(config, seconds)
    elif case == CASES[1]:
        virtual_s = clock.run(_controller(config, seconds), realtime=False)
    elif case == CASES[2]:
        virtual_s = _harvest(config, picks)
    else:
        # Ten times as long: at 20 virtual s it would end in a few wall ms, too short to time.
        virtual_s = clock.run(_ticker(10 * seconds), realtime=False)
    wall_s = time.perf_counter() - t0
    figures: dict[str, Any] = {
        "virtual_s": virtual_s,
        "wall_s": wall_s,
        "speedup": virtual_s / wall_s,
    }
    if stages is not None:
        figures["stages"] = stages
    return figures


def _run_in(tree: Path, case: str, seconds: float, picks: int) -> dict[str, Any]:
    """``measure`` in a fresh interpreter that imports harvestd from ``tree``."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    args = ["--one", case, "--seconds", str(seconds), "--picks", str(picks)]
    out = subprocess.run(
        [sys.executable, __file__, *args], env=env, check=True, capture_output=True, text=True
    )
    figures: dict[str, Any] = json.loads(out.stdout.strip().splitlines()[-1])
    return figures


def _stage_split(runs: list[dict[str, Any]]) -> dict[str, tuple[float, int]]:
    """The median run's stages as {stage: (wall s, calls)}: the renderer apart from a new
    tree's static layers, the detector, the marker finder, and the rest of the wall time (the
    plant, the controller, the loop). Empty for a case without stages, or a tree without all."""
    if len(runs[0].get("stages", {})) < len(STAGES):
        return {}
    run = sorted(runs, key=lambda r: r["wall_s"])[len(runs) // 2]
    (static_s, static_n), (render_s, render_n), detect, marker = (
        run["stages"][label] for label, *_ in STAGES
    )
    split = {
        "render, a new tree's static layers": (static_s, int(static_n)),
        "render, each capture (the rest)": (render_s - static_s, int(render_n)),
        "apple detector": (detect[0], int(detect[1])),
        "marker finder": (marker[0], int(marker[1])),
    }
    rest = run["wall_s"] - render_s - detect[0] - marker[0]
    split["plant, controller, loop (the rest)"] = (rest, 0)
    return split


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument(
        "--seconds", type=float, default=20.0, help="virtual s, first two cases (x10, the last)"
    )
    parser.add_argument("--picks", type=int, default=60, help="picks of the full harvest")
    parser.add_argument("--against", type=Path, help="another tree to measure beside this one")
    parser.add_argument("--cases", default="0,1,2,3", help="which cases, by index")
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
        runs: dict[str, list[dict[str, Any]]] = {name: [] for name in trees}
        for _ in range(args.runs):
            for name, tree in trees.items():
                runs[name].append(_run_in(tree, case, args.seconds, args.picks))
        for name, tree in trees.items():
            speeds = [r["speedup"] for r in runs[name]]
            rows.append(
                {
                    "case": case,
                    "tree": name,
                    "commit": git_head(tree),
                    "runs": args.runs,
                    "virtual_s_per_run": runs[name][0]["virtual_s"],
                    "wall_s_median": statistics.median(r["wall_s"] for r in runs[name]),
                    "speedup_median": statistics.median(speeds),
                    "speedup_min": min(speeds),
                    "speedup_max": max(speeds),
                    "stages": _stage_split(runs[name]),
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
    split = [r for r in rows if r["stages"]]
    if split:
        show(
            "Where the full harvest's wall time went (its median run), each stage timed around "
            "its calls",
            ["tree", "stage", "wall s", "share", "calls", "ms per call"],
            [
                [
                    r["tree"],
                    label,
                    f"{wall_s:.2f}",
                    f"{100 * wall_s / r['wall_s_median']:.0f} %",
                    calls or "",
                    f"{1e3 * wall_s / calls:.1f}" if calls else "",
                ]
                for r in split
                for label, (wall_s, calls) in r["stages"].items()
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
