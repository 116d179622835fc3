"""Typed number fields: what the operator types is what is sent, sign included.

viser's number and vector inputs are Mantine ``NumberInput``s bound to the value the server
holds. Typed key by key, "-0.5" passes through "-0", which parses to -0, which the field
redraws as "0": the sign is gone before the "." is typed, and the goal goes out as +0.5.
A goal is a vector the operator composes and then sends, so its fields are text: the text
stays exactly as typed ("-", "-0", "-0.", ".5", "1e-1" on the way), and it becomes numbers
once, when the goal is sent, or is refused with the reason.
"""

from __future__ import annotations

import math
import re

import numpy as np

NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")
"""A decimal number as people type it: no ``inf``/``nan`` words, no ``_`` separators (both
of which Python's ``float`` would take)."""
SEPARATOR = re.compile(r"\s*[,;\s]\s*")


class FieldError(ValueError):
    """A field's text is not the numbers it must hold; the message says which part."""


def parse_vector(text: str, *, n: int = 3, name: str = "value") -> np.ndarray:
    """The ``n`` numbers of ``text`` ("0, 2.5, -6", commas, semicolons or spaces between).

    Raises:
        FieldError: Not exactly ``n`` numbers, a part that is not a number, or one that
            is not finite (``1e999``).
    """
    parts = [p for p in SEPARATOR.split(text.strip()) if p]
    if len(parts) != n:
        raise FieldError(f"{name}: {n} numbers separated by commas, got {len(parts)} in {text!r}")
    values = []
    for part in parts:
        if NUMBER.fullmatch(part) is None:
            raise FieldError(f"{name}: {part!r} is not a number")
        value = float(part)
        if not math.isfinite(value):
            raise FieldError(f"{name}: {part!r} is out of range")
        values.append(value)
    return np.array(values)


def format_vector(v: np.ndarray, digits: int = 2) -> str:
    """``v`` as a field shows it: fixed decimals, comma-separated, never "-0.00"."""
    return ", ".join(f"{round(float(x), digits) + 0.0:.{digits}f}" for x in v)
