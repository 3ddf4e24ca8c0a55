"""``harvestd check-config FILE``."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from harvestd.cli.common import EXIT_OK, add_config_option, config_from
from harvestd.config import load_config
from harvestd.config.loader import STDIN, load_config_from
from harvestd.config.template import render_config


def register(sub: Any) -> None:
    p: argparse.ArgumentParser = sub.add_parser(
        "check-config",
        help="validate a YAML configuration",
        description="Validate FILE (- reads standard input). Exit 0 if valid; otherwise print "
        "every error as file:line: field.path: message (a mistyped name with the closest "
        "known one) and exit 2.",
    )
    p.add_argument("file", metavar="FILE", help="the YAML file, or - for standard input")
    p.set_defaults(func=_check_config)

    show: argparse.ArgumentParser = sub.add_parser(
        "show-config",
        help="print the effective configuration as commented YAML",
        description="Print every field of the configuration (FILE's values over the built-in "
        "defaults) with its meaning, unit and bounds, as YAML that check-config accepts.",
    )
    add_config_option(show)
    show.set_defaults(func=_show_config)


def _show_config(args: argparse.Namespace) -> int:
    source = args.config or "the built-in defaults (the paper's robot on simulated drivers)"
    header = (
        f"harvestd configuration: {source}.\n"
        "Every field with its meaning, unit and bounds (harvestd show-config).\n"
    )
    sys.stdout.write(render_config(config_from(args), header))
    return EXIT_OK


def _check_config(args: argparse.Namespace) -> int:
    if args.file == "-":
        load_config_from(sys.stdin.buffer, STDIN)
        print(f"{STDIN}: ok")
    else:
        load_config(args.file)
        print(f"{args.file}: ok")
    return EXIT_OK
