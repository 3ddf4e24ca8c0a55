"""What every command module shares: exit codes, the --config/--json options, JSON output."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from typing import Any

from harvestd.config import HarvestdConfig, load_config

EXIT_OK = 0
EXIT_USAGE = 2
EXIT_UNREACHABLE = 3
EXIT_FAULT = 4
EXIT_NO_DAEMON = 5

Command = Callable[[argparse.Namespace], int]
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
    return load_config(getattr(args, "config", None))


def print_json(value: Any) -> None:
    json.dump(value, sys.stdout, indent=None, sort_keys=False)
    sys.stdout.write("\n")
