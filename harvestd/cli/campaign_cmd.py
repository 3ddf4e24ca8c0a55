"""``harvestd campaign``: a sweep of seeded simulated harvests on a Dask cluster, and its
report (docs/campaigns.md)."""

from __future__ import annotations

import argparse
import functools
import logging
import sys
from pathlib import Path
from typing import Any

from harvestd.cli.common import EXIT_FAULT, EXIT_OK, add_json_option, at_least_one, fail, print_json

REPORT = "report"


def register(sub: Any) -> None:
    p: argparse.ArgumentParser = sub.add_parser(
        "campaign",
        help="run a sweep of simulated harvests on a Dask cluster, or report on one",
        description="harvestd campaign SPEC.yaml: every run the sweep spec names (axes, seeds, "
        "laws, faults), each a seeded harvest on virtual time, as tasks on a Dask cluster; "
        "finished runs are kept by key and never recomputed. harvestd campaign report DIR: "
        "tables and plots of a campaign's results. Exit 4 if a run failed. See "
        "docs/campaigns.md.",
    )
    p.add_argument("spec", metavar="SPEC.yaml|report", help="the sweep spec, or 'report'")
    p.add_argument("directory", nargs="?", metavar="DIR", help="report: the campaign's results")
    p.add_argument(
        "--out",
        metavar="DIR",
        help="results directory (default: the spec's name with .campaign, beside it)",
    )
    p.add_argument(
        "--workers",
        type=at_least_one,
        default=2,
        metavar="N",
        help="local worker processes, one thread each (default 2)",
    )
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="a running Dask scheduler (tcp://host:8786), given every run at once to share out "
        "among its workers (default: a local cluster, a run to each free worker)",
    )
    p.add_argument(
        "--dashboard",
        default=":8787",
        metavar="ADDR",
        help="the local cluster's dashboard address (default :8787; 'none': no dashboard)",
    )
    p.add_argument("--plots", metavar="DIR", help="report: write the PNG figures into DIR")
    add_json_option(p)
    p.set_defaults(func=_campaign)


_USAGE = "harvestd campaign SPEC.yaml, or harvestd campaign report DIR"


def _campaign(args: argparse.Namespace) -> int:
    if args.spec == REPORT:
        if args.directory is None:
            return fail("campaign report", f"which campaign? give its results directory ({_USAGE})")
        return _report(args)
    if args.directory is not None:
        return fail("campaign", f"unexpected argument {args.directory!r} ({_USAGE})")
    return _run(args)


def default_out(spec: Path) -> Path:
    """``sweeps/gains.yaml`` -> ``sweeps/gains.campaign``."""
    return spec.with_suffix(".campaign")


def _run(args: argparse.Namespace) -> int:
    from harvestd.campaign.engine import open_client, run_campaign
    from harvestd.campaign.progress import ProgressBar
    from harvestd.campaign.spec import load_spec
    from harvestd.campaign.version import code_version

    spec = load_spec(args.spec)
    # The engine's own log (workers starting and stopping) only when it goes wrong.
    logging.getLogger("distributed").setLevel(logging.ERROR)
    out = Path(args.out) if args.out else default_out(Path(args.spec))
    try:  # before any cluster starts: its results have to go somewhere
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        return fail("campaign", f"{out}: cannot make the results directory: {exc.strerror or exc}")
    dashboard = None if args.dashboard == "none" else args.dashboard
    connect = functools.partial(open_client, args.workers, args.scheduler, dashboard)

    def connected(client: Any) -> None:
        link = client.dashboard_link if dashboard or args.scheduler else None
        where = args.scheduler or f"a local cluster of {args.workers} workers"
        print(f"campaign: {len(spec.runs)} runs on {where}", file=sys.stderr)
        if link:
            print(f"campaign: dashboard {link}", file=sys.stderr)

    result = run_campaign(spec, out, connect, progress=ProgressBar(), on_client=connected)
    failed = [
        {
            "run": f.run.index,
            "axes": dict(f.run.axes),
            "seed": f.run.seed,
            "law": f.run.law,
            "fault_set": f.run.fault_label,
            "error": f.error,
        }
        for f in result.failed
    ]
    summary = {
        "spec": str(args.spec),
        "runs": result.runs,
        "computed": result.computed,
        "cached": result.cached,
        "failed": failed,
        "workers": result.workers,
        "dashboard": result.dashboard if dashboard or args.scheduler else None,
        "table": str(result.table),
        "results": str(result.results),
        "code_version": code_version(),
        "wall_time_s": result.wall_time_s,
    }
    if args.json:
        print_json(summary)
    else:
        print(
            f"{result.runs} runs: {result.computed} computed, {result.cached} already finished, "
            f"{len(failed)} failed; table {result.table} ({result.wall_time_s:.1f} s)"
        )
        for f in failed:
            print(f"run {f['run']} {f['axes']} seed {f['seed']}: {f['error']}", file=sys.stderr)
    return EXIT_FAULT if failed else EXIT_OK


def _report(args: argparse.Namespace) -> int:
    from harvestd.campaign.engine import TABLE_FILE
    from harvestd.campaign.report import format_report, report_data, write_plots
    from harvestd.campaign.table import read_table

    path = Path(args.directory)
    if path.is_dir():
        path = path / TABLE_FILE
    if not path.is_file():
        return fail("campaign report", f"{path}: no campaign results there")
    try:
        table = read_table(path)
    except (OSError, ValueError) as exc:
        return fail("campaign report", f"{path}: not a campaign's results table ({exc})")
    data = report_data(table)
    try:
        plots = write_plots(table, Path(args.plots)) if args.plots else []
    except OSError as exc:
        return fail(
            "campaign report", f"{args.plots}: cannot write the figures: {exc.strerror or exc}"
        )
    data["plots"] = [str(p) for p in plots]
    if args.json:
        print_json(data)
    else:
        print(format_report(data))
    return EXIT_OK
