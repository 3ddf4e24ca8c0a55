"""A campaign's figures as PNG files (matplotlib, the ``plot`` extra; Agg canvas, no display):
each figure against each dimension with its confidence interval over seeds, and a heatmap of
each figure over the first two dimensions."""

from __future__ import annotations

import math
from pathlib import Path

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from harvestd.campaign.stats import FIGURES, Grid, Point, label


def _save(fig: Figure, path: Path) -> Path:
    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=100, format="png")
    return path


def _numeric(points: list[Point]) -> bool:
    return all(isinstance(p.value, int | float) and not isinstance(p.value, bool) for p in points)


def plot_along(column: str, points: list[Point], path: Path) -> Path:
    """Each figure against the dimension ``column``: the mean over seeds, the 95 % interval
    as error bars."""
    fig = Figure(figsize=(4.2 * len(FIGURES), 3.4), layout="constrained")
    numeric = _numeric(points)
    xs = [p.value for p in points] if numeric else list(range(len(points)))
    for i, (figure, name) in enumerate(FIGURES.items()):
        ax = fig.add_subplot(1, len(FIGURES), i + 1)
        kept = [
            (x, e.mean, e.ci95 or 0.0)
            for x, p in zip(xs, points, strict=True)
            if (e := p.figures[figure]).mean is not None
        ]
        ax.errorbar(
            [x for x, _, _ in kept],
            [m for _, m, _ in kept],
            yerr=[c for _, _, c in kept],
            marker="o",
            capsize=4,
            color="tab:blue",
        )
        if numeric and len(xs) > 2 and min(xs) > 0 and max(xs) / min(xs) >= 8:
            ax.set_xscale("log", base=2)
        if not numeric:
            ax.set_xticks(xs, [str(p.value) for p in points])
        ax.set_xlabel(label(column))
        ax.set_title(name, loc="left", fontsize="medium")
        if figure == "success_rate":
            ax.set_ylim(-0.05, 1.05)
        ax.grid(alpha=0.3)
    seeds = max((e.seeds for p in points for e in p.figures.values()), default=0)
    fig.suptitle(f"against {label(column)}: mean over {seeds} seeds, 95 % interval", size=10)
    return _save(fig, path)


def plot_grid(grids: list[Grid], path: Path) -> Path:
    """Heatmaps, one per figure, over two dimensions; each cell the mean over seeds."""
    fig = Figure(figsize=(4.6 * len(grids), 3.8), layout="constrained")
    for i, g in enumerate(grids):
        ax = fig.add_subplot(1, len(grids), i + 1)
        cells = [[math.nan if v is None else v for v in row] for row in g.means]
        image = ax.imshow(cells, origin="lower", aspect="auto", cmap="viridis")
        ax.set_xticks(range(len(g.column_values)), [str(v) for v in g.column_values])
        ax.set_yticks(range(len(g.row_values)), [str(v) for v in g.row_values])
        ax.set_xlabel(label(g.column))
        ax.set_ylabel(label(g.row))
        ax.set_title(FIGURES[g.figure], loc="left", fontsize="medium")
        for r, row in enumerate(g.means):
            for c, v in enumerate(row):
                if v is not None:
                    ax.text(c, r, f"{v:.2f}", ha="center", va="center", color="white", size=8)
        fig.colorbar(image, ax=ax)
    return _save(fig, path)
