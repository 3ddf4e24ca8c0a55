"""How long one pick-log write holds the caller: inline at each synchronous level, and through
``ThreadedPickLog`` (the time ``write_pick`` holds the loop, and how late a 1 kHz loop wakes
while the writes run on the log's thread).

Usage: .venv/bin/python bench/picklog_insert.py [--n 200] [--dir DIR]
Writes bench/results/picklog_insert.json. ``--dir`` should be on the robot's own storage (the
default is a temporary directory, often tmpfs or a fast disk).
"""

from __future__ import annotations

import argparse
import asyncio
import math
import random
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import save, show

from harvestd.picklog import PickLog, Synchronous, ThreadedPickLog
from harvestd.records import PickRecord, Trace


def make_record(i: int, rng: random.Random) -> PickRecord:
    trace = Trace()
    for k in range(400):  # a 2 s approach at 200 Hz
        t = k * 0.005
        trace.append(
            t,
            mouth=(0.9 + rng.gauss(0, 1e-3), 0.1 + rng.gauss(0, 1e-3), 0.2 + rng.gauss(0, 1e-3)),
            ref_yz=(0.1, 0.2),
            joints=(0.05, -0.03, 0.2 + rng.gauss(0, 1e-4)),
            w_pan=0.3,
            w_tilt=-0.2,
        )
    return PickRecord(
        pick_id=f"p{i}",
        session_id="bench",
        wall_time=time.time(),
        outcome="picked",
        target_camera_m=(0.1, 0.2, 0.9),
        target_base_m=(0.9, 0.1, 0.2),
        detection_score=0.93,
        joints_target=(5.0, -3.0, 0.2),
        joints_final=(5.01, -2.99, 0.2),
        approach_error_m=0.004,
        phases_s={"detect": 0.3, "plan": 0.01, "approach": 2.0, "detach": 1.0, "return": 1.1},
        trace=trace,
    )


def quantile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, math.ceil(q * len(ordered)) - 1)]


def inline(
    directory: Path, synchronous: Synchronous, n: int, *, trace: bool = True
) -> dict[str, float]:
    rng = random.Random(1)
    records = [make_record(i, rng) for i in range(n)]
    if not trace:
        for record in records:
            record.trace = None
    times = []
    name = f"inline-{synchronous}-{trace}.db"
    with PickLog(directory / name, synchronous=synchronous) as log:
        for record in records:
            t0 = time.perf_counter()
            log.write_pick(record)
            times.append((time.perf_counter() - t0) * 1e3)
    return {
        "p50_ms": statistics.median(times),
        "p99_ms": quantile(times, 0.99),
        "max_ms": max(times),
    }


async def threaded(
    directory: Path, synchronous: Synchronous, n: int, *, write: bool = True
) -> dict[str, float]:
    rng = random.Random(1)
    records = [make_record(i, rng) for i in range(n)]
    lags: list[float] = []
    done = asyncio.Event()

    async def ticker() -> None:  # a 1 kHz loop: how late does it wake while writes run?
        loop = asyncio.get_running_loop()
        while not done.is_set():
            t0 = loop.time()
            await asyncio.sleep(0.001)
            lags.append((loop.time() - t0 - 0.001) * 1e3)

    task = asyncio.create_task(ticker(), name="bench-ticker")
    times = []
    if not write:
        await asyncio.sleep(n * 0.002)
        done.set()
        await task
        return {"loop_lag_p99_ms": quantile(lags, 0.99), "loop_lag_max_ms": max(lags)}
    log = ThreadedPickLog(directory / f"thread-{synchronous}.db", synchronous=synchronous)
    for record in records:
        t0 = time.perf_counter()
        log.write_pick(record)
        times.append((time.perf_counter() - t0) * 1e3)
        await log.drain()
    await log.aclose()
    done.set()
    await task
    return {
        "call_p50_ms": statistics.median(times),
        "call_max_ms": max(times),
        "loop_lag_p99_ms": quantile(lags, 0.99),
        "loop_lag_max_ms": max(lags),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=200)
    parser.add_argument("--dir", type=Path)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(dir=args.dir) as tmp:
        directory = Path(tmp)
        results: dict[str, dict[str, float]] = {
            "idle loop (no writes)": asyncio.run(threaded(directory, "full", args.n, write=False))
        }
        for sync in ("normal", "full"):
            results[f"inline {sync}"] = inline(directory, sync, args.n)
            results[f"inline {sync}, no trace"] = inline(directory, sync, args.n, trace=False)
            results[f"thread {sync}"] = asyncio.run(threaded(directory, sync, args.n))

    def ms(figures: dict[str, float], *keys: str) -> str:
        return next((f"{figures[k]:.3f}" for k in keys if k in figures), "-")

    show(
        f"One write of a record with a 400-tick trace, {args.n} writes a row: the time the "
        "caller waits, and how late a 1 kHz asyncio loop wakes meanwhile (ms)",
        ["write path", "caller p50", "caller p99", "caller max", "loop lag p99", "loop lag max"],
        [
            [
                mode,
                ms(figures, "p50_ms", "call_p50_ms"),
                ms(figures, "p99_ms"),
                ms(figures, "max_ms", "call_max_ms"),
                ms(figures, "loop_lag_p99_ms"),
                ms(figures, "loop_lag_max_ms"),
            ]
            for mode, figures in results.items()
        ],
    )
    where = str(args.dir) if args.dir else tempfile.gettempdir()
    out = save("picklog_insert", {"n": args.n, "dir": where, "results": results})
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
