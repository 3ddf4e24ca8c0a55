"""How much faster than real time the simulated robot runs.

Virtual seconds simulated per wall second (the "speed-up") for the plant driven by a 200 Hz
controller stand-in (each tick: read the counter, the BTL6 and the pressure, command both
servos), in a pick-like cycle (approach with the vacuum off, hold and return with it on), with
and without the camera rendering 30 frames/s. The median of several runs is reported.

    .venv/bin/python bench/sim_speed.py [--runs 5] [--seconds 20] [--camera-seconds 4]

Prints a table and writes bench/results/sim_speed.json.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import save, show

from harvestd import clock
from harvestd.config import HarvestdConfig
from harvestd.drivers.sim.backend import open_sim_robot

RATE_HZ = 200.0
CAMERA_HZ = 30.0
CYCLE_S = 4.0  # approach 2 s (vacuum off), hold 1 s, return 1 s (vacuum on)


async def _controller(config: HarvestdConfig, seconds: float, camera: bool) -> tuple[int, int]:
    async with open_sim_robot(config) as robot:
        loop = asyncio.get_running_loop()
        frames = 0

        async def film() -> None:
            nonlocal frames
            next_frame = loop.time()
            while True:
                await robot.camera.capture()
                frames += 1
                next_frame += 1.0 / CAMERA_HZ
                await asyncio.sleep(max(0.0, next_frame - loop.time()))

        filming = asyncio.create_task(film(), name="bench-camera") if camera else None
        try:
            start = next_tick = loop.time()
            ticks = 0
            vacuum = False
            while (now := loop.time()) - start < seconds:
                phase_s = (now - start) % CYCLE_S
                want_vacuum = phase_s >= 2.0
                if want_vacuum != vacuum:
                    vacuum = want_vacuum
                    await robot.vacuum.set(vacuum)
                    await robot.prismatic.set_target(0.3 if vacuum else 0.05)
                await robot.counter.read()
                await robot.prismatic.read_position()
                await robot.vacuum.read_pressure()
                w = 2.0 * math.pi * (now - start) / CYCLE_S
                await robot.servos.set_velocity(0.3 * math.sin(w), 0.2 * math.cos(w))
                ticks += 1
                next_tick += 1.0 / RATE_HZ
                await asyncio.sleep(max(0.0, next_tick - loop.time()))
        finally:
            if filming is not None:
                filming.cancel()
                await asyncio.gather(filming, return_exceptions=True)
        return ticks, frames


def _speedup(config: HarvestdConfig, seconds: float, camera: bool) -> tuple[float, int, int]:
    t0 = time.perf_counter()
    ticks, frames = clock.run(_controller(config, seconds, camera), realtime=False)
    return seconds / (time.perf_counter() - t0), ticks, frames


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--seconds", type=float, default=20.0, help="virtual s per run")
    parser.add_argument("--camera-seconds", type=float, default=4.0, help="virtual s, camera")
    args = parser.parse_args()
    config = HarvestdConfig()
    rows = []
    for name, seconds, camera in (
        ("plant + 200 Hz controller", args.seconds, False),
        ("plant + 200 Hz controller + camera 30 fps", args.camera_seconds, True),
    ):
        runs = [_speedup(config, seconds, camera) for _ in range(args.runs)]
        speeds = [r[0] for r in runs]
        rows.append(
            {
                "case": name,
                "virtual_s_per_run": seconds,
                "runs": args.runs,
                "speedup_median": statistics.median(speeds),
                "speedup_min": min(speeds),
                "speedup_max": max(speeds),
                "control_ticks_per_run": runs[0][1],
                "frames_per_run": runs[0][2],
            }
        )
    show(
        f"Speed-up: virtual seconds simulated per wall second, median of {args.runs} runs",
        ["case", "median x", "min x", "max x", "virtual s/run", "ticks/run", "frames/run"],
        [
            [
                r["case"],
                f"{r['speedup_median']:.1f}",
                f"{r['speedup_min']:.1f}",
                f"{r['speedup_max']:.1f}",
                f"{r['virtual_s_per_run']:g}",
                r["control_ticks_per_run"],
                r["frames_per_run"],
            ]
            for r in rows
        ],
    )
    out = save("sim_speed", {"substep_s": config.sim.substep_s, "rows": rows})
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
