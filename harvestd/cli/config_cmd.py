"""``harvestd check-config FILE``."""

from __future__ import annotations

import argparse
from typing import Any

from harvestd.cli.common import EXIT_OK
from harvestd.config import load_config


def register(sub: Any) -> None:
    p: argparse.ArgumentParser = sub.add_parser(
        "check-config",
        help="validate a YAML configuration",
        description="Validate FILE. Exit 0 if valid; otherwise print every error as "
        "file:line: field.path: message and exit 2.",
    )
    p.add_argument("file", metavar="FILE")
    p.set_defaults(func=_check_config)


def _check_config(args: argparse.Namespace) -> int:
    load_config(args.file)
    print(f"{args.file}: ok")
    return EXIT_OK
