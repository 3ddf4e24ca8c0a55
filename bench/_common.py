"""What the benchmark scripts share: the machine's description, the tables they print, and
writing results.

A script prints its tables with ``show`` and its other result lines with ``say``; ``save``
writes them into ``bench/results/NAME.json`` beside the script's own figures, with the machine,
the load it ran under and the command that ran it, so ``bench/publish.py`` can put the same
tables into docs/performance.md.
"""

from __future__ import annotations

import json
import os
import platform
import shlex
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from harvestd.logs import configure_logging

BENCH = Path(__file__).resolve().parent
RESULTS = BENCH / "results"
# The load the run started under (before it adds its own), for the published record.
_LOAD_AT_START = os.getloadavg()
_TABLES: list[dict[str, Any]] = []
_LINES: list[str] = []

# Benchmarks print tables: only warnings and errors from the code they run.
configure_logging(level="WARNING", cache_logger_on_first_use=False)


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def machine() -> dict[str, Any]:
    return {
        "python": platform.python_version(),
        "machine": platform.machine(),
        "cpus": os.cpu_count(),
        "cpu_model": _cpu_model(),
        "load_at_start": [round(v, 2) for v in _LOAD_AT_START],
        "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()),
    }


def git_head(tree: Path) -> str:
    """The short commit a checkout is at (its path, if it is not one): what ``--against``
    measured."""
    out = subprocess.run(
        ["git", "-C", str(tree), "log", "-1", "--format=%h"], capture_output=True, text=True
    )
    return out.stdout.strip() or str(tree)


def command() -> str:
    """The command line that ran this script, from the repository's root, with its ``nice``."""
    script = Path(sys.argv[0]).resolve()
    try:
        shown = str(script.relative_to(BENCH.parent))
    except ValueError:
        shown = str(script)
    niceness = os.nice(0)
    prefix = f"nice -n {niceness} " if niceness else ""
    return f"{prefix}.venv/bin/python {shlex.join([shown, *sys.argv[1:]])}"


def table(headers: list[str], rows: list[list[Any]]) -> str:
    cells = [headers, *[[str(c) for c in row] for row in rows]]
    widths = [max(len(r[i]) for r in cells) for i in range(len(headers))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)) for r in cells]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def show(title: str, headers: list[str], rows: list[list[Any]]) -> None:
    """Print a table under its title, and keep it for the saved result."""
    cells = [[str(c) for c in row] for row in rows]
    _TABLES.append({"title": title, "headers": list(headers), "rows": cells})
    print(title)
    print(table(headers, cells))


def say(line: str) -> None:
    """Print a line of the result, and keep it for the saved result."""
    _LINES.append(line)
    print(line)


def save(name: str, payload: dict[str, Any]) -> Path:
    """Write ``bench/results/NAME.json``: the machine, the command, the tables and lines shown
    so far, and ``payload``."""
    RESULTS.mkdir(exist_ok=True)
    path = RESULTS / f"{name}.json"
    record = {
        "machine": machine(),
        "command": command(),
        "tables": _TABLES,
        "lines": _LINES,
        **payload,
    }
    path.write_text(json.dumps(record, indent=2) + "\n")
    return path
