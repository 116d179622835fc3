"""Live uPlot charts: the tip and sclera forces with their threshold lines, and one more chart
of a channel picked from a dropdown (the joints, the RCM error, the eye's angle, the tip's
depth), all over the last seconds.

Zoom is uPlot's own: drag across a chart to zoom into that stretch of time, double-click to
zoom out (viser keeps a zoom across data updates). **Pause plots** freezes every chart (the
samples go on being recorded, so un-pausing shows the newest window at once), which is how a
zoomed stretch is read before it scrolls by. The charts, their channel and the pause are the
page's, shared by every browser like every readout; each browser's zoom is its own.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import viser
import viser.uplot as uplot

from server.model.robot_config import JOINT_LABELS
from server.safety import ThresholdBand
from web_ui.link import ServerLink, UiView

ZOOM_CURSOR = uplot.Cursor(
    show=True,
    drag=uplot.Cursor_Drag(x=True, y=False, setScale=True),
    points=uplot.Cursor_Points(show=False),
)
"""Drag across a chart to zoom into that time; double-click to zoom out."""
PAUSE_HINT = "Freeze the charts to read them; drag across a chart to zoom, double-click back"


class _Ring:
    """The last ``window_s × sample_hz`` samples of ``width`` values, against time."""

    def __init__(self, width: int, *, window_s: float, sample_hz: float):
        self.n = max(2, round(window_s * sample_hz))
        self.window_s = window_s
        self._t = np.full(self.n, math.nan)
        self._v = np.full((self.n, width), math.nan)
        self._head = 0
        self._period = 1.0 / sample_hz
        self._last_t = -math.inf

    def push(self, t: float, values: Sequence[float]) -> None:
        if t < self._last_t - 1.0:  # A new server run: its clock starts again.
            self._t[:] = math.nan
            self._v[:] = math.nan
            self._head = 0
            self._last_t = -math.inf
        if t < self._last_t + 0.999 * self._period:
            return
        self._last_t = t
        self._t[self._head] = t
        v = np.asarray(values, dtype=float)
        self._v[self._head] = np.where(np.isfinite(v), v, math.nan)
        self._head = (self._head + 1) % self.n

    def ordered(self, now: float) -> tuple[np.ndarray, np.ndarray]:
        """Times relative to ``now`` (oldest first) and the values, (n,) and (n, width)."""
        order = np.r_[self._head : self.n, 0 : self._head]
        t, v = self._t[order] - now, self._v[order]
        # uPlot wants increasing x: slots not filled yet sit at the left edge, with the oldest
        # sample's values (or 0), so they neither draw a line nor stretch the y range.
        empty = ~np.isfinite(t)
        if empty.any():
            filled = np.flatnonzero(~empty)
            v[empty] = v[filled[0]] if filled.size else 0.0
        return np.where(empty, -self.window_s, t), v


class ForcePlot:
    """One force (mN) against time, the newest sample at t = 0, with its warn and alarm lines.

    Samples go into a fixed ring buffer (``window_s × sample_hz``, pushes faster than
    ``sample_hz`` are dropped); ``refresh`` sends the buffer in time order, unless ``paused``.
    Every refresh sends all four float64 series to every browser, so the buffer stays small.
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
        self._ring = _Ring(1, window_s=window_s, sample_hz=sample_hz)
        self._warn = np.full(self._ring.n, band.warn)
        self._alarm = np.full(self._ring.n, band.alarm)
        self.paused = False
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
            cursor=ZOOM_CURSOR,
            aspect=3.0,
        )

    def push(self, t: float, value_mN: float) -> None:
        self._ring.push(t, (value_mN,))

    def _data(self, now: float) -> tuple[np.ndarray, ...]:
        t, v = self._ring.ordered(now)
        return t, v[:, 0], self._warn, self._alarm

    def refresh(self, now: float) -> None:
        if not self.paused:
            self.handle.data = self._data(now)


@dataclass(frozen=True)
class Channel:
    """A chart's worth of values from each state: ``values(snap)`` gives one per series."""

    title: str
    series: tuple[str, ...]
    values: Callable[[UiView], Sequence[float]]
    y_range: tuple[float, float] | None = None
    """Fixed y limits (the joints' 0..100 %), or None to fit the data."""


STROKES = ("#1f6feb", "#8250df", "#1a7f37", "#bf3989", "#9a6700", "#0a7ea4", "#cf222e")


def channels(link: ServerLink) -> dict[str, Channel]:
    """The channels the page offers, by their name in the dropdown (the first is shown
    first: one series, the lightest chart to redraw ten times a second)."""
    lo = np.asarray(link.config.robot.lower())
    span = np.asarray(link.config.robot.upper()) - lo

    def joints(s: UiView) -> Sequence[float]:
        return list(100.0 * (np.asarray(s.q) - lo) / span)

    def depth(s: UiView) -> Sequence[float]:
        # How deep the tip is past the port (the eye frame's origin), and its retina distance.
        return (float(np.linalg.norm(s.tip_p_eye)) * 1e3, s.state.retina_dist_mm)

    return {
        # In µm: uPlot writes its axis labels with 3 decimals at most, and a held RCM's
        # error (a few µm) was labelled 0, 0, 0 in mm.
        "RCM error (µm)": Channel("RCM error", ("RCM error µm",), lambda s: (s.rcm_err_mm * 1e3,)),
        "Tip depth (mm)": Channel(
            "tip depth", ("depth past the port mm", "to the retina mm"), depth
        ),
        "Eye angle (°)": Channel(
            "eye angle",
            ("eye angle °", "believed °"),
            lambda s: (s.state.eye.angle_deg, s.state.eye.est_angle_deg),
        ),
        "Joints (% of range)": Channel(
            "joint % of range", tuple(JOINT_LABELS), joints, y_range=(0.0, 100.0)
        ),
    }


class ChannelPlot:
    """The pause checkbox for every chart, a channel dropdown and the chosen channel's chart.

    Every channel is recorded all the time (a few floats per sample), so a channel chosen
    shows its last window at once; each has its own chart, only the chosen one visible and
    refreshed.
    """

    def __init__(
        self,
        gui: viser.GuiApi,
        link: ServerLink,
        *,
        window_s: float,
        sample_hz: float,
        also: Sequence[ForcePlot] = (),
    ):
        self._channels = channels(link)
        self._also = tuple(also)
        self._rings = {
            name: _Ring(len(c.series), window_s=window_s, sample_hz=sample_hz)
            for name, c in self._channels.items()
        }
        self._now = 0.0
        self.pause = gui.add_checkbox("Pause plots", False, hint=PAUSE_HINT)
        first = next(iter(self._channels))
        self.choice = gui.add_dropdown("Plot", tuple(self._channels), initial_value=first)
        self.handles: dict[str, viser.GuiUplotHandle] = {}
        for name, c in self._channels.items():
            y = (
                uplot.Scale(auto=False, range=c.y_range)
                if c.y_range is not None
                else uplot.Scale(auto=True)
            )
            self.handles[name] = gui.add_uplot(
                data=self._data(name),
                series=(
                    uplot.Series(label="t (s)"),
                    *(
                        uplot.Series(label=label, stroke=STROKES[i % len(STROKES)], width=1.5)
                        for i, label in enumerate(c.series)
                    ),
                ),
                scales={
                    "x": uplot.Scale(time=False, auto=False, range=(-window_s, 0.0)),
                    "y": y,
                },
                legend=uplot.Legend(show=True, live=False),
                cursor=ZOOM_CURSOR,
                aspect=2.4,
                visible=name == first,
            )
        self.pause.on_update(lambda _: self._set_paused(self.pause.value))
        self.choice.on_update(lambda _: self._show(self.choice.value))

    @property
    def paused(self) -> bool:
        return self.pause.value

    def _set_paused(self, on: bool) -> None:
        for plot in self._also:
            plot.paused = on
        if not on:  # The newest window at once, not at the next refresh.
            self.refresh(self._now)
            for plot in self._also:
                plot.refresh(self._now)

    def _show(self, name: str) -> None:
        for other, handle in self.handles.items():
            if other != name:
                handle.visible = False
        if not self.paused:
            self.handles[name].data = self._data(name)
        self.handles[name].visible = True

    def push(self, snap: UiView) -> None:
        """Record this state's value of every channel (every UI frame; thinned by time)."""
        for name, c in self._channels.items():
            self._rings[name].push(snap.t, c.values(snap))

    def _data(self, name: str) -> tuple[np.ndarray, ...]:
        t, v = self._rings[name].ordered(self._now)
        return (t, *(v[:, i] for i in range(v.shape[1])))

    def refresh(self, now: float) -> None:
        """Send the chosen channel's window, unless paused (the force charts refresh
        themselves, and pause with this checkbox)."""
        self._now = now
        if not self.paused:
            name = self.choice.value
            self.handles[name].data = self._data(name)
