"""docs/performance.md from bench/results/*.json: each benchmark's tables as it printed them, the
machine it ran on, the load it started under and the command that ran it.

    .venv/bin/python bench/publish.py [--check]

Each benchmark has its section between two markers. A section whose ``NAME.json`` is in
bench/results/ is written afresh from it; one whose JSON is absent keeps what the doc holds, so a
partial run refreshes only its own sections and a fresh clone leaves the doc as it is. A
benchmark whose figures another doc holds gets a section that links there. ``--check`` writes
nothing and exits 1 if the doc would change.
"""

from __future__ import annotations

import argparse
import ast
import json
import re
import sys
import textwrap
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

BENCH = Path(__file__).resolve().parent
RESULTS = BENCH / "results"
DOC = BENCH.parent / "docs" / "performance.md"

# What a benchmark's figures are timed on: the simulator's virtual clock (or the simulated
# AVR's cycles), which the machine's load does not change, or the wall clock, which it does.
Clock = Literal["virtual", "wall", "mixed"]
CLOCKS: dict[Clock, str] = {
    "virtual": "virtual time (the simulator's clock, or the simulated AVR's cycles): these "
    "figures do not depend on the machine's load",
    "wall": "the wall clock: these figures depend on the machine and on its load",
    "mixed": "virtual time, except the wall times it reports, which depend on the machine "
    "and on its load",
}
_BY_HAND = "written there by hand from the run's JSON, beside the goals they answer"
_BY_SCRIPT = "the script writes them there itself (`make bench` passes it what it needs)"


@dataclass(frozen=True)
class Bench:
    name: str
    clock: Clock
    quick: bool  # run by a plain `make bench`
    elsewhere: str = ""  # the doc (and anchor) that holds its figures, relative to docs/
    kept_by: str = ""  # how they get there


# The README's order. Quick: a few minutes each. The others need the training data, take long,
# or write the doc that holds their figures.
BENCHES = (
    Bench("paper_table", "virtual", quick=True),
    Bench("harvest", "mixed", quick=True),
    Bench("loop_timing", "wall", quick=True),
    Bench("detect_real", "wall", False, "perception.md#figures", _BY_HAND),
    Bench("localize_sim", "mixed", False, "perception.md#figures", _BY_HAND),
    Bench("sim_speed", "wall", quick=True),
    Bench("serial_link", "wall", quick=True),
    Bench("firmware", "virtual", quick=True),
    Bench("calibrate", "virtual", quick=True),
    Bench("picklog_insert", "wall", quick=True),
    Bench("cli_start", "wall", quick=True),
    Bench("fault_table", "virtual", False, "safety.md#the-fault-table", _BY_SCRIPT),
    Bench("socket_load", "wall", False, "safety.md#the-control-socket-under-load", _BY_SCRIPT),
    Bench("soak", "mixed", False, "safety.md#the-soak", _BY_SCRIPT),
    Bench("campaign", "wall", quick=False),
)

HEAD = """\
# Performance: the benchmarks' figures

Every figure on this page was printed by a script in `bench/` and is written here from the JSON
that run left in `bench/results/`, by `bench/publish.py`: do not edit it by hand. Each section
names the command, the machine, the date and the load average when the run started (`uptime`'s
three, over 1, 5 and 15 minutes).

```sh
make bench                              # the quick benchmarks (minutes each), then this page
make bench BENCH=all                    # also the long ones (the soak alone takes ~30 min)
make bench BENCH="harvest sim_speed"    # only these, then this page
.venv/bin/python bench/publish.py       # this page from what bench/results/ holds
```

`make bench` runs each script under `nice -n 10`. The machine these were measured on has two
cores shared with other jobs (a training job holds one of them), so the wall-clock figures are
medians (p50) beside their spread, with the load stated. Figures on virtual time (success
rates, approach errors, simulated phase durations, the simulated AVR's step rates) do not
depend on the load: a seed gives the same figures on any machine. Wall-clock figures (loop
jitter, speed-up, round trips, write times) do; compare them only between runs on one machine.

`bench/results/` stays out of git: it is raw, machine-specific output (per-sample series, up to
a few hundred kB) that each run rewrites. This page is the published record; each section is
rewritten only from a JSON that is there, so running one benchmark refreshes only its section.

| benchmark | measures | timed on | run by | figures |
|---|---|---|---|---|
"""

_BEGIN = "<!-- bench:{name} begin (written by bench/publish.py: do not edit) -->"
_END = "<!-- bench:{name} end -->"


def summary(bench: Bench) -> str:
    """The first paragraph of the script's docstring, as markdown (read, not imported)."""
    module = ast.parse((BENCH / f"{bench.name}.py").read_text())
    first = (ast.get_docstring(module) or "").split("\n\n", 1)[0]
    return " ".join(first.split()).replace("``", "`")


def headline(bench: Bench) -> str:
    """The summary's first clause: what the index says the benchmark measures."""
    return re.split(r": |\. ", summary(bench), maxsplit=1)[0].rstrip(".")


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def _prose(text: str) -> str:
    return textwrap.fill(text, width=100, break_long_words=False, break_on_hyphens=False)


def _link(bench: Bench) -> str:
    return f"[docs/{bench.elsewhere.split('#')[0]}]({bench.elsewhere})"


def markdown_table(headers: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(_cell(h) for h in headers) + " |"]
    lines.append("|" + "---|" * len(headers))
    lines += ["| " + " | ".join(_cell(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def machine_line(result: dict[str, Any]) -> str:
    m = result["machine"]
    load = m.get("load_at_start")
    shown = " / ".join(f"{v:.2f}" for v in load or ())
    loaded = f"; load average at the start {shown}" if shown else ""
    model = f" ({m['cpu_model']})" if m.get("cpu_model") else ""
    return (
        f"{m['cpus']} CPUs{model}, {m['machine']}, Python {m['python']}; "
        f"{m['date_utc']} UTC{loaded}"
    )


def section_body(result: dict[str, Any]) -> str:
    """A benchmark's section from its JSON: the command, the machine, the tables and lines."""
    parts = [
        f"Command: `{result['command']}`" if "command" in result else "",
        _prose(f"Machine: {machine_line(result)}."),
    ]
    for shown in result.get("tables", []):
        table = markdown_table(shown["headers"], shown["rows"])
        parts.append(f"{_prose(shown['title'] + ':')}\n\n{table}")
    parts += [_prose(line) for line in result.get("lines", [])]
    return "\n\n".join(p for p in parts if p)


def _elsewhere(bench: Bench) -> str:
    return _prose(
        f"Its figures, with the command, the machine and the date of their run, are in "
        f"{_link(bench)} ({bench.kept_by}); `make bench BENCH={bench.name}` measures them again."
    )


def _placeholder(bench: Bench) -> str:
    return f"Not measured yet: run `make bench BENCH={bench.name}`."


def kept_sections(document: str) -> dict[str, str]:
    """The body of each benchmark's section in ``document``, by name."""
    found = {}
    for bench in BENCHES:
        begin, end = _BEGIN.format(name=bench.name), _END.format(name=bench.name)
        match = re.search(re.escape(begin) + r"\n(.*?)\n" + re.escape(end), document, re.S)
        if match:
            found[bench.name] = match.group(1)
    return found


def render(results: dict[str, dict[str, Any]], document: str = "") -> str:
    """docs/performance.md for ``results`` (JSON by benchmark name), keeping the sections of
    ``document`` that ``results`` has nothing for."""
    kept = kept_sections(document)
    rows, sections = [], []
    for bench in BENCHES:
        result = results.get(bench.name)
        if bench.elsewhere:
            body = _elsewhere(bench)
        elif result is not None:
            body = section_body(result)
        else:
            body = kept.get(bench.name, _placeholder(bench))
        rows.append(
            f"| [`{bench.name}`](#{bench.name}) | {_cell(headline(bench))} | {bench.clock} | "
            f"{'make bench' if bench.quick else 'BENCH=all (long)'} | "
            f"{_link(bench) if bench.elsewhere else 'below'} |"
        )
        sections.append(
            f"## {bench.name}\n\n{_prose(summary(bench))}\n\n"
            f"{_prose(f'Timed on {CLOCKS[bench.clock]}.')}\n\n"
            f"{_BEGIN.format(name=bench.name)}\n{body}\n{_END.format(name=bench.name)}\n"
        )
    return HEAD + "\n".join(rows) + "\n\n" + "\n".join(sections)


def load_results(directory: Path = RESULTS) -> dict[str, dict[str, Any]]:
    """The JSON of each benchmark this page shows the figures of, where ``directory`` has it."""
    results = {}
    for bench in BENCHES:
        path = directory / f"{bench.name}.json"
        if bench.elsewhere or not path.is_file():
            continue
        result = json.loads(path.read_text())
        if "tables" in result:  # an older script's JSON holds no tables to show: kept as it was
            results[bench.name] = result
    return results


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="compare, do not write")
    args = parser.parse_args()
    document = DOC.read_text() if DOC.is_file() else ""
    results = load_results()
    updated = render(results, document)
    if args.check:
        if updated != document:
            print(f"{DOC} is out of date: run bench/publish.py", file=sys.stderr)
            return 1
        return 0
    DOC.write_text(updated)
    print(f"wrote {DOC}: {', '.join(results) or 'no section'} from bench/results/")
    return 0


if __name__ == "__main__":
    sys.exit(main())
