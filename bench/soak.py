"""A long harvest with faults injected at random: N simulated picks on virtual time.

Every fault of the simulator (with random parameters and a random duration), stop and e-stop
arrive at random (seeded, exponential gaps). After a harvest ends in ``faulted`` or ``stopped``
the operator's routine runs: wait for the cause to clear, ``reset`` (again if refused),
``home``; after a fault that lost the pan/tilt reference, push the arm home by hand and
``home(declare=True)`` (which also leaves ``faulted``: counts left past a joint limit refuse a
plain reset); when the tree section is done the platform moves on. Lost steps leave the arm off
its counted pose with no fault, which no software check can see (docs/safety.md); so when the
plant's truth shows the homed arm more than ``--rereference-mm`` off its home, the soak does
what the operator must: put the arm home by hand and declare it (counted as ``rereferenced``).

Watched, after a warm-up: unhandled exceptions, asyncio tasks, open file descriptors, the
length of every container attribute in reach (session, supervisor, world, devices, renderer),
resident memory (``/proc/self/statm``). Also the worst time to the safe state over the fault
matrix (``tests/faults/matrix.py``).

Resident memory: the camera's frames are 1-22 MB arrays. With glibc's default adaptive mmap
threshold, freed frames stay in the heap and RSS wanders by tens of MB with fragmentation,
whatever is live; so the soak re-runs itself with ``MALLOC_MMAP_THRESHOLD_=1048576`` (blocks of
1 MiB and more are mmapped and returned when freed) and RSS follows what is really held.
``--default-malloc`` measures with the default allocator instead.

    .venv/bin/python bench/soak.py [--picks 10000] [--seed 1] [--fault-gap-s 30]
        [--warmup-picks 1500] [--no-matrix] [--default-malloc] [--write-doc]
    .venv/bin/python bench/soak.py --doc-only   # docs/safety.md from bench/results/soak.json

Prints a table and writes bench/results/soak.json.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import gc
import json
import logging
import math
import os
import random
import resource
import sys
import time
from collections import Counter, deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # tests.faults: the matrix

from _common import save, table

from harvestd import clock
from harvestd.config import HarvestdConfig
from harvestd.config.overrides import with_overrides
from harvestd.config.sim import FAULT_NAMES
from harvestd.drivers.sim.backend import SimRobot, open_sim_robot
from harvestd.drivers.sim.world import World
from harvestd.errors import HarvestdError, NotReady, ResetRefused
from harvestd.events import Event, RecordEvent
from harvestd.logs import configure_logging
from harvestd.session import PickSession
from harvestd.vision import PerceptionRunner
from tests.faults.by_hand import push_home_by_hand
from tests.faults.detectable import counted_joints
from tests.faults.matrix import run_case, worst_times
from tests.faults.specs import cases

COMMANDS = ("stop", "e-stop")
_CHUNK = 25  # picks per harvest call: between calls the operator looks at the arm
PAGE = os.sysconf("SC_PAGE_SIZE")
_MMAP_ENV = "MALLOC_MMAP_THRESHOLD_"
_MMAP_BYTES = "1048576"


def rss_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * PAGE


def open_fds() -> int:
    return len(os.listdir("/proc/self/fd"))


class _CountingHandler(logging.Handler):
    """Counts log records by level (the soak's logs go nowhere else)."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.counts: Counter[str] = Counter()

    def emit(self, record: logging.LogRecord) -> None:
        self.counts[record.levelname] += 1


@dataclass
class Soak:
    picks: int
    seed: int
    fault_gap_s: float
    warmup_picks: int
    rereference_m: float
    injected: Counter[str] = field(default_factory=Counter)
    fatal: Counter[str] = field(default_factory=Counter)
    outcomes: Counter[str] = field(default_factory=Counter)
    unhandled: list[str] = field(default_factory=list)
    resets_refused: int = 0
    not_ready: int = 0  # a recovery step the session's state refused
    homing_failed: int = 0
    declared: int = 0
    stuck: str | None = None
    rereferenced: int = 0
    platform_moves: int = 0
    samples: list[dict[str, Any]] = field(default_factory=list)
    baseline: dict[str, Any] | None = None


def _fault_params(rng: random.Random, name: str) -> dict[str, Any]:
    params: dict[str, Any] = {"duration_s": round(rng.uniform(0.2, 3.0), 3)}
    if name == "link-loss":
        params["board"] = rng.choice(["pulse", "counter", "both"])
    elif name in ("counter-stall", "lost-steps"):
        params["axis"] = rng.choice(["pan", "tilt", "both"])
        if name == "lost-steps":
            params["fraction"] = round(rng.uniform(0.02, 0.3), 3)
    return params


async def _chaos(soak: Soak, robot: SimRobot, session: PickSession, rng: random.Random) -> None:
    """Inject a random fault (or operator command) after each random gap."""
    loop = asyncio.get_running_loop()
    world = robot.world
    names = (*FAULT_NAMES, *COMMANDS)
    while True:
        await asyncio.sleep(rng.expovariate(1.0 / soak.fault_gap_s))
        name = rng.choice(names)
        if session.state in ("faulted", "stopped"):
            continue  # the operator is already on it
        soak.injected[name] += 1
        if name == "stop":
            session.request_stop("soak")
        elif name == "e-stop":
            session.request_estop("soak")
        else:
            world.advance_to(loop.time())
            world.faults.inject(name, **_fault_params(rng, name))


def _category(session: PickSession) -> str:
    """What a harvest ended in: the kind of the fault that holds the session (``stopped`` for
    a stop), with who saw it when the supervisor did."""
    fault = session.fault
    if session.state == "stopped" or fault is None:
        return session.state
    return f"{fault.by}: {fault.kind}" if fault.by else str(fault.kind)


async def _until_clear(robot: SimRobot) -> None:
    world = robot.world
    loop = asyncio.get_running_loop()
    while True:
        world.advance_to(loop.time())
        if not world.faults.active_names():
            return
        await asyncio.sleep(0.1)


async def _recover(soak: Soak, robot: SimRobot, session: PickSession) -> None:
    """The operator's routine after a fault or a stop: wait for the cause to clear, reset (to
    ``unhomed``), home; after a lost pan/tilt reference (the counts may be anywhere, past a
    limit even), put the arm home by hand and declare it, which also leaves ``faulted``."""
    for _ in range(100):
        await _until_clear(robot)
        try:
            if session.reference_lost is not None:
                soak.declared += 1
                push_home_by_hand(robot)
                await session.home(declare=True)
            else:
                if session.state in ("faulted", "stopped"):
                    await session.reset()
                await session.home()
        except ResetRefused:
            soak.resets_refused += 1
        except NotReady:
            soak.not_ready += 1
        except HarvestdError:
            soak.homing_failed += 1
        else:
            return
        await asyncio.sleep(0.5)
    raise Stuck(f"could not recover from {session.state}: {session.fault_reason}")


class Stuck(Exception):
    """The operator's routine could not bring the session back."""


async def _rereference_if_needed(soak: Soak, robot: SimRobot, session: PickSession) -> None:
    """Counts lost without any fault (lost steps) leave the arm off its counted pose. When the
    plant's truth shows the arm more than ``rereference_m`` off where the counter says, do what
    the operator does once the misses show: drive home, put it home by hand, declare it."""
    if session.state != "idle":
        return
    world = robot.world
    loop = asyncio.get_running_loop()
    world.advance_to(loop.time())
    config = session.config
    truth = world.joint_truth()
    pan, tilt = counted_joints(config, (world.pan.counted, world.tilt.counted))
    off_m = config.arm.d3_m * math.hypot(truth.pan_rad - pan, truth.tilt_rad - tilt)
    if off_m <= soak.rereference_m:
        return
    try:
        await session.home()
        push_home_by_hand(robot)
        await session.home(declare=True)
    except HarvestdError:
        return  # a fault struck meanwhile: the next round recovers from it
    soak.rereferenced += 1


_CONTAINERS = (list, dict, set, deque, bytearray)


def _sizes(prefix: str, obj: object) -> dict[str, int]:
    """The length of every container attribute of ``obj`` (its growing structures)."""
    names = list(getattr(obj, "__dict__", {}))
    for cls in type(obj).__mro__:
        names += [n for n in getattr(cls, "__slots__", ()) if isinstance(n, str)]
    out = {}
    for name in dict.fromkeys(names):
        value = getattr(obj, name, None)
        if isinstance(value, _CONTAINERS):
            out[f"{prefix}.{name}"] = len(value)
    return out


def _sample(soak: Soak, robot: SimRobot, session: PickSession, wall_s: float) -> dict[str, Any]:
    world = robot.world
    sizes: dict[str, int] = {}
    for prefix, obj in (
        ("session", session),
        ("session.session", session.session),
        ("supervisor", session.supervisor),
        ("feedback", session.feedback),
        ("world", world),
        ("world.vacuum", world.vacuum),
        ("world.faults", world.faults),
        ("world.scene", world.scene),
        ("world.pulse_board", world.pulse_board),
        ("camera.renderer", getattr(robot.camera, "_renderer", None)),
        *((f"robot.{d.__class__.__name__}", d) for d in robot.devices()),
    ):
        if obj is not None:
            sizes.update(_sizes(prefix, obj))
    return {
        "picks": session.session.picks_attempted,
        "wall_s": round(wall_s, 1),
        "sim_s": round(world.elapsed_s, 1),
        "rss_mb": round(rss_bytes() / 2**20, 2),
        "tasks": len(asyncio.all_tasks()),
        "fds": open_fds(),
        "gc_objects": len(gc.get_objects()),
        "sizes": sizes,
        "tree_sections": _tree_sections(world),
    }


def _tree_sections(world: World) -> int:
    """Tree sections the platform has been at (apple ids run on from one section to the next)."""
    ids = [a.apple_id for a in world.scene.apples]
    per_tree = max(1, world.config.sim.scene.apples)
    return (max(ids, default=-1) + 1 + per_tree - 1) // per_tree


async def run_soak(soak: Soak, config: HarvestdConfig) -> dict[str, Any]:
    rng = random.Random(soak.seed)
    wall0 = time.perf_counter()
    async with open_sim_robot(config) as robot, PerceptionRunner(config) as locate:

        def on_event(event: Event) -> None:
            if isinstance(event, RecordEvent):
                soak.outcomes[event.outcome] += 1

        session = PickSession(config, robot, locate, on_event=on_event)
        async with session:
            chaos = asyncio.create_task(_chaos(soak, robot, session, rng), name="soak-chaos")
            try:
                await _harvest_all(soak, robot, session, wall0)
                gc.collect()
                # Sampled as the warm-up was: with the chaos task still there.
                end = _sample(soak, robot, session, time.perf_counter() - wall0)
            finally:
                chaos.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await chaos
    # Everything the soak started is gone once the robot is closed.
    end["tasks_after_close"] = len(asyncio.all_tasks())
    end["fds_after_close"] = open_fds()
    return end


async def _harvest_all(soak: Soak, robot: SimRobot, session: PickSession, wall0: float) -> None:
    next_sample = soak.warmup_picks
    step = max(1, soak.picks // 20)
    while (done := session.session.picks_attempted) < soak.picks:
        before = done
        try:
            if session.state != "idle":
                await _recover(soak, robot, session)
            await session.harvest(min(soak.picks, done + _CHUNK))
            await _rereference_if_needed(soak, robot, session)
        except Stuck as exc:
            soak.stuck = str(exc)
            return  # the figures up to here are still reported
        except Exception as exc:  # the soak's finding: anything the session let escape
            soak.unhandled.append(f"{type(exc).__name__}: {exc}")
            if len(soak.unhandled) > 50:
                raise
        if session.state in ("faulted", "stopped"):
            soak.fatal[_category(session)] += 1
        elif (
            session.state == "idle"
            and session.session.picks_attempted == before
            and robot.platform is not None
        ):
            await robot.platform.advance()  # this section gave nothing more
            soak.platform_moves += 1
        if session.session.picks_attempted >= next_sample:
            gc.collect()
            sample = _sample(soak, robot, session, time.perf_counter() - wall0)
            if soak.baseline is None:
                soak.baseline = sample
            soak.samples.append(sample)
            save("soak_progress", {"series": soak.samples, "outcomes": dict(soak.outcomes)})
            print(
                f"  {sample['picks']:6d} picks  wall {sample['wall_s']:7.1f} s  sim "
                f"{sample['sim_s']:8.0f} s  rss {sample['rss_mb']:.1f} MB  tasks "
                f"{sample['tasks']}  fds {sample['fds']}",
                file=sys.stderr,
                flush=True,
            )
            next_sample = sample["picks"] + step


def _matrix_worst() -> dict[str, Any]:
    results = [run_case(key, point) for key, point in cases()]
    return worst_times(results)


DOC = Path(__file__).resolve().parent.parent / "docs" / "safety.md"
DOC_BEGIN = "<!-- soak:begin (written by bench/soak.py --write-doc) -->"
DOC_END = "<!-- soak:end -->"


def write_doc(payload: dict[str, Any]) -> None:
    """The soak's figures into docs/safety.md, between its markers."""
    base, end = payload["warmup"], payload["end"]
    machine = payload.get("machine", {})
    grown = payload["structures_grown_after_warmup"]
    rows = [
        ["picks attempted", f"{sum(payload['outcomes'].values())}"],
        ["outcomes", ", ".join(f"{k} {v}" for k, v in sorted(payload["outcomes"].items()))],
        ["faults injected", ", ".join(f"{k} {v}" for k, v in sorted(payload["injected"].items()))],
        [
            "harvests ended in",
            ", ".join(f"{k} {v}" for k, v in sorted(payload["ended_in"].items())),
        ],
        ["resets refused (cause still there)", str(payload["resets_refused"])],
        ["home declared after a lost reference", str(payload["declared_home"])],
        ["stuck (could not recover)", str(payload["stuck"] or "no")],
        ["re-referenced after unseen lost steps", str(payload["rereferenced"])],
        ["unhandled exceptions", str(len(payload["unhandled_exceptions"]))],
        ["tree sections", str(payload["tree_sections"])],
        ["simulated / wall time", f"{payload['sim_s']:.0f} s / {payload['wall_s']:.0f} s"],
        [f"RSS at {base['picks']} picks -> end", f"{base['rss_mb']:.1f} -> {end['rss_mb']:.1f} MB"],
        [
            "asyncio tasks, open fds",
            f"{base['tasks']} -> {end['tasks']}, {base['fds']} -> {end['fds']}",
        ],
        ["gc objects", f"{base['gc_objects']} -> {end['gc_objects']}"],
        *[[f"`{k}`", f"{a} -> {b}"] for k, (a, b) in sorted(grown.items())],
    ]
    if not grown:
        rows.append(["containers grown after warm-up", "none"])
    matrix = payload.get("matrix_worst")
    if matrix:
        rows.append(
            [
                "matrix: worst detectable -> safe",
                f"{matrix['reaction_ms']:.1f} ms ({matrix['reaction_case']})",
            ]
        )
    lines = [
        DOC_BEGIN,
        "",
        f"Measured {machine.get('date_utc', '?')} UTC on {machine.get('cpus', '?')} CPUs "
        f"({machine.get('machine', '?')}, Python {machine.get('python', '?')}), seed "
        f"{payload['seed']}, malloc mmap threshold {payload['malloc_mmap_threshold']}:",
        "",
        "| soak | value |",
        "|---|---|",
        *[f"| {a} | {b} |" for a, b in rows],
        "",
        DOC_END,
    ]
    text = DOC.read_text()
    start, stop = text.index(DOC_BEGIN), text.index(DOC_END) + len(DOC_END)
    DOC.write_text(text[:start] + "\n".join(lines) + text[stop:])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--picks", type=int, default=10_000)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--fault-gap-s", type=float, default=30.0, help="mean virtual s")
    # The bounded structures (the session's last 1000 records, the plant's last 1000 vacuum
    # events) are full by then: growth after it is growth without bound.
    parser.add_argument("--warmup-picks", type=int, default=1500)
    parser.add_argument("--rereference-mm", type=float, default=20.0, help="see the top")
    parser.add_argument("--no-matrix", action="store_true", help="skip the matrix's worst case")
    parser.add_argument("--default-malloc", action="store_true", help="see the top")
    parser.add_argument("--write-doc", action="store_true", help="figures into docs/safety.md")
    parser.add_argument("--doc-only", action="store_true", help="docs/safety.md from the JSON")
    args = parser.parse_args()
    if args.doc_only:
        write_doc(
            json.loads((Path(__file__).resolve().parent / "results" / "soak.json").read_text())
        )
        return
    if not args.default_malloc and os.environ.get(_MMAP_ENV) != _MMAP_BYTES:
        os.execve(
            sys.executable, [sys.executable, *sys.argv], {**os.environ, _MMAP_ENV: _MMAP_BYTES}
        )

    counting = _CountingHandler()
    configure_logging(json=True, level="WARNING", stream=open(os.devnull, "w"))  # noqa: SIM115
    logging.getLogger().addHandler(counting)

    config = with_overrides(HarvestdConfig(), {"sim": {"seed": args.seed}})
    soak = Soak(
        args.picks,
        args.seed,
        args.fault_gap_s,
        min(args.warmup_picks, args.picks),
        args.rereference_mm / 1000.0,
    )
    wall0 = time.perf_counter()
    cpu0 = resource.getrusage(resource.RUSAGE_SELF)
    print(
        f"soak: {args.picks} picks, seed {args.seed}, a fault every ~{args.fault_gap_s} s",
        file=sys.stderr,
    )
    end = clock.run(run_soak(soak, config), realtime=False)
    wall = time.perf_counter() - wall0
    cpu1 = resource.getrusage(resource.RUSAGE_SELF)
    base = soak.baseline or end
    growth = {key: end[key] - base[key] for key in ("rss_mb", "tasks", "fds", "gc_objects")}
    grown = {
        key: [base["sizes"].get(key, 0), size]
        for key, size in end["sizes"].items()
        if size > base["sizes"].get(key, 0)
    }
    attempted = sum(soak.outcomes.values())
    payload: dict[str, Any] = {
        "picks": args.picks,
        "seed": args.seed,
        "fault_gap_s": args.fault_gap_s,
        "malloc_mmap_threshold": os.environ.get(_MMAP_ENV, "glibc default (adaptive)"),
        "wall_s": round(wall, 1),
        "cpu_s": round(cpu1.ru_utime + cpu1.ru_stime - cpu0.ru_utime - cpu0.ru_stime, 1),
        "sim_s": end["sim_s"],
        "outcomes": dict(soak.outcomes),
        "success_rate": round(soak.outcomes["picked"] / attempted, 4) if attempted else None,
        "injected": dict(soak.injected),
        "ended_in": dict(soak.fatal),
        "resets_refused": soak.resets_refused,
        "recovery_not_ready": soak.not_ready,
        "homing_failed": soak.homing_failed,
        "declared_home": soak.declared,
        "stuck": soak.stuck,
        "rereferenced": soak.rereferenced,
        "platform_moves_by_soak": soak.platform_moves,
        "tree_sections": end["tree_sections"],
        "unhandled_exceptions": soak.unhandled,
        "log_records": dict(counting.counts),
        "warmup": base,
        "end": end,
        "growth_after_warmup": growth,
        "structures_grown_after_warmup": grown,
        "rss_growth_mb": round(end["rss_mb"] - base["rss_mb"], 2),
        "series": soak.samples,
        "matrix_worst": None,
    }
    save("soak", payload)  # the soak's figures are kept whatever the matrix does next
    rows = [
        ["picks attempted", attempted],
        ["picked", f"{soak.outcomes['picked']} ({(payload['success_rate'] or 0) * 100:.1f}%)"],
        ["faults injected", sum(soak.injected.values())],
        ["harvests ended faulted/stopped", sum(soak.fatal.values())],
        ["resets refused (cause still there)", soak.resets_refused],
        ["recovery steps refused (not ready)", soak.not_ready],
        ["homing faulted", soak.homing_failed],
        ["home declared after a lost reference", soak.declared],
        ["stuck (could not recover)", soak.stuck or "no"],
        ["re-referenced after unseen lost steps", soak.rereferenced],
        ["unhandled exceptions", len(soak.unhandled)],
        ["tree sections harvested", end["tree_sections"]],
        ["simulated time", f"{end['sim_s']:.0f} s"],
        ["wall time", f"{wall:.0f} s"],
        ["RSS after warm-up -> end", f"{base['rss_mb']:.1f} -> {end['rss_mb']:.1f} MB"],
        ["asyncio tasks warm-up -> end", f"{base['tasks']} -> {end['tasks']}"],
        ["open fds warm-up -> end", f"{base['fds']} -> {end['fds']}"],
        [
            "tasks, fds after the robot closed",
            f"{end['tasks_after_close']}, {end['fds_after_close']}",
        ],
    ]
    rows.append(["gc objects warm-up -> end", f"{base['gc_objects']} -> {end['gc_objects']}"])
    for key, (before, after) in sorted(grown.items()):
        rows.append([f"len({key}) warm-up -> end", f"{before} -> {after}"])
    if not grown:
        rows.append(["containers grown after warm-up", "none"])
    if not args.no_matrix:
        matrix = payload["matrix_worst"] = _matrix_worst()
        rows.append(
            [
                "matrix: worst detectable -> safe",
                f"{matrix['reaction_ms']:.1f} ms ({matrix['reaction_case']})",
            ]
        )
        rows.append(
            [
                "matrix: worst fault -> safe",
                f"{matrix['fault_to_safe_ms']:.1f} ms ({matrix['fault_to_safe_case']})",
            ]
        )
    print(table(["soak", "value"], rows))
    print(f"outcomes {dict(soak.outcomes)}")
    print(f"ended in {dict(soak.fatal)}")
    path = save("soak", payload)
    print(f"wrote {path}")
    if args.write_doc:
        write_doc(json.loads(path.read_text()))
        print(f"wrote {DOC}")


if __name__ == "__main__":
    main()
