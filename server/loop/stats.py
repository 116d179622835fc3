"""Tick timing: whole-tick and per-stage times, kept cheaply and summarised rarely.

A tick stamps ``perf_counter_ns`` at each stage boundary into a preallocated ring; the
percentiles are computed every ``SUMMARY_EVERY`` ticks (0.2 % of ticks, so the summary never
sets the tick's own p99).
"""

from __future__ import annotations

import os
import threading
import time
from collections import deque

import numpy as np

STAGES: tuple[str, ...] = ("input", "shaping", "ik", "sim", "sensing", "safety", "publish")
"""The tick's stages, in order (``input`` covers Zenoh draining, commands and teleop)."""
WINDOW = 2000
"""Ticks kept for the percentiles."""
SUMMARY_EVERY = 500
SUMMARY_PHASE = 2
"""The summary is made when ``tick_count % SUMMARY_EVERY == SUMMARY_PHASE`` (the count after
the tick): an even count is a tick that did not sense (``loop.sense_every`` = 2 senses at
odd counts after it) and, with ``loop.snapshot_every`` = 10, not a state snapshot's (counts
that are multiples of 10): the three periodic jobs never share a tick."""
HIST_BIN_MS = 0.01
"""Resolution of the run-long histograms (tick time, lag, latency): 10 µs."""
SLOW_TICK_MS = 3.0
"""A tick longer than this (wall) is kept in ``TickTimes.slow`` with its breakdown."""
SLOW_TICKS_KEPT = 32


def _run_delay_ns(fd: int) -> int:
    """This thread's time spent runnable but waiting for a CPU (``/proc/thread-self/
    schedstat``, second field: the kernel's ``run_delay``), ns; 0 when unreadable."""
    try:
        return int(os.pread(fd, 64, 0).split()[1])
    except (OSError, IndexError, ValueError):
        return 0


class Histogram:
    """Counts of a non-negative quantity in fixed bins, over a whole run (cheap to add to).

    Two copies of ``counts`` taken at different times give the distribution between them
    (``percentiles(since=...)``): how the benchmark measures over its own interval.
    """

    def __init__(self, bin_width: float, n_bins: int = 5000) -> None:
        self.bin_width = bin_width
        self.counts = np.zeros(n_bins, dtype=np.int64)
        self._last = n_bins - 1

    def add(self, value: float) -> None:
        i = int(value / self.bin_width)
        self.counts[i if 0 <= i < self._last else (self._last if i > 0 else 0)] += 1

    def sparse(self) -> dict[str, int]:
        """Non-empty bins as ``{bin index: count}`` (JSON-ready)."""
        # One copy first: another thread (the bus's stats reply) reads while the tick adds,
        # and np.nonzero releases the GIL between its count and its fill.
        counts = self.counts.copy()
        (nz,) = np.nonzero(counts)
        return dict(zip(map(str, nz.tolist()), counts[nz].tolist(), strict=True))

    @staticmethod
    def percentiles(counts: dict[str, int], ps: tuple[float, ...], bin_width: float) -> list[float]:
        """Percentiles (upper bin edges) of a sparse count table."""
        if not counts:
            return [0.0 for _ in ps]
        keys = sorted(int(k) for k in counts)
        c = np.cumsum([counts[str(k)] for k in keys])
        out = []
        for p in ps:
            j = int(np.searchsorted(c, p / 100.0 * c[-1]))
            out.append((keys[min(j, len(keys) - 1)] + 1) * bin_width)
        return out


class TickTimes:
    """A ring of the last ``WINDOW`` ticks' stage boundaries, in ns."""

    def __init__(self, window: int = WINDOW) -> None:
        self.stamps = np.zeros((window, len(STAGES) + 1), dtype=np.int64)
        self.ik_s = np.zeros(window)
        self.count = 0
        self._row = self.stamps[0]
        self.tick_hist = Histogram(HIST_BIN_MS)
        """Whole-tick times of the whole run, ms."""
        self.tick_cpu_hist = Histogram(HIST_BIN_MS)
        """The ticks' thread CPU times, ms: the tick's own work, without the waits for a core
        or the GIL that a loaded machine adds to the wall time."""
        self.tick_wait_hist = Histogram(HIST_BIN_MS)
        """The ticks' time runnable but off the CPU (preempted, or waiting for a core), ms:
        the kernel's per-thread ``run_delay``. Wall - CPU - this = time blocked (the GIL, a
        lock, a page fault's I/O)."""
        self.slow: deque[dict[str, object]] = deque(maxlen=SLOW_TICKS_KEPT)
        """The last ticks longer than ``SLOW_TICK_MS``: ``{"tick", "t_mono", "wall_ms",
        "cpu_ms", "wait_ms", "blocked_ms", "stages_ms"}`` (``t_mono``: ``time.monotonic()`` at
        its end, the clock every local process shares; ``wait``: runnable, no core; ``blocked``:
        the rest beyond CPU and wait, e.g. the GIL held by another thread)."""
        self._cpu0 = 0
        self._wait0 = 0
        self._thread: int | None = None
        self._schedstat = -1

    def begin(self, t_ns: int) -> None:
        self._row = self.stamps[self.count % len(self.stamps)]
        self._row[0] = t_ns
        if self._thread != (me := threading.get_ident()):
            self._open_schedstat(me)
        self._cpu0 = time.thread_time_ns()
        self._wait0 = _run_delay_ns(self._schedstat) if self._schedstat >= 0 else 0

    def _open_schedstat(self, thread: int) -> None:
        """The calling thread's schedstat (the tick's thread may change: a test's stepping,
        then the driver's)."""
        if self._schedstat >= 0:
            os.close(self._schedstat)
            self._schedstat = -1
        self._thread = thread
        try:
            self._schedstat = os.open("/proc/thread-self/schedstat", os.O_RDONLY)
        except OSError:
            self._schedstat = -1

    def __del__(self) -> None:
        if getattr(self, "_schedstat", -1) >= 0:
            os.close(self._schedstat)

    def mark(self, stage: int, t_ns: int) -> None:
        """The end of stage ``stage`` (0-based index into STAGES)."""
        self._row[stage + 1] = t_ns

    def end(self, ik_s: float) -> None:
        self.ik_s[self.count % len(self.stamps)] = ik_s
        row = self._row
        wall_ms = (int(row[-1]) - int(row[0])) * 1e-6
        cpu_ms = (time.thread_time_ns() - self._cpu0) * 1e-6
        fd = self._schedstat
        wait_ms = (_run_delay_ns(fd) - self._wait0) * 1e-6 if fd >= 0 else 0.0
        self.tick_hist.add(wall_ms)
        self.tick_cpu_hist.add(cpu_ms)
        self.tick_wait_hist.add(wait_ms)
        if wall_ms > SLOW_TICK_MS:
            d = np.diff(row) * 1e-6
            self.slow.append(
                {
                    "tick": self.count,
                    "t_mono": round(time.monotonic(), 4),
                    "wall_ms": round(wall_ms, 3),
                    "cpu_ms": round(cpu_ms, 3),
                    "wait_ms": round(wait_ms, 3),
                    "blocked_ms": round(max(0.0, wall_ms - cpu_ms - wait_ms), 3),
                    "stages_ms": {n: round(float(d[i]), 3) for i, n in enumerate(STAGES)},
                }
            )
        self.count += 1

    def _rows(self) -> np.ndarray:
        n = min(self.count, len(self.stamps))
        return self.stamps[:n]

    def tick_ms(self) -> np.ndarray:
        """Whole-tick times of the window, ms (first stamp to the last)."""
        rows = self._rows()
        return (rows[:, -1] - rows[:, 0]) * 1e-6

    def stage_us(self) -> dict[str, np.ndarray]:
        rows = self._rows()
        d = np.diff(rows, axis=1) * 1e-3
        return {name: d[:, i] for i, name in enumerate(STAGES)}

    def summary(self) -> tuple[float, float, float, float]:
        """Tick p50, p99 and IK p50, p99 in ms over the window (zeros before any tick)."""
        if self.count == 0:
            return 0.0, 0.0, 0.0, 0.0
        tick = self.tick_ms()
        n = min(self.count, len(self.stamps))
        ik = self.ik_s[:n] * 1e3
        t50, t99 = np.percentile(tick, [50, 99])
        i50, i99 = np.percentile(ik, [50, 99])
        return float(t50), float(t99), float(i50), float(i99)

    def stage_p50_us(self) -> dict[str, float]:
        """Per-stage medians, µs (the benchmark's breakdown)."""
        if self.count == 0:
            return {name: 0.0 for name in STAGES}
        return {k: round(float(np.median(v)), 1) for k, v in self.stage_us().items()}
