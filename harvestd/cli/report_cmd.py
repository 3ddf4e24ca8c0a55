"""``harvestd report``: the pick log's figures as text, JSON or a PNG; one pick's tracking."""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

from harvestd.cli.common import (
    EXIT_OK,
    add_config_option,
    add_json_option,
    fail,
    print_json,
)
from harvestd.config import load_config
from harvestd.config.daemon import db_path
from harvestd.errors import NothingToPlot, PickLogError
from harvestd.picklog import PickLog
from harvestd.records import pick_to_dict
from harvestd.report import format_text, summarize, to_json

LAST = "last"  # --trace last: the latest attempt with a trace saved
PLOT_EXTRA = (
    "{option} needs matplotlib, the plot extra: pip install 'harvestd[plot]' (in the "
    "repository: make test, or .venv/bin/pip install -e '.[plot]')"
)


def register(sub: Any) -> None:
    p: argparse.ArgumentParser = sub.add_parser(
        "report",
        help="figures of the pick log",
        description="Success rate, cycle time (mean, p50, p95), mean phase durations, "
        "approach-error histogram and outcomes of the attempts in the pick log. With --list, "
        "every attempt on one line (pick id, time, outcome, approach error, cycle, whether its "
        "trace is saved, fault). With --trace, one pick's approach: y, z against the reference, "
        "the distance to the target, pan and tilt, the carriage and the velocity commands. "
        "Exit 2 for a missing file, session or pick, or a log with nothing to draw.",
    )
    p.add_argument(
        "--db",
        metavar="FILE",
        help="pick log (default: daemon.db_path of --config, else $STATE_DIRECTORY/picks.db, "
        "else /var/lib/harvestd/picks.db)",
    )
    p.add_argument("--session", metavar="ID", help="only the attempts of this session")
    p.add_argument(
        "--bin-mm", type=float, default=2.0, metavar="MM", help="histogram bin width (2 mm)"
    )
    p.add_argument(
        "--plot", metavar="FILE.png", help="also draw the figures to this PNG (needs [plot])"
    )
    what = p.add_mutually_exclusive_group()
    what.add_argument(
        "--list", action="store_true", help="list the attempts, oldest first, instead"
    )
    what.add_argument(
        "--trace",
        metavar="PICK_ID",
        help="draw this pick's tracking instead (to --plot, default PICK_ID.png); its last "
        f"attempt if it had several; {LAST!r}: the latest attempt with a trace saved",
    )
    add_config_option(p)
    add_json_option(p)
    p.set_defaults(func=_report)


def _fail(message: str) -> int:
    return fail("report", message)


def _unwritable(path: str, exc: OSError) -> int:
    return _fail(f"{path}: cannot write the figure: {exc.strerror or exc}")


def _report(args: argparse.Namespace) -> int:
    if not args.bin_mm > 0.0:
        return _fail(f"--bin-mm must be positive, got {args.bin_mm}")
    if args.list and args.plot:
        return _fail("--list draws nothing: leave out --plot, or --list")
    path = Path(args.db) if args.db else db_path(load_config(args.config).daemon)
    try:
        with PickLog(path, readonly=True) as log:
            if args.trace is not None:
                return _trace(log, args)
            if args.list:
                return _list(log, args)
            records = log.picks(args.session)
            sessions = len(log.sessions())
            skipped = log.skipped
    except PickLogError as exc:
        return _fail(str(exc))
    if args.session and not records:
        return _fail(f"{path}: no attempts in session {args.session!r}")
    report = summarize(records, bin_mm=args.bin_mm, sessions=sessions)
    if args.plot:
        plots = _plots()
        if plots is None:
            return _fail(PLOT_EXTRA.format(option="--plot"))
        try:
            plots.plot_report(records, report, args.plot)
        except NothingToPlot as exc:
            return _fail(f"{path}: {exc}")
        except OSError as exc:
            return _unwritable(args.plot, exc)
    if args.json:
        print_json({"db": str(path), "skipped_rows": skipped, **to_json(report)})
    else:
        print(f"{path}")
        if skipped:
            print(f"{skipped} damaged rows passed over")
        print(format_text(report))
        if args.plot:
            print(f"figure: {args.plot}")
    return EXIT_OK


def _list(log: PickLog, args: argparse.Namespace) -> int:
    records = log.picks(args.session)
    if args.session and not records:
        return _fail(f"{log.path}: no attempts in session {args.session!r}")
    traced = set(log.traced(args.session))
    if args.json:
        picks = [
            {
                **pick_to_dict(r, include_trace=False),
                "trace_saved": (r.pick_id, r.attempt) in traced,
            }
            for r in records
        ]
        print_json({"db": str(log.path), "skipped_rows": log.skipped, "picks": picks})
        return EXIT_OK
    print(f"{log.path}: {len(records)} attempts")
    if log.skipped:
        print(f"{log.skipped} damaged rows passed over")
    print(
        f"{'pick':<18} {'try':>3}  {'time':<19}  {'outcome':<11} {'error':>9} {'cycle':>7}  trace"
    )
    for r in records:
        when = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(r.wall_time))
        error = "-" if r.approach_error_m is None else f"{1000 * r.approach_error_m:.1f} mm"
        saved = "yes" if (r.pick_id, r.attempt) in traced else "no"
        line = f"{r.pick_id:<18} {r.attempt:>3}  {when}  {r.outcome:<11} {error:>9} "
        line += f"{r.cycle_s:>5.2f} s  {saved:<5}"
        print((line + (f"  {r.fault}" if r.fault else "")).rstrip())
    return EXIT_OK


def _trace(log: PickLog, args: argparse.Namespace) -> int:
    if args.trace == LAST:
        traced = log.traced(args.session)
        if not traced:
            return _fail(f"{log.path}: no attempt has a trace saved")
        pick_id, attempt = traced[-1]
        record = log.pick(pick_id, attempt)
    else:
        record = log.pick(args.trace)
    if record.trace is None or not record.trace.t_s:
        return _fail(
            f"{log.path}: pick {record.pick_id!r} has no trace saved (the daemon and "
            "harvestd sim --db save them; harvestd report --list shows which have one)"
        )
    plots = _plots()
    if plots is None:
        return _fail(PLOT_EXTRA.format(option="--trace"))
    out = args.plot or f"{record.pick_id}.png"
    try:
        plots.plot_trace(record, out)
    except OSError as exc:
        return _unwritable(out, exc)
    if args.json:
        print_json({"figure": out, "record": pick_to_dict(record, include_trace=False)})
    else:
        error = record.approach_error_m
        shown = "-" if error is None else f"{1000 * error:.1f} mm"
        print(
            f"pick {record.pick_id} attempt {record.attempt}: {record.outcome}, "
            f"{len(record.trace.t_s)} ticks, approach error {shown}"
        )
        print(f"figure: {out}")
    return EXIT_OK


def _plots() -> Any:
    """The plotting module, or None without matplotlib (imported only when a figure is wanted)."""
    try:
        from harvestd import plots
    except ImportError:
        return None
    return plots
