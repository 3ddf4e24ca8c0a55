"""How long a `harvestd` command takes from its start to its exit: `estop` (on its default
socket, as an operator types it) and `status --socket` with no daemon there (so the time to
reach the socket, exit 5), `fk`, and `--help`, the whole command line. Each run is a fresh
interpreter; `--against DIR` times a checkout of another commit beside this one, run for run,
so both see the same load. Medians over the runs.

    .venv/bin/python bench/cli_start.py [--against DIR] [--runs 15]

Writes bench/results/cli_start.json.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import git_head, save, say, show

from harvestd.config.daemon import SOCKET_ENV

TREE = Path(__file__).resolve().parents[1]


def _cases(socket: str) -> dict[str, tuple[list[str], int]]:
    """Command name -> (arguments, the exit code it must end with)."""
    return {
        "estop (no daemon)": (["estop", "--reason", "bench"], 5),
        "status --socket (no daemon)": (["status", "--socket", socket], 5),
        "fk 10 5 0.1": (["fk", "10", "5", "0.1"], 0),
        "--help": (["--help"], 0),
    }


def _time(tree: Path, args: list[str], code: int, runtime_dir: str) -> float:
    """Wall seconds of one ``python -m harvestd.cli ARGS`` importing harvestd from ``tree``
    (run there: ``-m`` puts the working directory first on the path), the default control
    socket in ``runtime_dir``."""
    env = {k: v for k, v in os.environ.items() if k != SOCKET_ENV}
    env |= {"PYTHONPATH": str(tree), "RUNTIME_DIRECTORY": runtime_dir}
    command = [sys.executable, "-m", "harvestd.cli", *args]
    t0 = time.perf_counter()
    done = subprocess.run(command, cwd=tree, env=env, capture_output=True, check=False)
    elapsed = time.perf_counter() - t0
    if done.returncode != code:
        raise RuntimeError(f"{args} in {tree} exited {done.returncode}, not {code}")
    return elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=15, help="runs of each command (default 15)")
    parser.add_argument("--against", type=Path, help="another tree to time beside this one")
    args = parser.parse_args()
    trees = {"this tree": TREE}
    if args.against is not None:
        trees["against"] = args.against.resolve()
    heads = {name: git_head(tree) for name, tree in trees.items()}
    with tempfile.TemporaryDirectory() as scratch:
        cases = _cases(str(Path(scratch) / "no-daemon.sock"))
        seconds: dict[str, dict[str, list[float]]] = {n: {c: [] for c in cases} for n in trees}
        for _ in range(args.runs):
            for case, (argv, code) in cases.items():
                for name, tree in trees.items():  # run for run: both see the same load
                    seconds[name][case].append(_time(tree, argv, code, scratch))
    medians = {n: {c: statistics.median(v) for c, v in s.items()} for n, s in seconds.items()}
    headers = ["command", *(f"{name} ({heads[name]}), s" for name in trees)]
    if "against" in trees:
        headers.append("against / this")
    rows: list[list[Any]] = []
    for case in cases:
        row: list[Any] = [case, *(f"{medians[name][case]:.3f}" for name in trees)]
        if "against" in trees:
            row.append(f"{medians['against'][case] / medians['this tree'][case]:.1f}x")
        rows.append(row)
    show(f"Start to exit, median of {args.runs} fresh interpreters", headers, rows)
    say(f"python: {sys.executable}")
    payload = {"runs": args.runs, "trees": heads, "seconds": seconds, "median_s": medians}
    print(save("cli_start", payload))


if __name__ == "__main__":
    main()
