"""Range checks for the configuration's dataclasses.

A value out of range is a ``ValueError`` that names the field; ``server.config.merge``
turns it into a ``ConfigError`` with the field's path (``loop: rate_hz must be ...``), so
``python -m server --set loop.rate_hz=0`` says so and exits 2 instead of failing later.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any


def check_ranges(
    obj: Any,
    *,
    positive: Iterable[str] = (),
    non_negative: Iterable[str] = (),
    at_least_one: Iterable[str] = (),
) -> None:
    """Raise ``ValueError`` unless each named field of ``obj`` is in its range: finite and
    > 0 (``positive``), finite and >= 0 (``non_negative``), an integer >= 1 (``at_least_one``)."""
    for name in positive:
        value = getattr(obj, name)
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    for name in non_negative:
        value = getattr(obj, name)
        if not (math.isfinite(value) and value >= 0):
            raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
    for name in at_least_one:
        value = getattr(obj, name)
        if value < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {value!r}")


__all__ = ["check_ranges"]
