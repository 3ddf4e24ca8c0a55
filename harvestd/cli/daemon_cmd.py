"""``harvestd run``: the daemon (systemd ``Type=notify``)."""

from __future__ import annotations

import argparse
from typing import Any

from harvestd.cli.common import EXIT_FAULT, EXIT_OK, EXIT_USAGE, add_config_option, config_from
from harvestd.config.daemon import HttpAddress, parse_http_address
from harvestd.logs import get_logger

log = get_logger("harvestd.daemon")


def register(sub: Any) -> None:
    p: argparse.ArgumentParser = sub.add_parser(
        "run",
        help="run the daemon: own the robot, serve the control socket",
        description="Bring up the drivers, home the arm, listen on the control socket for the "
        "client commands (pick, status, home, measure, stop, estop, reset) and tell systemd "
        "READY=1. "
        "Always on the wall clock, the simulated robot included. SIGTERM or SIGINT stops the "
        "motion safely and exits 0. Logs at info: JSON lines on stderr, or readable on a "
        "terminal. With --http, also the operator's dashboard and /metrics (docs/operations.md). "
        "Exit 2: bad configuration, socket path, dashboard address or pick log; exit 4: the "
        "robot could not be brought up or homed.",
    )
    add_config_option(p)
    p.add_argument(
        "--socket",
        metavar="PATH",
        help="control socket (default: $HARVESTD_SOCKET, else daemon.socket_path, else "
        "$RUNTIME_DIRECTORY/control.sock, else /run/harvestd/control.sock)",
    )
    p.add_argument(
        "--db",
        metavar="FILE",
        help="pick log (default: daemon.db_path, else $STATE_DIRECTORY/picks.db, "
        "else /var/lib/harvestd/picks.db)",
    )
    p.add_argument(
        "--http",
        metavar="[HOST:]PORT",
        type=_http_address,
        help="serve the dashboard and /metrics there (default: daemon.http, else off); a bare "
        "PORT is on 127.0.0.1. Commands need the token written beside the socket (http.token)",
    )
    p.set_defaults(func=_run, log_level="INFO")


def _http_address(text: str) -> HttpAddress:
    try:
        return parse_http_address(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _run(args: argparse.Namespace) -> int:
    config = config_from(args)
    # Imported here: the daemon's modules (perception, drivers) are not needed by --help.
    from harvestd.daemon import run_daemon
    from harvestd.errors import ControlSocketError, DashboardError, DriverError, Fault, PickLogError

    try:
        run_daemon(
            config,
            config_source=args.config or "(built-in)",
            socket_path=args.socket,
            db_path=args.db,
            http=args.http,
        )
    except (ControlSocketError, DashboardError, PickLogError) as exc:
        log.error("cannot start", error=str(exc))
        return EXIT_USAGE
    except (DriverError, Fault) as exc:
        log.error("cannot bring the robot up", error=f"{type(exc).__name__}: {exc}")
        return EXIT_FAULT
    return EXIT_OK
