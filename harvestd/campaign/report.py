"""``harvestd campaign report``: a campaign table's figures against each dimension, as JSON, as
tables for a person and as PNG plots."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from harvestd.campaign.stats import FIGURES, Estimate, along, dimensions, grid, label
from harvestd.campaign.table import CampaignTable

# The figures' names in the JSON: the success rate, and the true error's mean (mm).
JSON_NAMES = {"success_rate": "success_rate", "true_error_mm.mean": "true_error_mm"}


def _estimate(e: Estimate) -> dict[str, Any]:
    return {"mean": e.mean, "ci95": e.ci95, "seeds": e.seeds}


def report_data(table: CampaignTable) -> dict[str, Any]:
    """The report as one JSON object (docs/cli.md, ``harvestd campaign report --json``)."""
    rows = table.rows
    dims = dimensions(rows, table.axes)
    out: dict[str, Any] = {
        "spec": table.spec,
        "runs": len(rows),
        "seeds": len({r["seed"] for r in rows}),
        "dimensions": [
            {
                "name": label(column),
                "points": [
                    {
                        "value": p.value,
                        "runs": p.runs,
                        **{JSON_NAMES[f]: _estimate(e) for f, e in p.figures.items()},
                    }
                    for p in along(rows, column)
                ],
            }
            for column in dims
        ],
        "heatmap": None,
    }
    if len(dims) >= 2 and rows:
        grids = [grid(rows, dims[0], dims[1], f) for f in FIGURES]
        out["heatmap"] = {
            "row": label(dims[0]),
            "column": label(dims[1]),
            "row_values": grids[0].row_values,
            "column_values": grids[0].column_values,
            **{JSON_NAMES[g.figure]: g.means for g in grids},
        }
    return out


def _cell(e: dict[str, Any], scale: float, unit: str) -> str:
    if e["mean"] is None:
        return "-"
    text = f"{e['mean'] * scale:.2f}"
    if e["ci95"] is not None:
        text += f" ± {e['ci95'] * scale:.2f}"
    return text + unit


def format_report(data: dict[str, Any]) -> str:
    """The report as tables for a person: one per dimension."""
    lines = [f"{data['spec']}: {data['runs']} runs over {data['seeds']} seeds"]
    if not data["dimensions"]:
        lines.append("no dimension varies: nothing to compare")
    for dim in data["dimensions"]:
        headers = [dim["name"], "runs", "success (95 % CI)", "true error mean mm (95 % CI)"]
        cells = [
            [
                str(p["value"]),
                str(p["runs"]),
                _cell(p["success_rate"], 100.0, " %"),
                _cell(p["true_error_mm"], 1.0, ""),
            ]
            for p in dim["points"]
        ]
        widths = [max(len(r[i]) for r in [headers, *cells]) for i in range(len(headers))]
        lines.append("")
        for r in [headers, ["-" * w for w in widths], *cells]:
            lines.append("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip())
    if data["plots"]:
        lines += ["", "plots: " + ", ".join(data["plots"])]
    return "\n".join(lines)


def write_plots(table: CampaignTable, directory: Path) -> list[Path]:
    """One PNG per dimension (``along-NAME.png``) and, with two or more, ``heatmap.png``."""
    from harvestd.campaign.figures import plot_along, plot_grid

    directory.mkdir(parents=True, exist_ok=True)
    rows = table.rows
    dims = dimensions(rows, table.axes)
    written = []
    for column in dims:
        name = "".join(c if c.isalnum() or c in "-_." else "_" for c in label(column))
        written.append(plot_along(column, along(rows, column), directory / f"along-{name}.png"))
    if len(dims) >= 2 and rows:
        grids = [grid(rows, dims[0], dims[1], f) for f in FIGURES]
        written.append(plot_grid(grids, directory / "heatmap.png"))
    return written
