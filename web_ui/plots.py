"""Live uPlot charts of the tip and sclera forces over the last seconds, with threshold lines."""

from __future__ import annotations

import math

import numpy as np
import viser
import viser.uplot as uplot

from server.safety import ThresholdBand


class ForcePlot:
    """One force (mN) against time, the newest sample at t = 0, with its warn and alarm lines.

    Samples go into a fixed ring buffer (``window_s × sample_hz``, pushes faster than
    ``sample_hz`` are dropped); ``refresh`` sends the buffer in time order. Every refresh
    sends all four float64 series to every browser, so the buffer stays small.
    """

    def __init__(
        self,
        gui: viser.GuiApi,
        title: str,
        band: ThresholdBand,
        *,
        window_s: float,
        sample_hz: float,
        stroke: str,
    ):
        self._n = max(2, round(window_s * sample_hz))
        self._t = np.full(self._n, math.nan)
        self._v = np.zeros(self._n)
        self._head = 0
        self._period = 1.0 / sample_hz
        self._last_t = -math.inf
        self._window_s = window_s
        self._warn = np.full(self._n, band.warn)
        self._alarm = np.full(self._n, band.alarm)
        self.handle = gui.add_uplot(
            data=self._data(0.0),
            series=(
                uplot.Series(label="t (s)"),
                uplot.Series(label=title, stroke=stroke, width=2),
                uplot.Series(label="warn", stroke="#eb9600", width=1, dash=(6.0, 4.0)),
                uplot.Series(label="alarm", stroke="#d62828", width=1, dash=(6.0, 4.0)),
            ),
            scales={
                "x": uplot.Scale(time=False, auto=False, range=(-window_s, 0.0)),
                "y": uplot.Scale(auto=True),
            },
            legend=uplot.Legend(show=True, live=False),
            cursor=uplot.Cursor(show=False),
            aspect=3.0,
        )

    def push(self, t: float, value_mN: float) -> None:
        if t < self._last_t - 1.0:  # A new server run: its clock starts again.
            self._t[:] = math.nan
            self._v[:] = 0.0
            self._head = 0
            self._last_t = -math.inf
        if t < self._last_t + 0.999 * self._period:
            return
        self._last_t = t
        self._t[self._head] = t
        self._v[self._head] = value_mN if math.isfinite(value_mN) else math.nan
        self._head = (self._head + 1) % self._n

    def _data(self, now: float) -> tuple[np.ndarray, ...]:
        order = np.r_[self._head : self._n, 0 : self._head]
        t = self._t[order] - now
        valid = np.isfinite(t)
        # uPlot wants increasing x: slots not filled yet sit at the left edge.
        t = np.where(valid, t, -self._window_s)
        return t, self._v[order], self._warn, self._alarm

    def refresh(self, now: float) -> None:
        self.handle.data = self._data(now)
