"""docs/safety.md's fault table is what the matrix measures now: a row for every fault of the
simulator, the same words, and times within 2 ms or 10 % of this run's."""

from __future__ import annotations

from pathlib import Path

import pytest

from harvestd.config.sim import FAULT_NAMES
from tests.faults.matrix import run_case
from tests.faults.safety_table import (
    COLUMNS,
    DETAIL_COLUMNS,
    TIME_COLUMNS,
    DocRow,
    parse,
    render,
)
from tests.faults.specs import cases

DOC = Path(__file__).resolve().parents[2] / "docs" / "safety.md"
REGENERATE = "docs/safety.md is out of date: run .venv/bin/python bench/fault_table.py"


def _close(documented: float | None, measured: float | None) -> bool:
    if documented is None or measured is None:
        return documented is measured
    return abs(documented - measured) <= max(2.0, 0.1 * abs(measured))


def _compare(doc_rows: list[DocRow], now_rows: list[DocRow], columns: tuple[str, ...]) -> None:
    assert [r.cells[columns[0]] for r in doc_rows] == [r.cells[columns[0]] for r in now_rows], (
        REGENERATE
    )
    for doc, now in zip(doc_rows, now_rows, strict=True):
        for column in columns:
            if column in TIME_COLUMNS:
                documented, measured = doc.time_ms(column), now.time_ms(column)
                assert _close(documented, measured), (
                    f"{doc.cells[columns[0]]}: {column} is {now.cells[column]} now, the doc says "
                    f"{doc.cells[column]}. {REGENERATE}"
                )
            else:
                assert doc.cells[column] == now.cells[column], (
                    f"{doc.cells[columns[0]]}: {column} differs. {REGENERATE}"
                )


@pytest.fixture(scope="module")
def measured() -> str:
    return render([run_case(key, point) for key, point in cases()])


def test_every_fault_of_the_simulator_has_a_row() -> None:
    rows = parse(DOC.read_text())
    named = {row.cells["fault"].split("`")[1] for row in rows}
    missing = set(FAULT_NAMES) - named
    assert not missing, f"docs/safety.md has no row for {sorted(missing)}. {REGENERATE}"
    assert {"stop", "e-stop"} <= named


def test_the_fault_table_is_what_the_matrix_measures(measured: str) -> None:
    document = DOC.read_text()
    _compare(parse(document), parse(measured), COLUMNS)


def test_every_case_in_the_doc_is_what_the_matrix_measures(measured: str) -> None:
    document = DOC.read_text()
    _compare(parse(document, DETAIL_COLUMNS), parse(measured, DETAIL_COLUMNS), DETAIL_COLUMNS)
