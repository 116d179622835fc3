"""A campaign's ``report.md``: every run, then a table and a plot per axis.

The runs table gives each run's figures as its ``summary.json`` has them (6 significant
digits); an axis's table gives, per value, how many runs passed, failed and did not
complete, and each figure's mean over the completed ones.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from server.eval.campaign.figures import axis_values, by_value, choose, completed, mean
from server.eval.campaign.results import figure_value

PLOTS_DIR = "plots"


def fmt(value: Any) -> str:
    """A cell: 6 significant digits, yes/no, or a dash for a missing value."""
    if value is None:
        return "–"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value).replace("|", "\\|")


def _table(head: list[str], rows: list[list[str]]) -> list[str]:
    return [
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
        *("| " + " | ".join(r) + " |" for r in rows),
    ]


def runs_table(records: list[dict[str, Any]], axes: list[str], figures: list[str]) -> list[str]:
    rows = [
        [
            r["run_id"],
            *(fmt(r["axes"].get(a)) for a in axes),
            str(r["seed"]),
            r["verdict"],
            *(fmt(figure_value(r, f)) for f in figures),
        ]
        for r in records
    ]
    return _table(["run", *axes, "seed", "verdict", *figures], rows)


def axis_table(records: list[dict[str, Any]], axis: str, figures: list[str]) -> list[str]:
    rows = []
    for value, group in by_value(records, axis, axis_values(records, axis)):
        ok = completed(group)
        counts = [sum(r["verdict"] == v for r in group) for v in ("pass", "fail", "error")]
        rows.append([fmt(value), str(len(group)), *map(str, counts)])
        rows[-1] += [fmt(mean(ok, f)) for f in figures]
    return _table([axis, "runs", "pass", "fail", "error", *figures], rows)


def write_report(
    out: Path,
    records: list[dict[str, Any]],
    *,
    name: str,
    description: str,
    axes: list[str],
    total: int,
    figures: list[str],
    plots: bool = True,
) -> Path:
    """``out/report.md`` (and ``out/plots/``) for the campaign's finished ``records``."""
    figures = choose(records, figures)
    ok = completed(records)
    counts = {v: sum(r["verdict"] == v for r in records) for v in ("pass", "fail", "error")}
    lines = [f"# Campaign: {name}", ""]
    if description:
        lines += [description.strip(), ""]
    lines += [
        f"{len(records)} of {total} runs have a result: {counts['pass']} pass, "
        f"{counts['fail']} fail (completed, outside their tolerances or targets), "
        f"{counts['error']} did not complete. Every figure of every run is in "
        "`results.parquet`; each run's own output (summary.json, report.md, run.log) is in "
        "`runs/<run>/`, and its command in the parquet's `command` column.",
        "",
        "## Runs",
        "",
        *runs_table(records, axes, figures),
        "",
    ]
    for axis in axes:
        lines += [
            f"## {axis}",
            "",
            "Per value: the runs, their verdicts, and each figure's mean over the completed runs.",
            "",
            *axis_table(records, axis, figures),
            "",
        ]
        if plots and ok and figures and len(axis_values(ok, axis)) > 1:
            from server.eval.campaign.campaign_plots import axis_plot

            others = [a for a in axes if a != axis]
            path = axis_plot(ok, axis, others, figures, out / PLOTS_DIR)
            lines += [f"![{axis}]({PLOTS_DIR}/{path.name})", ""]
    failed = [r for r in records if r["error"] is not None]
    if failed:
        lines += ["## Runs that did not complete", ""]
        lines += _table(
            ["run", "error", "log"],
            [[r["run_id"], fmt(r["error"]), fmt(r["log"])] for r in failed],
        )
        lines.append("")
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path


__all__ = ["axis_table", "fmt", "runs_table", "write_report"]
