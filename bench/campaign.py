"""Campaign throughput: runs per minute on 1 and 2 local Dask workers, measured side by side
(alternating, on one warm cluster of each size), and the overhead per run against a bare
``harvestd sim`` (``run_sim`` in a warm process of its own, as a worker is, with no cluster in
it: the same runs one after another), and against the ``harvestd sim --config`` command run
once a run (what a shell loop over it pays, its start-up included). The machine's own scaling
is the same runs shared by two bare processes, each taking the next run as it finishes one.
Each repeat times them all on the same seeds, fresh for each repeat (each campaign has a
results file of its own, so nothing is cached), each pair of a ratio back to back. The ratios
are medians over the repeats of each repeat's ratio; the load is stated.

    .venv/bin/python bench/campaign.py [--picks 20] [--runs 8] [--repeats 3]

Writes bench/results/campaign.json.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import os
import queue
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

import psutil
import yaml
from _common import save, say, show
from distributed import Client

from harvestd import clock
from harvestd.campaign.engine import open_client, run_campaign
from harvestd.campaign.spec import CampaignSpec, parse_spec
from harvestd.cli.sim_cmd import run_sim
from harvestd.config import HarvestdConfig

# Wall seconds, the process's CPU-seconds, the running thread's (``_timed_runs``).
Timed = tuple[float, float, float]

# Runs per repeat timed again for where their CPU goes (``_outside_run``).
SPLIT_RUNS = 2


def _spec(picks: int, runs: int, first_seed: int) -> CampaignSpec:
    seeds = ", ".join(str(first_seed + i) for i in range(runs))
    return parse_spec(f"picks: {picks}\nseeds: [{seeds}]\n", "bench-campaign")


def _warm() -> None:
    from harvestd.perception.pipeline import make_detector

    make_detector(HarvestdConfig().perception)


def _tree_cpu_s() -> float:
    """CPU-seconds (user + system) of this process and all its children alive: both
    clusters' nannies and workers, and the bare processes. Time the host steals from the VM is
    in none of them, so this moves far less with the load than wall time."""
    me = psutil.Process()
    total = sum(me.cpu_times()[:2])
    ended = resource.getrusage(resource.RUSAGE_CHILDREN)  # the commands run and waited for
    total += ended.ru_utime + ended.ru_stime
    for child in me.children(recursive=True):
        with contextlib.suppress(psutil.Error):
            times = child.cpu_times()
            total += times.user + times.system
    return total


def _cpu_ticks() -> tuple[int, int]:
    """The machine's (stolen, all) CPU ticks so far (``/proc/stat``): what share of the CPU the
    host took from this VM between two readings."""
    fields = [int(v) for v in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    return fields[7], sum(fields[:8])


def _campaign_s(client: Client, spec: CampaignSpec) -> float:
    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        result = run_campaign(spec, Path(out), lambda: contextlib.nullcontext(client))
        elapsed = time.perf_counter() - t0
    if result.computed != len(spec.runs) or result.failed:
        raise RuntimeError(f"the campaign did not compute every run: {result}")
    return elapsed


def _runs(spec: CampaignSpec) -> list[tuple[str, int]]:
    return [(run.config_json, run.picks) for run in spec.runs]


def _timed_runs(runs: list[tuple[str, int]]) -> Timed:
    """The runs (configuration JSON, picks), one after another in this process: the wall
    seconds, the CPU-seconds of the whole process, and those of the thread that ran them."""
    wall, cpu, thread = time.perf_counter(), time.process_time(), time.thread_time()
    for config_json, picks in runs:
        config = HarvestdConfig.model_validate_json(config_json)
        clock.run(run_sim(config, picks, None), realtime=False)
    return (
        time.perf_counter() - wall,
        time.process_time() - cpu,
        time.thread_time() - thread,
    )


def _commands_s(runs: list[tuple[str, int]]) -> float:
    """Wall seconds for the runs as one ``harvestd sim --config FILE --picks N --json`` command
    each, one after another: each a fresh interpreter, as a shell loop over the command runs."""
    with tempfile.TemporaryDirectory() as scratch:
        files = []
        for i, (config_json, picks) in enumerate(runs):
            path = Path(scratch) / f"run-{i}.yaml"
            path.write_text(yaml.safe_dump(json.loads(config_json), sort_keys=False))
            files.append((path, picks))
        t0 = time.perf_counter()
        for path, picks in files:
            command = [sys.executable, "-m", "harvestd.cli", "sim", "--config", str(path)]
            subprocess.run(
                [*command, "--picks", str(picks), "--json"], check=True, stdout=subprocess.DEVNULL
            )
        return time.perf_counter() - t0


class BareProcess:
    """A warm interpreter of its own that times bare runs: the clusters' schedulers and
    nannies live in this one, and would take the CPU from runs timed here."""

    def __init__(self) -> None:
        self._proc = subprocess.Popen(
            [sys.executable, __file__, "--bare-worker"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )

    def start(self, runs: list[tuple[str, int]]) -> None:
        """Start the runs (configuration JSON, picks), one after another."""
        assert self._proc.stdin is not None
        self._proc.stdin.write(json.dumps(runs) + "\n")
        self._proc.stdin.flush()

    def timed(self) -> Timed:
        """``_timed_runs`` of the runs last started, once they have finished."""
        assert self._proc.stdout is not None
        answer = self._proc.stdout.readline()
        if not answer:
            raise RuntimeError(f"the bare process ended (exit {self._proc.wait()})")
        wall, cpu, thread = json.loads(answer)
        return wall, cpu, thread

    def timed_runs(self, runs: list[tuple[str, int]]) -> Timed:
        """``_timed_runs`` of ``runs``, run there."""
        self.start(runs)
        return self.timed()

    def __call__(self, spec: CampaignSpec) -> float:
        return self.timed_runs(_runs(spec))[0]

    def close(self) -> None:
        assert self._proc.stdin is not None
        self._proc.stdin.close()
        self._proc.wait(timeout=30)


def _bare_pair_s(pair: tuple[BareProcess, BareProcess], spec: CampaignSpec) -> float:
    """Wall seconds for the spec's runs shared between two bare processes at once, each taking
    the next run when it has finished its last, as the campaign's workers do: the machine's own
    scaling for this work, with no engine in it."""
    waiting: queue.SimpleQueue[tuple[str, int]] = queue.SimpleQueue()
    for run in _runs(spec):
        waiting.put(run)

    def drain(proc: BareProcess) -> None:
        with contextlib.suppress(queue.Empty):
            while True:
                proc.timed_runs([waiting.get_nowait()])

    t0 = time.perf_counter()
    with ThreadPoolExecutor(len(pair)) as pool:
        list(pool.map(drain, pair))
    return time.perf_counter() - t0


def _bare_worker() -> None:
    """``--bare-worker``: one JSON list of runs per line in, their ``_timed_runs`` out."""
    _warm()
    for line in sys.stdin:
        runs = [(config, picks) for config, picks in json.loads(line)]
        print(json.dumps(_timed_runs(runs)), flush=True)


def _outside_run(timed: Timed, runs: int) -> tuple[float, float]:
    """CPU-seconds per run of the thread that ran the runs, and of the process's other threads
    meanwhile (in a worker: its event loop, heartbeats and monitors, beside the run's own
    helper threads that a bare process has too)."""
    _, cpu, thread = timed
    return thread / runs, (cpu - thread) / runs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--picks", type=int, default=20, help="attempts per run (default 20)")
    parser.add_argument("--runs", type=int, default=8, help="runs per measurement (default 8)")
    parser.add_argument("--repeats", type=int, default=3, help="measurements of each (default 3)")
    parser.add_argument("--bare-worker", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.bare_worker:
        _bare_worker()
        return
    logging.getLogger("distributed").setLevel(logging.ERROR)
    _warm()
    times: dict[str, list[float]] = {
        "1 worker": [],
        "bare": [],
        "2 workers": [],
        "2 bare at once": [],
        "command a run": [],
    }
    cpu: dict[str, list[float]] = {k: [] for k in times}
    loads: list[float] = []
    split: dict[str, list[tuple[float, float]]] = {"1 worker": [], "bare": []}
    steal: list[float] = []
    with contextlib.ExitStack() as clusters:  # the clusters `harvestd campaign` makes
        bare = BareProcess()
        clusters.callback(bare.close)
        second = BareProcess()
        clusters.callback(second.close)
        clients = {
            n: clusters.enter_context(open_client(n, dashboard_address=None)) for n in (1, 2)
        }
        for c in clients.values():
            c.run(_warm)
        for repeat in range(args.repeats):
            # One set of seeds for them all, fresh each repeat: a run's time varies by 15 %
            # from seed to seed, which would swamp the engine's overhead.
            spec = _spec(args.picks, args.runs, 1000 + repeat * args.runs)
            measures: list[tuple[str, Callable[[CampaignSpec], float]]] = [
                ("1 worker", lambda s: _campaign_s(clients[1], s)),
                ("bare", bare),
                ("2 workers", lambda s: _campaign_s(clients[2], s)),
                ("2 bare at once", lambda s: _bare_pair_s((bare, second), s)),
                ("command a run", lambda s: _commands_s(_runs(s))),
            ]
            # Each pair that makes a ratio is timed back to back, and every other repeat in the
            # reverse order, so that a load that drifts over a repeat favours neither side.
            for name, measure in measures if repeat % 2 == 0 else reversed(measures):
                loads.append(os.getloadavg()[0])
                cpu0, (stolen0, all0) = _tree_cpu_s(), _cpu_ticks()
                times[name].append(measure(spec))
                cpu[name].append((_tree_cpu_s() - cpu0) / args.runs)
                stolen, every = _cpu_ticks()
                steal.append((stolen - stolen0) / max(every - all0, 1))
            # Where a run's CPU goes, on the worker and bare: its first SPLIT_RUNS runs again,
            # as one task on the 1-worker cluster and in the bare process.
            first = _runs(spec)[:SPLIT_RUNS]
            splits: list[tuple[str, Callable[[list[tuple[str, int]]], Timed]]] = [
                ("1 worker", lambda r: clients[1].submit(_timed_runs, r, pure=False).result()),
                ("bare", bare.timed_runs),
            ]
            for name, timed in splits if repeat % 2 == 0 else reversed(splits):
                split[name].append(_outside_run(timed(first), len(first)))
    per_min = {k: [60.0 * args.runs / t for t in v] for k, v in times.items()}
    med = {k: statistics.median(v) for k, v in per_min.items()}
    per_run = {k: statistics.median(v) / args.runs for k, v in times.items()}
    cpu_run = {k: statistics.median(v) for k, v in cpu.items()}

    def ratios(a: str, b: str) -> list[float]:
        """The time of ``b`` over that of ``a`` in each repeat: what ``a`` gains on ``b``."""
        return [tb / ta for ta, tb in zip(times[a], times[b], strict=True)]

    # Each ratio is taken within a repeat, on one set of seeds, its two sides back to back:
    # the median of those, not the ratio of two medians from different moments.
    scalings = ratios("2 workers", "1 worker")
    machines = ratios("2 bare at once", "bare")
    overheads = [r - 1.0 for r in ratios("bare", "1 worker")]
    scaling = statistics.median(scalings)
    machine = statistics.median(machines)
    overhead = statistics.median(overheads)
    overhead_s = overhead * per_run["bare"]
    show(
        f"Runs per minute, {args.runs} runs of {args.picks} picks per measurement, median of "
        f"{args.repeats} (each in turn: 1 worker, bare, 2 workers, 2 bare processes at once, "
        "and the command once a run; every other repeat in the reverse order)",
        ["", "runs/min (median)", "all", "s per run (median)", "CPU-s per run (median)"],
        [
            [
                k,
                f"{med[k]:.2f}",
                ", ".join(f"{v:.2f}" for v in per_min[k]),
                f"{per_run[k]:.1f}",
                f"{cpu_run[k]:.2f}",
            ]
            for k in times
        ],
    )

    def each(values: list[float], fmt: str) -> str:
        return ", ".join(format(v, fmt) for v in values)

    say(
        f"scaling: 2 workers give {scaling:.2f}x the runs per minute of 1 (goal >= 1.8x; "
        f"median of the repeats' {each(scalings, '.2f')})"
    )
    say(
        f"the machine's own: 2 bare processes at once give {machine:.2f}x the runs per minute "
        f"of 1 (no engine: the ceiling for the line above; {each(machines, '.2f')})"
    )
    say(
        f"overhead per run on 1 worker against a bare run: {overhead_s:+.2f} s, "
        f"{100 * overhead:+.1f} % of a {args.picks}-pick run (goal <= 5 %; "
        f"{each([100 * v for v in overheads], '+.1f')} %)"
    )
    against_command = per_run["1 worker"] / per_run["command a run"] - 1.0
    say(
        f"a run on 1 worker against `harvestd sim` run as a command once a run: "
        f"{per_run['1 worker'] - per_run['command a run']:+.2f} s, {100 * against_command:+.1f} % "
        "(the command's interpreter, imports and model each time: what a shell loop pays)"
    )
    cpu_overhead = cpu_run["1 worker"] / cpu_run["bare"] - 1.0
    say(
        f"CPU per run on 1 worker against a bare run: {100 * cpu_overhead:+.1f} % (every "
        "process of the bench counted, the idle ones too)"
    )
    thread = {k: statistics.median(t for t, _ in v) for k, v in split.items()}
    others = {k: statistics.median(o for _, o in v) for k, v in split.items()}
    engine_cpu = others["1 worker"] - others["bare"]
    say(
        f"CPU per run in the thread that ran it: {thread['1 worker']:.2f} s on the worker, "
        f"{thread['bare']:.2f} s bare (the same code: the gap is the host's); in the process's "
        f"other threads: {others['1 worker']:.3f} s on the worker, {others['bare']:.3f} s bare, "
        f"so the worker's own threads take {engine_cpu:+.3f} CPU-s a run, "
        f"{100 * engine_cpu / thread['bare']:+.1f} % (medians of {args.repeats} x {SPLIT_RUNS} "
        "runs, one task on the 1-worker cluster against the bare process)"
    )
    say(f"load average (1 min) at each measurement, in the order run: {each(loads, '.1f')}")
    say(
        "CPU the host took from this VM during each measurement (steal): "
        f"{each([100 * v for v in steal], '.0f')} %"
    )
    payload: dict[str, Any] = {
        "picks": args.picks,
        "runs": args.runs,
        "repeats": args.repeats,
        "seconds": times,
        "runs_per_min_median": med,
        "scaling": scaling,
        "scaling_per_repeat": scalings,
        "machine_scaling": machine,
        "machine_scaling_per_repeat": machines,
        "overhead_s_per_run": overhead_s,
        "overhead_fraction": overhead,
        "overhead_fraction_per_repeat": overheads,
        "against_command_fraction": against_command,
        "cpu_s_per_run": cpu,
        "cpu_overhead_fraction": cpu_overhead,
        "cpu_split_per_run": split,
        "worker_threads_cpu_s_per_run": engine_cpu,
        "load_1min": loads,
        "steal_fraction": steal,
    }
    print(save("campaign", payload))


if __name__ == "__main__":
    main()
