"""A harvest's figures in the compact shape of ``harvestd sim --json``.

A view of ``harvestd.report.summarize``, the one implementation of the figures (the module
docstring there defines each one), so a simulated harvest and the pick log's report agree.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from harvestd.records import PickRecord
from harvestd.report import FAULT_OUTCOMES
from harvestd.report import summarize as figures


def summarize(records: Sequence[PickRecord]) -> dict[str, Any]:
    """The figures of ``harvestd sim --json`` that come from the records alone: seconds, mm."""
    report = figures(records)
    error = report.approach_error_mm.stats
    return {
        "picks_attempted": report.picks_attempted,
        "picked": report.picked,
        "success_rate": report.success_rate,
        "cycle_s": {"mean": report.cycle_s.mean, "p95": report.cycle_s.p95},
        "harvest_s_per_picked": report.harvest_s_per_picked,
        "approach_error_mm": {"mean": error.mean, "p95": error.p95, "max": error.max},
        "picked_within_20mm": report.picked_within_20mm,
        "phases_s": dict(report.phases_s),
        "outcomes": dict(report.outcomes),
        "faults": [r.fault for r in records if r.fault and r.outcome in FAULT_OUTCOMES],
    }
