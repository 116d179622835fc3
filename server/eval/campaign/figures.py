"""Which summary figures a campaign's report shows, and their values per axis value.

The spec's ``[report] figures`` names them (``summary.json`` keys, dotted); without it the
report takes every number that differs between the runs (at most ``DEFAULT_MAX``),
leaving out the wall-clock ones. A figure's value for an axis value is its mean over the
completed runs with that value.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

from server.eval.campaign.results import SUMMARY, figure_value, flatten, is_wall_clock, numeric

DEFAULT_MAX = 12


def choose(records: list[dict[str, Any]], named: Iterable[str]) -> list[str]:
    """The report's figures: those named, or the numbers that vary between the runs."""
    named = list(named)
    if named:
        return named
    seen: dict[str, set[Any]] = {}
    for rec in records:
        for key, value in flatten(rec["summary"], "").items():
            if not is_wall_clock(SUMMARY + key) and numeric(value) is not None:
                seen.setdefault(key, set()).add(value)
    varying = [k for k, v in seen.items() if len(v) > 1]
    return (varying or list(seen))[:DEFAULT_MAX]


def completed(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [r for r in records if r["error"] is None and r["summary"] is not None]


def mean(records: list[dict[str, Any]], figure: str) -> float | None:
    """The figure's mean over the records that have it as a number (None if none)."""
    values = [numeric(figure_value(r, figure)) for r in records]
    present = [v for v in values if v is not None]
    return math.fsum(present) / len(present) if present else None


def by_value(
    records: list[dict[str, Any]], axis: str, values: Iterable[Any]
) -> list[tuple[Any, list[dict[str, Any]]]]:
    """The records of each value of ``axis``, in the axis's order."""
    return [(v, [r for r in records if r["axes"].get(axis) == v]) for v in values]


def axis_values(records: list[dict[str, Any]], axis: str) -> list[Any]:
    """The values ``axis`` took, in the order they first appear (the spec's order)."""
    out: list[Any] = []
    for r in records:
        v = r["axes"].get(axis)
        if v not in out:
            out.append(v)
    return out


__all__ = ["DEFAULT_MAX", "axis_values", "by_value", "choose", "completed", "mean"]
