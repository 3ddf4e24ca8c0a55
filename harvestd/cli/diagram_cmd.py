"""``harvestd diagram``: the pick-cycle state machine as a mermaid diagram."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from harvestd.cli.common import EXIT_OK
from harvestd.fsm import mermaid


def register(sub: Any) -> None:
    p: argparse.ArgumentParser = sub.add_parser(
        "diagram",
        help="print the pick-cycle state machine (mermaid)",
        description="Print the pick-cycle state machine as a mermaid stateDiagram-v2, from the "
        "same transition table the daemon runs (it is checked when built).",
    )
    p.set_defaults(func=_diagram)


def _diagram(args: argparse.Namespace) -> int:
    sys.stdout.write(mermaid())
    return EXIT_OK
