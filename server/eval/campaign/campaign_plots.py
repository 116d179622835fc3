"""A campaign's plots: each figure against each axis, one line per value of the other axes.

One PNG per axis (``plots/<axis>.png``), one panel per figure; a point is the figure's mean
over the completed runs at that value (the repeats, and any axis held apart by a line).
The seed's Fig. 20 is the one-axis case: traversal time against speed, one line per path.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from server.eval.campaign.figures import axis_values, by_value, mean

MAX_LINES = 12
"""Lines beyond this are drawn but left out of the legend."""


def _label(value: Any) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


def _numeric_axis(values: list[Any]) -> bool:
    return all(isinstance(v, int | float) and not isinstance(v, bool) for v in values)


def _wide(values: list[float]) -> bool:
    """Positive values over a ratio of 20 or more: a log scale reads them better."""
    return bool(values) and min(values) > 0 and max(values) / min(values) >= 20


def axis_plot(
    records: list[dict[str, Any]], axis: str, others: list[str], figures: list[str], out: Path
) -> Path:
    """Every figure against ``axis``; ``records`` are the completed runs."""
    values = axis_values(records, axis)
    numeric_x = _numeric_axis(values)
    x = [float(v) if numeric_x else float(i) for i, v in enumerate(values)]
    lines: dict[str, list[dict[str, Any]]] = {}
    for r in records:
        key = ", ".join(f"{o}={_label(r['axes'][o])}" for o in others) or "all runs"
        lines.setdefault(key, []).append(r)
    cols = min(3, len(figures))
    rows = -(-len(figures) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.3 * rows), squeeze=False)
    for k, figure in enumerate(figures):
        ax = axes[k // cols][k % cols]
        ys_all: list[float] = []
        for n, (label, recs) in enumerate(lines.items()):
            pts = [
                (xi, m)
                for xi, (_, group) in zip(x, by_value(recs, axis, values), strict=True)
                if (m := mean(group, figure)) is not None
            ]
            if not pts:
                continue
            ys_all += [p[1] for p in pts]
            shown = label if n < MAX_LINES else None
            ax.plot(*zip(*pts, strict=True), "o-", ms=3, lw=1, label=shown)
        ax.set_title(figure, fontsize=9)
        ax.set_xlabel(axis, fontsize=8)
        if numeric_x and _wide(x):
            ax.set_xscale("log")
        if _wide(ys_all):
            ax.set_yscale("log")
        if not numeric_x:
            ax.set_xticks(x, [_label(v) for v in values], fontsize=8)
        ax.tick_params(labelsize=7)
    for k in range(len(figures), rows * cols):
        axes[k // cols][k % cols].axis("off")
    if len(lines) > 1:
        axes[0][0].legend(fontsize=6)
    fig.tight_layout()
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{_file_name(axis)}.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _file_name(axis: str) -> str:
    return "".join(c if c.isalnum() or c in "._-" else "_" for c in axis)


__all__ = ["axis_plot"]
