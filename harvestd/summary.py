"""A harvest's figures in the compact shape of ``harvestd sim --json``.

A view of ``harvestd.report.summarize``, the one implementation of the figures (the module
docstring there defines each one), so a simulated harvest and the pick log's report agree.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from harvestd.records import PickRecord
from harvestd.report import FAULT_OUTCOMES, Distribution, MissFigures
from harvestd.report import summarize as figures


def _brief(d: Distribution) -> dict[str, float | None]:
    return {"mean": d.mean, "p95": d.p95, "max": d.max}


def _miss(figure: MissFigures) -> dict[str, Any]:
    """A true figure: in all, and its ``yz`` and ``x`` parts (mm; null without the plant)."""
    return {**_brief(figure.total), "yz": _brief(figure.yz), "x": _brief(figure.x)}


def summarize(records: Sequence[PickRecord]) -> dict[str, Any]:
    """The figures of ``harvestd sim --json`` that come from the records alone: seconds, mm."""
    report = figures(records)
    return {
        "picks_attempted": report.picks_attempted,
        "picked": report.picked,
        "success_rate": report.success_rate,
        "cycle_s": {"mean": report.cycle_s.mean, "p95": report.cycle_s.p95},
        "harvest_s_per_picked": report.harvest_s_per_picked,
        "approach_error_mm": _brief(report.approach_error_mm.stats),
        "true_error_mm": _miss(report.true_error_mm),
        "tube_to_apple_mm": _miss(report.tube_to_apple_mm),
        "marker_error_mm": _miss(report.marker_error_mm),
        "picked_within_20mm": report.picked_within_20mm,
        "phases_s": dict(report.phases_s),
        "detach_s": {
            "mean": report.detach_s.mean,
            "p50": report.detach_s.p50,
            "p95": report.detach_s.p95,
            "max": report.detach_s.max,
        },
        "outcomes": dict(report.outcomes),
        "faults": [r.fault for r in records if r.fault and r.outcome in FAULT_OUTCOMES],
    }
