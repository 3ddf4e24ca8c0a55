"""docs/performance.md is what bench/publish.py makes of the benchmarks' JSON: a section per
benchmark with the command, the machine and the tables it printed; a section without a JSON
keeps what the doc holds."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Any

from bench.publish import BENCHES, DOC, kept_sections, load_results, render

REPO = Path(__file__).resolve().parents[2]


def result(title: str = "Speed-up, median of 5 runs") -> dict[str, Any]:
    """A JSON as ``bench/_common.save`` writes it."""
    return {
        "machine": {
            "python": "3.11.7",
            "machine": "x86_64",
            "cpus": 2,
            "cpu_model": "AMD EPYC",
            "load_at_start": [2.95, 2.97, 2.14],
            "date_utc": "2026-12-17 06:46",
        },
        "command": "nice -n 10 .venv/bin/python bench/sim_speed.py --runs 5",
        "tables": [
            {
                "title": title,
                "headers": ["case", "median x"],
                "rows": [["plant", "55.6"], ["plant | camera", "2.7"]],
            }
        ],
        "lines": ["Simulated 14 s in 1.5 s of wall time."],
        "rows": [{"case": "plant", "speedup_median": 55.6}],  # the script's own figures
    }


def test_a_result_becomes_its_benchmarks_section() -> None:
    section = kept_sections(render({"sim_speed": result()}))["sim_speed"]
    assert section.splitlines()[0] == (
        "Command: `nice -n 10 .venv/bin/python bench/sim_speed.py --runs 5`"
    )
    assert (
        "Machine: 2 CPUs (AMD EPYC), x86_64, Python 3.11.7; 2026-12-17 06:46 UTC; load average "
        "at the start\n2.95 / 2.97 / 2.14." in section
    )
    assert "Speed-up, median of 5 runs:\n\n| case | median x |\n|---|---|\n" in section
    assert "| plant | 55.6 |\n| plant \\| camera | 2.7 |" in section  # a | in a cell is escaped
    assert section.endswith("Simulated 14 s in 1.5 s of wall time.")


def test_a_section_without_a_json_keeps_what_the_doc_holds() -> None:
    first = render({"sim_speed": result(), "harvest": result("A harvest")})
    assert render({}, first) == first
    later = render({"harvest": result("Another harvest")}, first)
    assert kept_sections(later)["sim_speed"] == kept_sections(first)["sim_speed"]
    assert "Another harvest:" in kept_sections(later)["harvest"]
    assert "Not measured yet: run `make bench BENCH=paper_table`." in render({})


def test_figures_kept_in_another_doc_are_linked_not_copied() -> None:
    doc = render({"soak": result("The soak"), "sim_speed": result()})
    soak = kept_sections(doc)["soak"]
    assert "[docs/safety.md](safety.md#the-soak)" in soak
    assert "The soak" not in doc


def test_every_benchmark_script_has_a_section_and_a_line_in_the_readme() -> None:
    scripts = {p.stem for p in (REPO / "bench").glob("*.py")} - {"_common", "publish"}
    assert {b.name for b in BENCHES} == scripts
    readme = (REPO / "README.md").read_text()
    sections = kept_sections(DOC.read_text())
    for bench in BENCHES:
        assert f"bench/{bench.name}.py" in readme, bench.name
        assert bench.name in sections, bench.name


def test_the_published_doc_is_what_publish_writes(tmp_path: Path) -> None:
    document = DOC.read_text()
    assert render(load_results(tmp_path), document) == document, (
        "docs/performance.md differs from what bench/publish.py writes: run it, do not edit it"
    )


def test_what_a_benchmark_shows_is_what_it_saves(tmp_path: Path) -> None:
    script = tmp_path / "bench_probe.py"
    script.write_text(
        textwrap.dedent(
            f"""
            import sys
            sys.path.insert(0, {str(REPO / "bench")!r})
            import _common
            _common.RESULTS = __import__("pathlib").Path({str(tmp_path)!r})
            _common.show("Round trips", ["request", "p50 ms"], [["PING", 0.21]])
            _common.say("0 timeouts.")
            _common.save("probe", {{"samples": 3}})
            """
        )
    )
    done = subprocess.run(
        ["nice", "-n", "3", sys.executable, str(script), "--ticks", "5"],
        capture_output=True,
        text=True,
        check=True,
    )
    assert done.stdout.splitlines()[0] == "Round trips"
    saved = json.loads((tmp_path / "probe.json").read_text())
    assert saved["tables"] == [
        {"title": "Round trips", "headers": ["request", "p50 ms"], "rows": [["PING", "0.21"]]}
    ]
    assert saved["lines"] == ["0 timeouts."]
    assert saved["samples"] == 3
    assert saved["command"].startswith("nice -n ")  # the test may itself run niced
    assert saved["command"].endswith(f".venv/bin/python {script} --ticks 5")
    assert saved["machine"]["cpus"] >= 1
    assert len(saved["machine"]["load_at_start"]) == 3


def test_an_older_json_without_tables_is_left_out(tmp_path: Path) -> None:
    """A JSON an older script wrote (its own figures, no printed tables) would blank its
    section: it is not loaded, so the section keeps what the doc holds."""
    (tmp_path / "sim_speed.json").write_text(json.dumps(result()))
    older = {k: v for k, v in result("A harvest").items() if k not in ("tables", "lines")}
    (tmp_path / "harvest.json").write_text(json.dumps(older))
    assert set(load_results(tmp_path)) == {"sim_speed"}
