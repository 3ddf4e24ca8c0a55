"""Picks while N clients poll ``status`` as fast as they are answered: pick outcomes, the
control loop's tick timing during the picks, and what the daemon served.

A ``harvestd run`` on configs/sim.yaml (the simulated robot, on the wall clock) is started once;
for each N in --pollers, N connections poll ``status`` in a loop (each waits for its reply, then
asks again) while --picks picks at a fixed reachable point are made through the socket. The loop
figures are the daemon's own (``status`` ``control_loop``: the ticker's lateness after each
tick's deadline over the last move), taken after every pick; p99 is the worst over the picks.

Usage: .venv/bin/python bench/socket_load.py [--pollers 0 1 8 32 128] [--picks 3] [--write-doc]
Writes bench/results/socket_load.json; --write-doc rewrites the table in docs/safety.md.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from _common import machine, save, table

from harvestd.api import ControlClient
from harvestd.errors import ApiError, DaemonUnreachable

REPO = Path(__file__).resolve().parents[1]
TARGET = (0.9, 0.05, 0.05)  # base frame, m: reachable from home
DOC = REPO / "docs" / "safety.md"
BEGIN, END = "<!-- socket_load:begin -->", "<!-- socket_load:end -->"


async def _poll(path: Path, stop: asyncio.Event, served: list[int]) -> None:
    """One poller: status, as fast as it is answered, until ``stop``."""
    try:
        async with await ControlClient.connect(path, timeout_s=10.0) as client:
            while not stop.is_set():
                try:
                    await client.status()
                    served[0] += 1
                except ApiError:
                    served[1] += 1  # refused (busy)
    except DaemonUnreachable:
        served[1] += 1


async def _round(path: Path, pollers: int, picks: int) -> dict[str, Any]:
    stop = asyncio.Event()
    served = [0, 0]
    tasks = [
        asyncio.create_task(_poll(path, stop, served), name=f"poller-{i}") for i in range(pollers)
    ]
    outcomes: list[str] = []
    p99: list[float] = []
    overruns = 0
    t0 = time.perf_counter()
    cpu0 = _cpu_s()
    try:
        async with await ControlClient.connect(path, timeout_s=10.0) as operator:
            await asyncio.sleep(0.5)  # the pollers are at it
            for _ in range(picks):
                try:
                    reply = await operator.pick(TARGET)
                    outcomes.append(str(reply["records"][-1]["outcome"]))
                except ApiError as exc:
                    outcomes.append(f"{exc.code}:{exc.fault_kind}")
                    await operator.reset()
                timing = (await operator.status())["control_loop"]
                p99.append(float(timing.get("period_error_p99_ms", 0.0)))
                overruns += int(timing.get("overruns", 0))
    finally:
        stop.set()
        await asyncio.gather(*tasks, return_exceptions=True)
    wall = time.perf_counter() - t0
    return {
        "pollers": pollers,
        "outcomes": outcomes,
        # A miss at the fixed point (no apple there: no_seal, slipped) is no fault.
        "faults": sum(o not in ("picked", "no_seal", "slipped") for o in outcomes),
        "loop_p99_ms": max(p99, default=0.0),
        "overruns": overruns,
        "status_per_s": served[0] / wall,
        "refused": served[1],
        "daemon_cpu_pct": 100.0 * (_cpu_s() - cpu0) / wall,
    }


_DAEMON_PID = 0


def _cpu_s() -> float:
    """The daemon's CPU time so far (user + system), seconds."""
    fields = Path(f"/proc/{_DAEMON_PID}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


async def _wait_ready(path: Path, proc: subprocess.Popen[bytes]) -> None:
    deadline = time.monotonic() + 60.0
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise SystemExit(f"the daemon exited with {proc.returncode}")
        with contextlib.suppress(DaemonUnreachable, ApiError, OSError):
            async with await ControlClient.connect(path, timeout_s=1.0) as client:
                if (await client.status())["state"] == "idle":
                    return
        await asyncio.sleep(0.2)
    raise SystemExit("the daemon did not come up within 60 s")


async def _rounds(
    sock: Path, proc: subprocess.Popen[bytes], pollers: list[int], picks: int
) -> list[dict[str, Any]]:
    await _wait_ready(sock, proc)
    return [await _round(sock, n, picks) for n in pollers]


def _run(pollers: list[int], picks: int) -> list[dict[str, Any]]:
    """The daemon, started here and stopped after the rounds."""
    global _DAEMON_PID
    with tempfile.TemporaryDirectory(prefix="harvestd-load-") as home:
        sock, db = Path(home) / "h.sock", Path(home) / "picks.db"
        proc = subprocess.Popen(
            [sys.executable, "-m", "harvestd.cli", "run", "--config", "configs/sim.yaml",
             "--socket", str(sock), "--db", str(db)],
            cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )  # fmt: skip
        _DAEMON_PID = proc.pid
        try:
            return asyncio.run(_rounds(sock, proc, pollers, picks))
        finally:
            proc.terminate()
            proc.wait(30)


def _table(rows: list[dict[str, Any]]) -> str:
    return table(
        ["pollers", "picks faulted", "loop p99 (ms)", "overruns", "status/s", "refused",
         "daemon CPU"],
        [[r["pollers"], f"{r['faults']} of {len(r['outcomes'])}", f"{r['loop_p99_ms']:.2f}",
          r["overruns"], f"{r['status_per_s']:.0f}", r["refused"],
          f"{r['daemon_cpu_pct']:.0f} %"] for r in rows],
    )  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pollers", type=int, nargs="+", default=[0, 1, 8, 32, 128])
    parser.add_argument("--picks", type=int, default=3)
    parser.add_argument("--write-doc", action="store_true", help="rewrite docs/safety.md's table")
    args = parser.parse_args()
    rows = _run(args.pollers, args.picks)
    text = _table(rows)
    print(text)
    save("socket_load", {"machine": machine(), "picks": args.picks, "rounds": rows})
    if args.write_doc:
        doc = DOC.read_text()
        head, rest = doc.split(BEGIN, 1)
        _, tail = rest.split(END, 1)
        DOC.write_text(f"{head}{BEGIN}\n{text}\n{END}{tail}")


if __name__ == "__main__":
    main()
