"""A harvest's figures from its pick records: success, cycle time, phases, approach error."""

from __future__ import annotations

from collections import Counter
from typing import Any

import numpy as np

from harvestd.records import PHASES, PickRecord


def _stats(values: list[float], scale: float = 1.0) -> dict[str, float | None]:
    if not values:
        return {"mean": None, "p95": None, "max": None}
    arr = np.asarray(values) * scale
    return {
        "mean": float(arr.mean()),
        "p95": float(np.percentile(arr, 95)),
        "max": float(arr.max()),
    }


def summarize(records: list[PickRecord]) -> dict[str, Any]:
    """The figures of ``harvestd sim --json`` that come from the records alone."""
    attempted = len(records)
    picked = [r for r in records if r.outcome == "picked"]
    errors = [r.approach_error_m for r in records if r.approach_error_m is not None]
    picked_errors = [r.approach_error_m for r in picked if r.approach_error_m is not None]
    cycle = _stats([r.cycle_s for r in records])
    return {
        "picks_attempted": attempted,
        "picked": len(picked),
        "success_rate": len(picked) / attempted if attempted else 0.0,
        "cycle_s": {"mean": cycle["mean"], "p95": cycle["p95"]},
        "approach_error_mm": _stats(errors, 1e3),
        "picked_within_20mm": (
            sum(e < 0.02 for e in picked_errors) / len(picked_errors) if picked_errors else None
        ),
        "phases_s": {
            p: float(np.mean([r.phases_s.get(p, 0.0) for r in records])) if records else 0.0
            for p in PHASES
        },
        "outcomes": dict(Counter(r.outcome for r in records)),
        "faults": [r.fault for r in records if r.fault],
    }
