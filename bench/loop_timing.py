"""The control loop's tick timing on the wall clock: at 200, 500 and 1000 Hz while detection runs
on rendered frames, side by side with a naive ``await asyncio.sleep(period)`` loop under the same
load.

The deadline loop (``Ticker``: ``due += period``, woken by a timerfd) and the naive loop run one
after the other at each rate, each for ``--seconds``, with the perception worker process busy
detecting apples in 1280x720 frames from the synthetic camera (rendered beforehand) the whole
time.

    .venv/bin/python bench/loop_timing.py [--seconds 20]
"""

from __future__ import annotations

import argparse
import asyncio
import itertools
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import save, say, show

from harvestd import clock
from harvestd.config import HarvestdConfig
from harvestd.control.loop import Ticker
from harvestd.drivers.sim.backend import open_sim_robot
from harvestd.vision import PerceptionRunner


def _pct(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))] * 1e3


def _figures(
    start: float, period: float, wakes: list[float], dues: list[float], overruns: float
) -> dict[str, float]:
    """Interval error |wake_k - wake_k-1 - period| (jitter) and how far the last wake is behind
    the deadline it was meant for (drift), in ms."""
    intervals = [abs(b - a - period) for a, b in zip([start, *wakes], wakes, strict=False)]
    behind = [w - d for w, d in zip(wakes, dues, strict=True)]
    return {
        "ticks": float(len(wakes)),
        "p50_ms": _pct(intervals, 0.5),
        "p99_ms": _pct(intervals, 0.99),
        "max_ms": max(intervals) * 1e3,
        "overruns": overruns,
        "drift_ms": behind[-1] * 1e3,
    }


async def deadline_loop(rate_hz: float, seconds: float) -> dict[str, float]:
    period = 1.0 / rate_hz
    async with Ticker(period, max_overruns_in_row=10**9) as ticker:
        start = asyncio.get_running_loop().time()
        wakes: list[float] = []
        dues: list[float] = []
        while not wakes or wakes[-1] - start < seconds:
            tick = await ticker.next()
            wakes.append(tick.now_s)
            dues.append(tick.due_s)
        return _figures(start, period, wakes, dues, float(ticker.stats.overruns))


async def naive_loop(rate_hz: float, seconds: float) -> dict[str, float]:
    """``await asyncio.sleep(period)`` each tick, the loop most code starts with."""
    loop = asyncio.get_running_loop()
    period = 1.0 / rate_hz
    start = loop.time()
    wakes: list[float] = []
    while not wakes or wakes[-1] - start < seconds:
        await asyncio.sleep(period)
        wakes.append(loop.time())
    late = sum(1 for a, b in zip([start, *wakes], wakes, strict=False) if b - a > 2 * period)
    dues = [start + (k + 1) * period for k in range(len(wakes))]  # the grid it meant to keep
    return _figures(start, period, wakes, dues, float(late))


async def run(seconds: float) -> dict[str, dict[str, dict[str, float]]]:
    config = HarvestdConfig()
    results: dict[str, dict[str, dict[str, float]]] = {}
    detections: list[float] = []
    async with open_sim_robot(config) as robot:
        # Render before timing: on the robot the camera SDK delivers frames from its own thread;
        # here the synthetic camera would render in the event loop, which is not what is measured.
        frames = [await robot.camera.capture() for _ in range(4)]
    async with PerceptionRunner(config) as locate:
        stop = asyncio.Event()

        async def perceive() -> None:
            for frame in itertools.cycle(frames):
                if stop.is_set():
                    return
                t = time.perf_counter()
                await locate(frame)
                detections.append(time.perf_counter() - t)

        worker = asyncio.create_task(perceive(), name="bench-perception")
        await asyncio.sleep(1.0)  # worker warm
        try:
            for rate in (200.0, 500.0, 1000.0):
                results[f"{rate:.0f}"] = {
                    "deadline": await deadline_loop(rate, seconds),
                    "naive": await naive_loop(rate, seconds),
                }
        finally:
            stop.set()
            await worker
    results["perception"] = {
        "frames": {"count": float(len(detections)), "median_s": statistics.median(detections)}
    }
    return results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0)
    args = parser.parse_args()
    results = clock.run(run(args.seconds), realtime=True)
    rows = []
    for rate in ("200", "500", "1000"):
        for kind in ("deadline", "naive"):
            r = results[rate][kind]
            rows.append(
                [
                    rate,
                    kind,
                    f"{r['p50_ms']:.3f}",
                    f"{r['p99_ms']:.3f}",
                    f"{r['max_ms']:.3f}",
                    f"{r['overruns']:.0f}",
                    f"{r['drift_ms']:.1f}",
                ]
            )
    show(
        f"Tick interval error |dt - period| while perception runs ({args.seconds:.0f} s a row; "
        "drift: how far the last tick is behind the ideal grid)",
        ["Hz", "loop", "p50 ms", "p99 ms", "max ms", "overruns", "drift ms"],
        rows,
    )
    frames = results["perception"]["frames"]
    say(
        f"Perception beside the loop: {frames['count']:.0f} frames, median "
        f"{frames['median_s'] * 1e3:.0f} ms a frame."
    )
    path = save("loop_timing", {"seconds": args.seconds, "results": results})
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
