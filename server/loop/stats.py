"""Tick timing: whole-tick and per-stage times, kept cheaply and summarised rarely.

A tick stamps ``perf_counter_ns`` at each stage boundary into a preallocated ring; the
percentiles are computed every ``SUMMARY_EVERY`` ticks (0.2 % of ticks, so the summary never
sets the tick's own p99).
"""

from __future__ import annotations

import numpy as np

STAGES: tuple[str, ...] = ("input", "shaping", "ik", "sim", "sensing", "safety", "publish")
"""The tick's stages, in order (``input`` covers Zenoh draining, commands and teleop)."""
WINDOW = 2000
"""Ticks kept for the percentiles."""
SUMMARY_EVERY = 500


class TickTimes:
    """A ring of the last ``WINDOW`` ticks' stage boundaries, in ns."""

    def __init__(self, window: int = WINDOW) -> None:
        self.stamps = np.zeros((window, len(STAGES) + 1), dtype=np.int64)
        self.ik_s = np.zeros(window)
        self.count = 0
        self._row = self.stamps[0]

    def begin(self, t_ns: int) -> None:
        self._row = self.stamps[self.count % len(self.stamps)]
        self._row[0] = t_ns

    def mark(self, stage: int, t_ns: int) -> None:
        """The end of stage ``stage`` (0-based index into STAGES)."""
        self._row[stage + 1] = t_ns

    def end(self, ik_s: float) -> None:
        self.ik_s[self.count % len(self.stamps)] = ik_s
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
