"""Each fault's time to the safe state, measured by the fault matrix (tests/faults/matrix.py) on
virtual time: its table is written into docs/safety.md between the generated-section markers,
and the worst times are printed.

    .venv/bin/python bench/fault_table.py [--check]

``--check`` writes nothing and exits 1 if the doc's section differs from a fresh run (the test
``tests/faults/test_safety_doc.py`` checks the same within a tolerance). Writes
bench/results/fault_table.json.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # tests.faults: the matrix

from _common import save, table

from harvestd.logs import configure_logging
from tests.faults.matrix import case_times_ms, run_case, summarise, worst_times
from tests.faults.safety_table import render, replace_section
from tests.faults.specs import cases

DOC = Path(__file__).resolve().parent.parent / "docs" / "safety.md"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="compare, do not write")
    args = parser.parse_args()
    configure_logging(json=True, level="CRITICAL")
    wall0 = time.perf_counter()
    results = [run_case(key, point) for key, point in cases()]
    wall = time.perf_counter() - wall0
    section = render(results)
    document = DOC.read_text()
    updated = replace_section(document, section)
    if args.check:
        if updated != document:
            print(f"{DOC} is out of date: run bench/fault_table.py", file=sys.stderr)
            raise SystemExit(1)
    else:
        DOC.write_text(updated)
    rows = [
        [
            row.spec.key,
            row.spec.kind,
            "-" if row.to_detectable_ms is None else f"{row.to_detectable_ms:.1f}",
            "-" if row.reaction_ms is None else f"{row.reaction_ms:.1f}",
            "-" if row.to_state_ms is None else f"{row.to_state_ms:.1f}",
        ]
        for row in summarise(results)
    ]
    print(
        table(["fault", "class", "to detectable ms", "detectable to safe ms", "to state ms"], rows)
    )
    worst = worst_times(results)
    print(
        f"{len(results)} cases in {wall:.1f} s wall; worst detectable -> safe "
        f"{worst['reaction_ms']:.1f} ms ({worst['reaction_case']}), worst fault -> safe "
        f"{worst['fault_to_safe_ms']:.1f} ms ({worst['fault_to_safe_case']})"
    )
    payload = {
        "wall_s": round(wall, 1),
        "worst": worst,
        "cases": [{**r.to_json(), **case_times_ms(r)} for r in results],
    }
    print(f"{'checked' if args.check else 'wrote'} {DOC}; wrote {save('fault_table', payload)}")


if __name__ == "__main__":
    main()
