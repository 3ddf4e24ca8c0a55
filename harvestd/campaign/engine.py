"""A campaign's runs as independent tasks on a Dask cluster (``distributed``).

Each run is one ``harvestd sim`` on virtual time (``run_sim``, the command's own code), seeded,
in a worker process with one thread: its result depends on its configuration and the code
alone, so it is the same on any worker of any machine. On a local cluster a run is handed out
only when a worker thread is free for it, so no run waits behind another while a worker is
idle; a scheduler of the user's gets every run at once, for its own queue (and an adaptive
cluster's scaling) to share out.
Runs already in the results file (``ResultStore``, by key) are not submitted again; each run
that finishes is written there at once, so a campaign stopped at any point resumes where it
stopped. A worker that dies is the engine's to handle: the scheduler hands its runs to
another worker (``distributed``'s ``allowed-failures``, 3 by default).
"""

from __future__ import annotations

import itertools
import logging
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

import dask.config
from distributed import Client, Future, LocalCluster, WorkerPlugin, as_completed

from harvestd import clock
from harvestd.campaign.spec import CampaignSpec, Run
from harvestd.campaign.store import ResultStore, run_key
from harvestd.campaign.table import row, write_table
from harvestd.campaign.version import code_version
from harvestd.cli.sim_cmd import run_sim
from harvestd.config import HarvestdConfig

RESULTS_FILE = "results.sqlite"
TABLE_FILE = "runs.parquet"

# (finished, to compute): called once before the first run finishes and after each one.
Progress = Callable[[int, int], None]

# Dask's nannies start their workers with MALLOC_TRIM_THRESHOLD_ set, to hand freed memory back
# to the system. Set, it also pins glibc's mmap threshold, so each large array a run allocates
# (the renderer's frames) is mapped afresh and its pages faulted in again: 8-15 % more CPU per
# run on this code (docs/campaigns.md). The local cluster's workers start without it.
# The local cluster's processes also keep their housekeeping to what a campaign uses. By
# default each worker samples its running thread's stack every 10 ms for the dashboard's
# profile (taking the GIL from the run each time), each process times its event loop every
# 20 ms, and each nanny reads its worker's memory every 100 ms; on two cores shared by the
# runs, the scheduler and the nannies, that is CPU the runs lack (docs/campaigns.md).
_LOCAL_CLUSTER_CONFIG: dict[str, object] = {
    "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None,
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "500ms",
    "distributed.admin.system-monitor.interval": "2s",
    "distributed.worker.memory.monitor-interval": "1s",
}


# A worker runs its task beside its own event loop thread, which wakes some 13 times a second
# (heartbeats, monitors) and then waits up to the interpreter's switch interval (5 ms by
# default) for the GIL, while the run's loop, polling for I/O thousands of times a second,
# lets go of the GIL and takes it back at each poll, waking the waiting thread each time. That
# cost a 20-pick run 12 % against the same run alone (docs/campaigns.md). At 0.1 ms the worker's
# thread has its turn at once, and the run goes as fast as in a process of its own.
WORKER_SWITCH_INTERVAL_S = 1e-4


class RunTuning(WorkerPlugin):
    """Installed on every worker of a campaign's cluster (``Client.register_plugin``, so on
    workers that join later too): the switch interval above while the worker runs."""

    name = "harvestd-run-tuning"

    def setup(self, worker: Any) -> None:
        self._was = sys.getswitchinterval()
        sys.setswitchinterval(WORKER_SWITCH_INTERVAL_S)

    def teardown(self, worker: Any) -> None:
        sys.setswitchinterval(self._was)


def _runs_to_hand_out(client: Client) -> int | None:
    """How many runs the workers may hold at once: on a ``LocalCluster``, one per thread (at
    least 1, a run then waiting for a worker); on another cluster, None (no limit).

    Dask hands a group of tasks no larger than twice the cluster's threads to the workers as
    they arrive, and a worker takes up to 1.1 times its threads (``worker-saturation``), so
    runs of uneven length would queue behind each other on one worker while another stands
    idle. A scheduler of the user's keeps every run, though: an adaptive cluster grows with
    the work queued at its scheduler, which runs held back here would hide from it."""
    cluster = client.cluster
    if not isinstance(cluster, LocalCluster):
        return None
    # The cluster's own copy of the scheduler's worker list, kept by its event loop: no call to
    # the scheduler (each would hold one of the client's pooled connections). Copied at once,
    # as that loop may change it meanwhile.
    workers = tuple(cluster.scheduler_info["workers"].values())
    return max(1, sum(int(w["nthreads"]) for w in workers))


@cache
def _quiet() -> None:
    """In a worker: warnings and errors only, as the CLI logs a harvest (once per process)."""
    from harvestd.logs import configure_logging

    configure_logging(level="WARNING", cache_logger_on_first_use=False)


def execute_run(config_json: str, picks: int) -> dict[str, Any]:
    """The task: one harvest of ``picks`` attempts on virtual time; its ``sim --json``
    summary and the code version that computed it."""
    _quiet()
    config = HarvestdConfig.model_validate_json(config_json)
    summary = clock.run(run_sim(config, picks, None), realtime=False)
    return {"code_version": code_version(), "summary": summary}


@dataclass(frozen=True, slots=True)
class Failure:
    """A run that raised: which, and why."""

    run: Run
    error: str


@dataclass(slots=True)
class CampaignResult:
    """What a campaign did: runs in all, computed now, found finished, and those that failed."""

    runs: int
    computed: int
    cached: int
    failed: list[Failure] = field(default_factory=list)
    table: Path | None = None
    results: Path | None = None
    dashboard: str | None = None
    workers: int = 0
    wall_time_s: float = 0.0


@contextmanager
def open_client(
    workers: int, scheduler: str | None = None, dashboard_address: str | None = ":8787"
) -> Iterator[Client]:
    """A client of the cluster at ``scheduler``, or of a ``LocalCluster`` of ``workers``
    single-threaded worker processes on this machine (closed on exit). ``dashboard_address``
    None: no dashboard, and the scheduler's HTTP server (health and metrics, which Dask always
    starts, by default on 8787) on a free port of the loopback only."""
    if scheduler is not None:
        with Client(scheduler) as client:  # type: ignore[no-untyped-call]
            yield client
        return
    no_dashboard = {"dashboard_address": "127.0.0.1:0"} if dashboard_address is None else {}
    with dask.config.set(_LOCAL_CLUSTER_CONFIG):  # the nannies pass it to their workers
        cluster = LocalCluster(  # type: ignore[no-untyped-call]
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            dashboard_address=dashboard_address,
            scheduler_kwargs=no_dashboard,
            silence_logs=logging.ERROR,
        )
    with cluster, Client(cluster) as client:  # type: ignore[no-untyped-call]
        yield client


def dashboard_link(client: Client) -> str | None:
    """The Dask dashboard's address, or None when the scheduler serves none."""
    services = client.scheduler_info().get("services", {})
    return str(client.dashboard_link) if "dashboard" in services else None


def run_campaign(
    spec: CampaignSpec,
    out_dir: Path,
    connect: Callable[[], Any],
    *,
    progress: Progress | None = None,
    on_client: Callable[[Client], None] | None = None,
) -> CampaignResult:
    """Run the campaign's unfinished runs, then write its table into ``out_dir``.

    ``connect()`` gives the client as a context manager (``open_client``'s, or one a caller
    holds); it is not called when every run has finished already. ``on_client`` is told the
    client once it is connected (the CLI prints the dashboard's link)."""
    started = time.perf_counter()
    out_dir.mkdir(parents=True, exist_ok=True)
    version = code_version()
    keys = [run_key(run.config_json, run.picks, version) for run in spec.runs]
    result = CampaignResult(runs=len(spec.runs), computed=0, cached=0)
    with ResultStore(out_dir / RESULTS_FILE) as store:
        finished = store.finished(keys)
        todo: dict[str, Run] = {}
        for run, key in zip(spec.runs, keys, strict=True):
            if key not in finished:
                todo.setdefault(key, run)  # two runs of one configuration are one task
        result.cached = len(spec.runs) - sum(1 for k in keys if k not in finished)
        if todo:
            with connect() as client:
                result.dashboard = dashboard_link(client)
                result.workers = len(client.scheduler_info().get("workers", {}))
                if on_client is not None:
                    on_client(client)
                _compute(client, todo, version, store, finished, result, progress)
        rows = [
            row(run, key, version, finished[key])
            for run, key in zip(spec.runs, keys, strict=True)
            if key in finished
        ]
    result.computed = sum(1 for k in keys if k in todo and k in finished)
    result.results = out_dir / RESULTS_FILE
    result.table = out_dir / TABLE_FILE
    write_table(result.table, rows, spec.axes, spec.source)
    result.wall_time_s = time.perf_counter() - started
    return result


def _compute(
    client: Client,
    todo: dict[str, Run],
    version: str,
    store: ResultStore,
    finished: dict[str, dict[str, Any]],
    result: CampaignResult,
    progress: Progress | None,
) -> None:
    """Hand ``todo`` to the workers (on a local cluster, a run to each free worker thread), and
    keep each run as it finishes."""
    client.register_plugin(RunTuning())
    waiting = iter(todo.items())
    futures: dict[Future[dict[str, Any]], str] = {}
    running = as_completed(raise_errors=False)  # type: ignore[no-untyped-call]

    def hand_out() -> None:
        most = _runs_to_hand_out(client)
        free = None if most is None else max(0, most - len(futures))  # futures: out now
        for key, run in itertools.islice(waiting, free):
            future = client.submit(
                execute_run, run.config_json, run.picks, key=f"run-{key}", pure=False
            )
            futures[future] = key
            running.add(future)  # type: ignore[no-untyped-call]

    hand_out()
    done = 0
    if progress is not None:
        progress(done, len(todo))
    for future in running:
        key = futures.pop(future)
        hand_out()
        run = todo[key]
        if future.status == "error":
            exc = future.exception()
            result.failed.append(Failure(run, f"{type(exc).__name__}: {exc}"))
        else:
            answer = future.result()
            if answer["code_version"] != version:
                result.failed.append(
                    Failure(
                        run,
                        f"the worker runs harvestd {answer['code_version']}, "
                        f"the campaign {version}",
                    )
                )
            else:
                store.put(key, version, run.picks, run.config_json, answer["summary"])
                finished[key] = answer["summary"]
        future.release()
        done += 1
        if progress is not None:
            progress(done, len(todo))
