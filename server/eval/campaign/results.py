"""A campaign's results: one record per run, and ``results.parquet`` built from them.

A record holds the row's axis values and seed, the verdict (``pass``: the run met its
tolerances or targets, exit 0; ``fail``: it completed and missed them, exit 1; ``error``:
it did not complete), ``error`` (None for a completed run, its reason otherwise), every
figure of its ``summary.json`` as ``summary.<key>.<key>`` (a list as JSON text), the
wall time, the worker, the attempts, and the log. Apart from ``wall_s``, ``worker`` and
``attempts``, and the summary's own wall-clock figures (``WALL_CLOCK_FIGURES``), a record
depends only on the spec: the same on one worker or on many, in any order.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Literal

from server.eval.campaign.grid import Row
from server.eval.campaign.task import RunOutcome

Verdict = Literal["pass", "fail", "error"]
EXECUTION_COLUMNS = ("wall_s", "worker", "attempts")
"""Where and how long a run ran, and how often it was started."""
WALL_CLOCK_FIGURES = ("ik_ms", "tick_ms", "realtime_factor")
"""Figures of a path run's summary measured on the wall clock (the IK's and the tick's
compute time, the real-time factor); the rest is simulated."""
SUMMARY = "summary."


def verdict(exit_code: int | None, error: str | None) -> Verdict:
    if error is not None:
        return "error"
    return "pass" if exit_code == 0 else "fail"


def record(
    row: Row,
    outcome: RunOutcome | None,
    *,
    attempts: int,
    crash: str | None = None,
    log: str | None = None,
) -> dict[str, Any]:
    """The result of ``row``: from its outcome, or (``outcome`` None) the worker's crash."""
    error = crash if outcome is None else outcome.error
    code = None if outcome is None else outcome.exit_code
    return {
        "row": row.index,
        "run_id": row.run_id,
        "axes": row.values,
        "repeat": row.repeat,
        "seed": row.seed,
        "verdict": verdict(code, error),
        "error": error,
        "exit_code": code,
        "summary": None if outcome is None else outcome.summary,
        "wall_s": None if outcome is None else round(outcome.wall_s, 3),
        "worker": None if outcome is None else outcome.worker,
        "attempts": attempts,
        "log": log,
        "log_tail": None if outcome is None else outcome.log_tail,
        "command": row.command(),
    }


def flatten(summary: dict[str, Any] | None, prefix: str = SUMMARY) -> dict[str, Any]:
    """``{"pos_err_mm": {"max": 1}}`` → ``{"summary.pos_err_mm.max": 1}``; lists as JSON."""
    out: dict[str, Any] = {}
    for key, value in (summary or {}).items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(flatten(value, name + "."))
        elif isinstance(value, list):
            out[name] = json.dumps(value)
        else:
            out[name] = value
    return out


def columns(rec: dict[str, Any]) -> dict[str, Any]:
    """A record as one flat row of the table, in column order."""
    head = {"row": rec["row"], "run_id": rec["run_id"]}
    head.update({name: _cell(v) for name, v in rec["axes"].items()})
    for key in ("repeat", "seed", "verdict", "error", "exit_code"):
        head[key] = rec[key]
    head.update(flatten(rec["summary"]))
    for key in (*EXECUTION_COLUMNS, "log", "log_tail", "command"):
        head[key] = rec[key]
    return head


def _cell(value: Any) -> Any:
    return json.dumps(value) if isinstance(value, list | tuple) else value


def is_wall_clock(column: str) -> bool:
    """A column that measures the run's execution rather than the simulation."""
    if column in EXECUTION_COLUMNS:
        return True
    return any(
        column == f"{SUMMARY}{f}" or column.startswith(f"{SUMMARY}{f}.") for f in WALL_CLOCK_FIGURES
    )


def table(records: list[dict[str, Any]]):
    """The records (in row order) as a pyarrow table, one typed column per name."""
    import pyarrow as pa

    flat = [columns(r) for r in sorted(records, key=lambda r: r["row"])]
    names: dict[str, None] = {}
    for f in flat:
        names.update(dict.fromkeys(f))
    arrays = {}
    for name in names:
        values = [f.get(name) for f in flat]
        arrays[name] = pa.array(*_typed(values))
    return pa.table(arrays)


def _typed(values: list[Any]) -> tuple[list[Any], Any]:
    """One type per column: bool, int64, float64 (NaN for a non-finite number) or string."""
    import pyarrow as pa

    present = [v for v in values if v is not None]
    if all(isinstance(v, bool) for v in present):
        return values, pa.bool_()
    if all(isinstance(v, int) and not isinstance(v, bool) for v in present):
        return values, pa.int64()
    if all(isinstance(v, int | float) and not isinstance(v, bool) for v in present):
        return [None if v is None else float(v) for v in values], pa.float64()
    return [None if v is None else v if isinstance(v, str) else json.dumps(v) for v in values], (
        pa.string()
    )


def write_parquet(records: list[dict[str, Any]], path: Path) -> None:
    import pyarrow.parquet as pq

    tmp = path.with_suffix(".parquet.tmp")
    pq.write_table(table(records), tmp)
    tmp.replace(path)


def figure_value(rec: dict[str, Any], key: str) -> Any:
    """A figure of a record's summary by its dotted key (None if absent)."""
    node: Any = rec["summary"]
    for part in key.split("."):
        if not isinstance(node, dict) or part not in node:
            return None
        node = node[part]
    return node


def numeric(value: Any) -> float | None:
    """A figure as a number for tables and plots (True is 1), None if it is not one."""
    if isinstance(value, bool | int | float) and math.isfinite(float(value)):
        return float(value)
    return None


__all__ = [
    "EXECUTION_COLUMNS",
    "WALL_CLOCK_FIGURES",
    "columns",
    "figure_value",
    "flatten",
    "is_wall_clock",
    "numeric",
    "record",
    "table",
    "verdict",
    "write_parquet",
]
