"""What every command module shares: exit codes, the --config/--json options, JSON output."""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from harvestd import config

if TYPE_CHECKING:
    from harvestd.config import HarvestdConfig

EXIT_OK = 0
EXIT_USAGE = 2
EXIT_UNREACHABLE = 3
EXIT_FAULT = 4
EXIT_NO_DAEMON = 5

Command = Callable[[argparse.Namespace], int]


def fail(command: str, message: str, code: int = EXIT_USAGE) -> int:
    """``harvestd COMMAND: MESSAGE``, one line on stderr; returns the exit code (2: bad usage)."""
    print(f"harvestd {command}: {message}", file=sys.stderr)
    return code


def finite_float(text: str) -> float:
    """An argparse type: a finite number (no nan, no inf), else a usage error naming it."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"not a finite number: {text!r}")
    return value


def whole_number(text: str) -> int:
    """An argparse type: a whole number, else a usage error naming it."""
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {text[:40]!r}") from None


def at_least_one(text: str) -> int:
    """An argparse type: a whole number >= 1, else a usage error naming it."""
    value = whole_number(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


Subparsers = "argparse._SubParsersAction[argparse.ArgumentParser]"


def add_config_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--config",
        metavar="FILE",
        help="YAML configuration (default: built-in, the paper's robot on simulated drivers)",
    )


def add_json_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def config_from(args: argparse.Namespace) -> HarvestdConfig:
    """The configuration ``--config`` names, else the built-in one (imported only now: a
    command that needs none, or only its daemon section, starts without it)."""
    return config.load_config(getattr(args, "config", None))


def print_json(value: Any) -> None:
    json.dump(value, sys.stdout, indent=None, sort_keys=False)
    sys.stdout.write("\n")
