"""``harvestd sim``: a harvest on the simulated robot, on virtual time unless --realtime."""

from __future__ import annotations

import argparse
import asyncio
import time
from typing import Any

from harvestd import clock
from harvestd.cli.common import (
    EXIT_FAULT,
    EXIT_OK,
    add_config_option,
    add_json_option,
    at_least_one,
    config_from,
    fail,
    print_json,
    whole_number,
)
from harvestd.config import HarvestdConfig
from harvestd.config.overrides import with_overrides
from harvestd.config.sim import FAULT_NAMES
from harvestd.control.laws import LAWS
from harvestd.cycle import HarvestSummary
from harvestd.drivers import open_robot
from harvestd.drivers.sim.truth import plant_truth
from harvestd.errors import DriverError, PickLogError, fault_of
from harvestd.session import PickSession
from harvestd.summary import summarize
from harvestd.vision import PerceptionRunner


def register(sub: Any) -> None:
    p: argparse.ArgumentParser = sub.add_parser(
        "sim",
        help="run a harvest on the simulated robot",
        description="Harvest the simulated tree with the same code that drives the robot: "
        "detect, plan, approach, detach, return, release, until N picks have been attempted. "
        "Runs on virtual time (as fast as the CPU allows, reproducible from the seed) unless "
        "--realtime. Exit 4 if a fault ended the harvest.",
    )
    add_config_option(p)
    p.add_argument(
        "--picks", type=at_least_one, default=20, metavar="N", help="attempts, >= 1 (default 20)"
    )
    p.add_argument(
        "--seed", type=whole_number, metavar="S", help="scene and noise seed (default: config)"
    )
    p.add_argument("--law", choices=LAWS, help="pan/tilt control law (default: config)")
    p.add_argument(
        "--fault",
        action="append",
        default=[],
        choices=FAULT_NAMES,
        metavar="NAME",
        help="inject a named simulator fault from the start (repeatable): "
        f"{', '.join(FAULT_NAMES)}; see docs/simulation.md",
    )
    p.add_argument("--realtime", action="store_true", help="pace the simulation to the wall clock")
    p.add_argument(
        "--db",
        metavar="FILE",
        help="write the pick log (SQLite) to FILE, each approach's tracking trace included "
        "(about 7 kB a pick; harvestd report --trace draws one)",
    )
    add_json_option(p)
    p.set_defaults(func=_sim)


def sim_config(args: argparse.Namespace) -> HarvestdConfig:
    """The configuration with the command line's overrides applied (and validated)."""
    config = config_from(args)
    update: dict[str, Any] = {"sim": {}}
    if args.seed is not None:
        update["sim"]["seed"] = args.seed
    if args.realtime:
        update["sim"]["realtime"] = True
    if args.fault:
        existing = [f.model_dump() for f in config.sim.faults]
        update["sim"]["faults"] = existing + [{"name": name} for name in args.fault]
    if args.law is not None:
        update["control"] = {"law": args.law}
    return with_overrides(config, update)


async def run_sim(config: HarvestdConfig, picks: int, db: str | None) -> dict[str, Any]:
    """One harvest; returns the summary of ``harvestd sim --json``. A robot that cannot be
    brought up (a link lost from the start) is a harvest of no attempts that ended faulted,
    the reason in ``faults``."""
    loop = asyncio.get_running_loop()
    wall0 = time.perf_counter()
    t0 = loop.time()
    log_writer = None
    if db is not None:
        from harvestd.picklog import PickLog

        log_writer = PickLog(db)
    harvest: HarvestSummary | None = None
    bring_up: str | None = None  # why the robot could not be brought up
    try:
        async with open_robot(config) as robot, PerceptionRunner(config) as locate:
            # The pick log keeps each approach's trace (report --trace); in memory they would
            # only cost: the summary does not use them.
            traces = log_writer is not None
            session = PickSession(
                config,
                robot,
                locate,
                log_writer=log_writer,
                record_traces=traces,
                truth=plant_truth(robot),
                find_marker=locate.find_marker,
            )
            async with session:
                harvest = await session.harvest(picks)
            final_state = session.state
    except DriverError as exc:
        if harvest is not None:
            raise  # the harvest ran: closing the devices failed, which is no bring-up fault
        final_state, bring_up = "faulted", fault_of(exc).reason
    finally:
        if log_writer is not None:
            log_writer.close()
    result = summarize(harvest.records if harvest is not None else [])
    if bring_up is not None:
        result["faults"].append(f"bring-up: {bring_up}")
    result.update(
        {
            "final_state": final_state,
            "seed": config.sim.seed,
            "law": config.control.law,
            "sim_time_s": loop.time() - t0,
            "wall_time_s": time.perf_counter() - wall0,
            "rejected_targets": len(harvest.rejected) if harvest is not None else 0,
        }
    )
    return result


def _sim(args: argparse.Namespace) -> int:
    config = sim_config(args)
    try:
        result = clock.run(run_sim(config, args.picks, args.db), realtime=config.sim.realtime)
    except PickLogError as exc:  # --db names no usable pick log: nothing has moved
        return fail("sim", str(exc))
    if args.json:
        print_json(result)
    else:
        print(format_summary(result))
    return EXIT_FAULT if result["final_state"] == "faulted" else EXIT_OK


def _fmt(value: float | None, unit: str, scale: float = 1.0) -> str:
    return "-" if value is None else f"{value * scale:.2f} {unit}"


def _mm(figure: dict[str, Any]) -> str:
    """mean / p95 / max of a figure in mm."""
    return " / ".join(_fmt(figure[k], "mm") for k in ("mean", "p95", "max"))


def format_summary(r: dict[str, Any]) -> str:
    """The summary as a small table for a person."""
    rows = [
        ("law / seed", f"{r['law']} / {r['seed']}"),
        ("picks attempted", str(r["picks_attempted"])),
        ("picked", f"{r['picked']} ({(r['success_rate'] or 0.0) * 100:.1f}%)"),
        ("outcomes", ", ".join(f"{k} {v}" for k, v in sorted(r["outcomes"].items())) or "-"),
        (
            "cycle mean / p95",
            f"{_fmt(r['cycle_s']['mean'], 's')} / {_fmt(r['cycle_s']['p95'], 's')}",
        ),
        ("error mean / p95 / max", ""),
        ("  measured (robot's belief)", _mm(r["approach_error_mm"])),
    ]
    for name, key in (
        ("  true (plant)", "true_error_mm"),
        ("  tube to apple", "tube_to_apple_mm"),
        ("  by the marker", "marker_error_mm"),
    ):
        figure = r[key]
        rows += [
            (name, _mm(figure)),
            ("    yz (pan, tilt)", _mm(figure["yz"])),
            ("    x (carriage)", _mm(figure["x"])),
        ]
    rows.append(("phases mean", ""))
    rows += [(f"  {phase}", _fmt(mean, "s")) for phase, mean in r["phases_s"].items()]
    rows += [
        ("final state", r["final_state"]),
        ("faults", "; ".join(r["faults"]) or "none"),
        ("simulated / wall time", f"{r['sim_time_s']:.1f} s / {r['wall_time_s']:.1f} s"),
    ]
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k.ljust(width)}  {v}".rstrip() for k, v in rows)
