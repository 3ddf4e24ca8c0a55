"""Campaigns on a LocalCluster of 2 workers, tiny runs (one pick on a small scene): the table
does not depend on the workers, a killed worker's runs are redone, a resumed campaign
recomputes nothing it has."""

from __future__ import annotations

import contextlib
import importlib
import os
import signal
import sqlite3
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

pytest.importorskip("distributed")
pytest.importorskip("pyarrow")

from distributed import Client, SchedulerPlugin, Worker

from harvestd.campaign.engine import (
    RESULTS_FILE,
    WORKER_SWITCH_INTERVAL_S,
    CampaignResult,
    open_client,
    run_campaign,
)
from harvestd.campaign.spec import CampaignSpec, parse_spec
from harvestd.campaign.table import read_table

TINY = Path(__file__).with_name("tiny.yaml")
SPEC = (
    "base: tiny.yaml\n"
    "picks: 1\n"
    "seeds: [1, 2]\n"
    "axes:\n"
    "  gain:\n"
    "    fields: [control.k1_per_s, control.k2_per_s]\n"
    "    values: [4, 16]\n"
)
# The one column that is not the run's result: how long it took on the wall clock.
WALL = "wall_time_s"


def _spec() -> CampaignSpec:
    return parse_spec(SPEC, "tiny-sweep.yaml", TINY.parent)


def _warm() -> None:
    importlib.import_module("harvestd.cli.sim_cmd")


# A worker a test retires lets go of the scheduler's connections to it in the cluster's own
# time, which can be seconds on a loaded machine, and some only when they are collected: the
# leak check waits for them, and their collection's warning is distributed's, not this code's.
pytestmark = [
    pytest.mark.leak_grace(15.0),
    pytest.mark.filterwarnings("ignore::ResourceWarning"),
    pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning"),
]


@pytest.fixture(scope="module")
def client() -> Iterator[Client]:
    with open_client(2, dashboard_address=None) as c:
        c.run(_warm)  # the workers' imports, before any run is timed by a test
        yield c


def _http_server(dask_scheduler: Any) -> tuple[str, int, int]:
    """The scheduler's HTTP server: its address, port and mounted dashboard applications."""
    server = dask_scheduler.http_server
    return server.address, server.port, len(dask_scheduler.http_application.applications)


def _started_with(pid: int) -> list[bytes]:
    """A process's environment as it was started."""
    return Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")


def _housekeeping(dask_worker: Worker) -> tuple[bool, float]:
    """In a worker: whether it samples its threads for the profile, and its tick (s)."""
    profiling = "profile" in dask_worker.periodic_callbacks
    return profiling, dask_worker.periodic_callbacks["tick"].callback_time / 1000.0


def test_the_local_cluster_serves_no_dashboard_and_spares_its_workers() -> None:
    """``--dashboard none``: Dask's HTTP server (which it always starts, on 8787 by default)
    listens on the loopback only, on a free port, and mounts no dashboard. The workers start
    without the MALLOC_TRIM_THRESHOLD_ Dask's nanny would give them (8-15 % more CPU per run),
    read from each one's environment in ``/proc``, and without the profiler's sampling or the
    20 ms tick (``engine._LOCAL_CLUSTER_CONFIG``). A cluster of its own, closed in the test:
    the module's, young, opens connections past the leak check."""
    with open_client(2, dashboard_address=None) as client:
        address, port, dashboards = client.run_on_scheduler(_http_server)
        environs = [_started_with(nanny.pid) for nanny in client.cluster.workers.values()]
        housekeeping = sorted(client.run(_housekeeping).values())
    assert (address, port != 8787, dashboards) == ("127.0.0.1", True, 0)
    assert len(environs) == 2
    for environ in environs:
        assert b"OMP_NUM_THREADS=1" in environ  # the rest of Dask's pre-spawn environment
        assert not [v for v in environ if v.startswith(b"MALLOC_TRIM_THRESHOLD_=")]
    assert housekeeping == [(False, 0.5), (False, 0.5)]


def _run(client: Client, out: Path, **kwargs: Any) -> CampaignResult:
    return run_campaign(_spec(), out, lambda: contextlib.nullcontext(client), **kwargs)


def _table(result: CampaignResult) -> list[dict[str, Any]]:
    assert result.table is not None
    return [{k: v for k, v in r.items() if k != WALL} for r in read_table(result.table).rows]


@pytest.fixture(scope="module")
def reference(client: Client, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[Any]]:
    """The sweep on 2 workers: its results directory and its table."""
    out = tmp_path_factory.mktemp("two-workers")
    result = _run(client, out)
    assert (result.runs, result.computed, result.cached, result.failed) == (4, 4, 0, [])
    return out, _table(result)


def test_the_table_has_one_row_per_run_with_the_summary(reference: tuple[Path, list[Any]]) -> None:
    _, rows = reference
    assert [(r["run"], r["axis.gain"], r["seed"]) for r in rows] == [
        (0, 4, 1),
        (1, 4, 2),
        (2, 16, 1),
        (3, 16, 2),
    ]
    for r in rows:
        assert r["picks_attempted"] == 1
        assert r["law"] == "lyapunov"
        assert r["fault_set"] == "none"
        assert r["true_error_mm.mean"] is not None
        assert r["true_error_mm.yz.p95"] is not None
    # The seeds are different harvests, and the gains change the approach.
    assert rows[0]["true_error_mm.mean"] != rows[1]["true_error_mm.mean"]
    assert rows[0]["true_error_mm.mean"] != rows[2]["true_error_mm.mean"]


def _switch_interval() -> float:
    import sys

    return sys.getswitchinterval()


def test_the_workers_that_ran_the_campaign_take_the_gil_back_quickly(
    client: Client, reference: tuple[Path, list[Any]]
) -> None:
    """The runs' workers carry ``RunTuning``: their event loop thread is not kept waiting for
    the GIL for 5 ms at each wake-up, which slowed every run (``WORKER_SWITCH_INTERVAL_S``)."""
    intervals = list(client.run(_switch_interval).values())
    assert intervals == pytest.approx([WORKER_SWITCH_INTERVAL_S] * 2)  # kept in whole us
    assert _switch_interval() == 0.005  # this process, the client's, is left as it was


def test_a_resumed_campaign_recomputes_nothing(
    reference: tuple[Path, list[Any]], tmp_path: Path
) -> None:
    out, rows = reference

    def no_cluster() -> Any:
        raise AssertionError("every run had finished: no cluster was needed")

    again = run_campaign(_spec(), out, no_cluster)
    assert (again.computed, again.cached) == (0, 4)
    assert _table(again) == rows


def test_a_run_lost_from_the_results_is_the_only_one_recomputed(
    client: Client, reference: tuple[Path, list[Any]], tmp_path: Path
) -> None:
    out, rows = reference
    copy = tmp_path / "partial"
    copy.mkdir()
    with sqlite3.connect(out / RESULTS_FILE) as src, sqlite3.connect(copy / RESULTS_FILE) as dst:
        src.backup(dst)
        dst.execute("DELETE FROM runs WHERE key = ?", (rows[2]["key"],))
    resumed = _run(client, copy)
    assert (resumed.computed, resumed.cached) == (1, 3)
    assert _table(resumed) == rows


# A task's states at the scheduler from its submission until it has run.
UNFINISHED = frozenset({"waiting", "queued", "no-worker", "processing"})


class MostHeld(SchedulerPlugin):
    """On the scheduler: the most runs any one worker has held at once, and the most the
    scheduler has had unfinished at once."""

    name = "test-most-held"

    def start(self, scheduler: Any) -> None:
        self.scheduler = scheduler
        self.by_worker = 0
        self.unfinished = 0

    def transition(self, key: Any, start: str, finish: str, *args: Any, **kwargs: Any) -> None:
        tasks = self.scheduler.tasks
        if finish == "processing":
            worker = tasks[key].processing_on
            self.by_worker = max(self.by_worker, len(worker.processing))
        unfinished = sum(1 for ts in tasks.values() if ts.state in UNFINISHED)
        self.unfinished = max(self.unfinished, unfinished)


def _most_held(dask_scheduler: Any) -> tuple[int, int]:
    plugin = dask_scheduler.plugins[MostHeld.name]
    return int(plugin.by_worker), int(plugin.unfinished)


def _held(client: Client, out: Path) -> tuple[CampaignResult, tuple[int, int]]:
    """The campaign on ``client`` and ``MostHeld``'s figures for it."""
    client.register_plugin(MostHeld())
    try:
        return _run(client, out), client.run_on_scheduler(_most_held)
    finally:
        client.unregister_scheduler_plugin(MostHeld.name)


def test_each_local_worker_holds_one_run_at_a_time(client: Client, tmp_path: Path) -> None:
    """Runs of uneven length are not queued behind each other on one worker while another is
    idle: a run is handed out only when a worker thread is free, 4 runs on 2 one-thread
    workers included (Dask alone would give each worker 2 at once)."""
    result, (by_worker, unfinished) = _held(client, tmp_path)
    assert (result.computed, result.failed) == (4, [])
    assert (by_worker, unfinished) == (1, 2)


def test_a_scheduler_of_the_users_gets_every_run_at_once(
    client: Client, reference: tuple[Path, list[Any]], tmp_path: Path
) -> None:
    """Through its address (``--scheduler``), as the user's own cluster: all 4 runs are queued
    at its scheduler from the start (an adaptive cluster scales with that queue), and the table
    is the one the local cluster gave."""
    _, rows = reference
    with Client(client.scheduler.address) as theirs:  # type: ignore[no-untyped-call]
        assert theirs.cluster is None
        result, (_, unfinished) = _held(theirs, tmp_path)
    assert unfinished == 4
    assert _table(result) == rows


def _scale(client: Client, workers: int) -> None:
    cluster = client.cluster
    assert cluster is not None
    cluster.scale(workers)
    deadline = time.monotonic() + 60.0
    while len(client.scheduler_info()["workers"]) != workers:
        assert time.monotonic() < deadline, f"the cluster did not scale to {workers} workers"
        time.sleep(0.05)
    if workers == 0:
        # The scheduler forgets a worker before its nanny's watcher threads have ended.
        while any(t.name.startswith("AsyncProcess Dask Worker") for t in threading.enumerate()):
            assert time.monotonic() < deadline, "the workers' nannies did not end"
            time.sleep(0.05)


def test_one_worker_gives_the_same_table(
    client: Client, reference: tuple[Path, list[Any]], tmp_path: Path
) -> None:
    _, rows = reference
    _scale(client, 1)
    result = _run(client, tmp_path)
    assert result.workers == 1
    assert _table(result) == rows


def test_a_killed_workers_runs_are_redone(
    reference: tuple[Path, list[Any]], tmp_path: Path
) -> None:
    """A cluster of its own, closed in the test: the one killed and its nanny's replacement go
    with it, and so do the connections the killing thread's calls add to the client's pool
    (which the module's client would keep past the leak check)."""
    _, rows = reference
    killed: list[tuple[str, list[str]]] = []

    def kill_a_busy_worker(c: Client) -> None:
        def kill() -> None:
            deadline = time.monotonic() + 60.0
            while time.monotonic() < deadline:
                busy = {w: list(keys) for w, keys in c.processing().items() if keys}
                if busy:
                    worker, keys = next(iter(busy.items()))
                    pid = c.run(os.getpid, workers=[worker])[worker]
                    os.kill(pid, signal.SIGKILL)
                    killed.append((worker, [str(k) for k in keys]))
                    return
                time.sleep(0.02)

        threading.Thread(target=kill, daemon=True).start()

    with open_client(2, dashboard_address=None) as client:
        client.run(_warm)
        result = _run(client, tmp_path, on_client=kill_a_busy_worker)
        assert killed, "no worker was busy to be killed"
        worker, keys = killed[0]
        assert worker not in client.scheduler_info()["workers"]
    assert result.failed == []
    assert result.computed == 4
    # The runs it held are in the table, the same as where no worker died.
    assert any(k.startswith("run-") for k in keys)
    assert _table(result) == rows
