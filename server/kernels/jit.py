"""How a kernel is compiled: ahead of the loop, from typed signatures, cached on disk.

Every kernel is ``numba.njit`` with explicit signatures, ``cache=True``, no ``parallel``
and no ``fastmath`` (IEEE arithmetic in the order written). Explicit signatures compile
at import (or load numba's cache) and then disable compiling: a call with other types is
a ``TypeError``, never a compile inside a tick. ``NUMBA_DISABLE_JIT=1`` turns every kernel
into the plain Python function it is written as (for debugging, and a test run that
proves the two agree).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any, TypeVar, cast

import numba

F = TypeVar("F", bound=Callable[..., Any])

KERNELS: list[Any] = []
"""Every kernel's dispatcher (or, without the JIT, its function), in import order."""

_load_s = [0.0]


def kernel(*signatures: str) -> Callable[[F], F]:
    """``numba.njit(signatures, cache=True)``, recorded in ``KERNELS`` with its load time."""

    def wrap(fn: F) -> F:
        t0 = time.perf_counter()
        compiled = numba.njit(list(signatures), cache=True)(fn)
        _load_s[0] += time.perf_counter() - t0
        KERNELS.append(compiled)
        return cast(F, compiled)

    return wrap


def load_seconds() -> float:
    """Seconds spent compiling or loading the kernels imported so far."""
    return _load_s[0]


def cache_misses() -> int:
    """How many signatures were compiled rather than loaded from numba's cache."""
    total = 0
    for k in KERNELS:
        stats = getattr(k, "stats", None)
        if stats is not None:
            total += sum(stats.cache_misses.values())
    return total


def summary() -> str:
    """One line on how the kernels came to be: compiled now (how long) or from the cache."""
    if not KERNELS or not hasattr(KERNELS[0], "signatures"):
        return f"{len(KERNELS)} kernels as plain Python (NUMBA_DISABLE_JIT)"
    misses = cache_misses()
    how = f"{misses} compiled (now cached)" if misses else "loaded from numba's cache"
    return f"{len(KERNELS)} kernels: {how} in {load_seconds():.2f} s"
