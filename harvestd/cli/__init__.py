"""The ``harvestd`` command: parses arguments, calls the library, prints. Thin by design.

Each command group lives in its own module with a ``register(subparsers)`` function.
Exit codes: 0 success; 2 bad usage or config; 3 target unreachable; 4 a fault ended the work;
5 daemon not reachable.
"""

from __future__ import annotations

import argparse
import importlib
import signal
import sys
from collections.abc import Sequence
from types import FrameType

# Modules that add subcommands, in --help order.
COMMAND_MODULES = (
    "harvestd.cli.config_cmd",
    "harvestd.cli.kinematics_cmd",
    "harvestd.cli.detect_cmd",
    "harvestd.cli.sim_cmd",
    "harvestd.cli.diagram_cmd",
    "harvestd.cli.report_cmd",
    "harvestd.cli.daemon_cmd",
    "harvestd.cli.client_cmd",
)


def _stopped_before_start(signum: int, frame: FrameType | None) -> None:
    raise SystemExit(0)  # nothing is open yet: a SIGTERM before the daemon's loop is a clean stop


def _stop_cleanly_until_the_loop_runs(argv: Sequence[str]) -> None:
    """``harvestd run`` stopped by SIGTERM while it still imports and reads its configuration
    exits 0, as it does later (the daemon's own handler takes over once its loop runs)."""
    words = [a for a in argv if not a.startswith("-")]
    if words[:1] == ["run"]:
        signal.signal(signal.SIGTERM, _stopped_before_start)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="harvestd",
        description="Run and drive the apple-harvesting robot: a 3-DOF prismatic-pan-tilt arm "
        "with a vacuum tube, an RGB-D camera and a Lyapunov velocity controller. With no "
        "--config, every command uses the built-in defaults: the paper's robot on the "
        "simulated drivers.",
        epilog="Exit codes: 0 ok, 2 bad usage or config, 3 target unreachable, "
        "4 a fault ended the work, 5 daemon not reachable.",
    )
    parser.add_argument(
        "-v",
        "--verbose",
        action="count",
        default=0,
        help="log more: -v info, -vv debug (default: warnings; the daemon logs info)",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    _stop_cleanly_until_the_loop_runs(sys.argv[1:] if argv is None else argv)
    # Imported here, after the handler above: these take most of a second to import.
    from harvestd.cli.common import EXIT_FAULT, EXIT_USAGE, Command
    from harvestd.errors import ConfigError, DriverError
    from harvestd.logs import configure_logging

    parser = build_parser()
    args = parser.parse_args(argv)
    default_level = getattr(args, "log_level", "WARNING")
    level = {0: default_level, 1: "INFO"}.get(args.verbose, "DEBUG")
    configure_logging(level=level, cache_logger_on_first_use=False)
    command: Command = args.func
    try:
        return command(args)
    except ConfigError as exc:
        for line in exc.errors:
            print(line, file=sys.stderr)
        return EXIT_USAGE
    except DriverError as exc:
        # A device that could not be brought up or failed outside a pick: nothing was left
        # moving (the robot's devices close into their safe state), the work ended.
        print(f"harvestd: {type(exc).__name__}: {exc}", file=sys.stderr)
        return EXIT_FAULT
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
