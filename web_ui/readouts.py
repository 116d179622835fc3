"""The shared readouts: alarm banner, forces, force plots, joints, RCM/retina and loop status.

One set of handles for every browser (``server.gui``), refreshed from snapshots; plus
``AlarmNotifier``, which turns each safety state transition into a notification on every
connected browser.
"""

from __future__ import annotations

import html
import math
import time
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
import viser

from server.robot_config import JOINT_NAMES
from server.safety import SafetyState
from web_ui.levels import RGB, STATE_NOTIFICATION_COLOR, STATE_RGB, css, level_of
from web_ui.link import ServerLink, UiEvent, UiView
from web_ui.plots import ForcePlot

LINEAR_JOINTS = 3
"""q1..q3 are the linear stages (shown in mm); q4..q7 are angles (shown in degrees)."""
NEAR_LIMIT_FRACTION = 0.05
REALTIME_OK = 0.99
"""Simulated seconds per wall second below this colour the real-time readout as a problem."""
PLOT_SAMPLE_HZ = 15.0
"""150 points over 10 s: finer than the chart's pixels need, and light on the wire."""

_STATE_HINT = {
    SafetyState.NORMAL: "",
    SafetyState.WARN: "motion allowed",
    SafetyState.HALT: "only retraction allowed · Acknowledge when clear",
    SafetyState.ESTOP: "all motion refused · Reset to resume",
}


def _fmt(value: float | None, digits: int, unit: str) -> str:
    if value is None or not math.isfinite(value):
        return "—"
    return f"{value:.{digits}f} {unit}"


def banner_html(snap: UiView) -> str:
    """The state, what raised it, and why goals are being modified or refused."""
    s = snap.safety
    lines = [f"{c.name}: {c.message}" for c in s.alarms]
    lines += [f"{c.name}: {c.message}" for c in s.warnings]
    active = {c.name for c in s.alarms}
    lines += [f"latched {a.name}: {a.message}" for a in s.latched if a.name not in active]
    refused = [m for m in snap.modifications if m.startswith("safety_")]
    if refused:
        lines.append("goal " + ", ".join(refused).replace("safety_", ""))
    if snap.ik_guard:
        lines.append(f"IK guard: {snap.ik_guard}")
    hint = _STATE_HINT[s.state]
    detail = "".join(f"<div>{html.escape(line)}</div>" for line in lines[:6])
    return (
        f'<div id="sher-banner" data-state="{s.state.name}" style="background:'
        f"{css(STATE_RGB[s.state])};color:white;border-radius:6px;padding:8px 10px;"
        f'font-family:sans-serif">'
        f'<div style="font-size:1.25em;font-weight:700">{s.state.name}'
        f'<span style="font-size:0.7em;font-weight:400;margin-left:8px">{html.escape(hint)}'
        f"</span></div>"
        f'<div style="font-size:0.8em">{detail}</div></div>'
    )


def forces_html(snap: UiView, loop: ServerLink) -> str:
    cfg = loop.config.safety
    cells = []
    for key, label, value, band, digits in (
        ("tip", "Tip force", snap.tip_force_mN, cfg.tip_force_mN, 2),
        ("sclera", "Sclera force", snap.sclera_force_mN, cfg.sclera_force_mN, 1),
    ):
        color = css(RGB[level_of(value, band)])
        cells.append(
            f'<div style="flex:1;border:2px solid {color};border-radius:6px;padding:4px 8px">'
            f'<div style="font-size:0.8em;color:#555">{label}</div>'
            f'<div id="sher-{key}-force" style="font-size:1.6em;font-weight:700;color:{color}">'
            f"{_fmt(value, digits, 'mN')}</div>"
            f'<div style="font-size:0.7em;color:#777">warn {band.warn:g} · alarm {band.alarm:g}'
            f"</div></div>"
        )
    return f'<div style="display:flex;gap:6px;font-family:sans-serif">{"".join(cells)}</div>'


def joints_html(q: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> str:
    rows = []
    for i, name in enumerate(JOINT_NAMES):
        span = upper[i] - lower[i]
        frac = float(np.clip((q[i] - lower[i]) / span, 0.0, 1.0))
        near = min(frac, 1.0 - frac) < NEAR_LIMIT_FRACTION
        color = css(RGB["alarm"] if near else RGB["normal"])
        value = q[i] * 1e3 if i < LINEAR_JOINTS else math.degrees(q[i])
        unit = "mm" if i < LINEAR_JOINTS else "°"
        rows.append(
            f'<div style="display:flex;align-items:center;gap:6px;height:16px">'
            f'<span style="width:22px">{name}</span>'
            f'<div style="flex:1;height:8px;background:#e6e6e6;border-radius:4px;'
            f'position:relative"><div style="position:absolute;left:calc({frac * 100:.1f}% - 3px);'
            f'top:-2px;width:6px;height:12px;border-radius:2px;background:{color}"></div></div>'
            f'<span style="width:64px;text-align:right">{value:+.2f} {unit}</span></div>'
        )
    return f'<div style="font-family:monospace;font-size:0.75em">{"".join(rows)}</div>'


def status_html(snap: UiView, loop: ServerLink) -> str:
    cfg = loop.config.safety
    st = snap.state
    lp, inp, traj = st.loop, st.input, st.trajectory
    rcm_color = css(RGB[level_of(st.rcm_err_mm, cfg.rcm_error_mm)])
    retina_color = css(RGB[level_of(st.retina_dist_mm, cfg.eye_margin_mm)])
    if inp.bridge_alive is None:
        bridge = "no bridge seen"
    else:
        bridge = "connected" if inp.bridge_alive else "LOST"
    slow = lp.realtime_factor < REALTIME_OK and lp.rate_hz > 0
    rt_color = css(RGB["alarm" if slow else "normal"])
    rows = [
        ("Mode", st.mode + (" (engaged)" if st.engaged else "")),
        ("RCM error", f'<span style="color:{rcm_color}">{_fmt(st.rcm_err_mm, 3, "mm")}</span>'),
        (
            "Retina distance",
            f'<span id="sher-retina" style="color:{retina_color}">'
            f"{_fmt(st.retina_dist_mm, 2, 'mm')}</span>",
        ),
        (
            "Real time",
            f'<span id="sher-realtime" style="color:{rt_color}">'
            f"×{lp.realtime_factor:.3f}</span> · lag {lp.lag_ms:.1f} ms"
            + (" · RT" if lp.rt_sched else ""),
        ),
        ("Loop rate", _fmt(lp.rate_hz, 0, "Hz") + f" · {lp.deadline_misses} missed"),
        ("Tick p50 / p99", f"{lp.tick_ms_p50:.2f} / {lp.tick_ms_p99:.2f} ms"),
        ("IK p50 / p99", f"{lp.ik_ms_p50:.2f} / {lp.ik_ms_p99:.2f} ms"),
        ("Bridge", bridge),
        (
            "Input",
            f"{inp.state} · age {_fmt(inp.age_ms, 0, 'ms')} · {inp.rejected} rejected",
        ),
        ("Round trip", _fmt(inp.rtt_ms, 1, "ms")),
        (
            "Trajectory",
            f"{html.escape(traj.name)} · {traj.phase} {traj.progress:.0%}" if traj.name else "—",
        ),
        ("Recording", html.escape(st.recording) if st.recording else "—"),
    ]
    body = "".join(
        f'<tr><td style="color:#666;padding-right:8px">{k}</td><td>{v}</td></tr>' for k, v in rows
    )
    return f'<table id="sher-status" style="font-size:0.8em;font-family:sans-serif">{body}</table>'


class Readouts:
    """Shared readout handles in the current GUI container; ``update`` refreshes them."""

    def __init__(
        self, gui: viser.GuiApi, loop: ServerLink, *, plot_window_s: float, rate_hz: float
    ):
        self._loop = loop
        self._lower = np.asarray(loop.config.robot.lower())
        self._upper = np.asarray(loop.config.robot.upper())
        snap = loop.snapshot
        cfg = loop.config.safety
        self.banner = gui.add_html(banner_html(snap))
        self.forces = gui.add_html(forces_html(snap, loop))
        self.tip_plot = ForcePlot(
            gui,
            "tip mN",
            cfg.tip_force_mN,
            window_s=plot_window_s,
            sample_hz=min(rate_hz, PLOT_SAMPLE_HZ),
            stroke="#1f6feb",
        )
        self.sclera_plot = ForcePlot(
            gui,
            "sclera mN",
            cfg.sclera_force_mN,
            window_s=plot_window_s,
            sample_hz=min(rate_hz, PLOT_SAMPLE_HZ),
            stroke="#8250df",
        )
        with gui.add_folder("Joints"):
            self.joints = gui.add_html(joints_html(snap.q, self._lower, self._upper))
        with gui.add_folder("Status"):
            self.status = gui.add_html(status_html(snap, self._loop))

    def sample(self, snap: UiView) -> None:
        """Record this snapshot's forces for the plots (every UI frame)."""
        self.tip_plot.push(snap.t, snap.tip_force_mN)
        self.sclera_plot.push(snap.t, snap.sclera_force_mN)

    def update(self, snap: UiView) -> None:
        """Refresh text and plots (a few times per second is enough to read)."""
        self.banner.content = banner_html(snap)
        self.forces.content = forces_html(snap, self._loop)
        self.joints.content = joints_html(snap.q, self._lower, self._upper)
        self.status.content = status_html(snap, self._loop)
        self.tip_plot.refresh(snap.t)
        self.sclera_plot.refresh(snap.t)


MINOR_NOTICE_S = 6.0
"""NORMAL/WARN notices close after this; transitions within it update the open notice."""
ALARM_NOTICE_S = 20.0


@dataclass
class _MinorNotice:
    handle: viser.NotificationHandle
    t_created: float
    count: int


class AlarmNotifier:
    """Notifies every browser of each new safety state transition in the event log.

    Every transition into or out of HALT/ESTOP gets its own notification. NORMAL↔WARN
    transitions (a warning that comes and goes) update the browser's open notice within
    its lifetime, with a count, instead of stacking a new one per flicker.
    """

    def __init__(self, server: viser.ViserServer, snap: UiView):
        self._server = server
        self._last_seq = snap.safety.events[-1].seq if snap.safety.events else 0
        self._minor: dict[int, _MinorNotice] = {}
        self.notified = 0
        """Transitions notified so far (each once, by its sequence number)."""

    def _new_events(self, events: tuple[UiEvent, ...]) -> Iterable[UiEvent]:
        new = [e for e in events if e.seq > self._last_seq]
        if events:
            self._last_seq = max(self._last_seq, events[-1].seq)
        return new

    def update(self, snap: UiView) -> None:
        for e in self._new_events(snap.safety.events):
            if e.from_state != e.to_state:
                self.notified += 1
                self._notify(e)

    def _notify(self, e: UiEvent) -> None:
        title = f"{e.from_state.name} → {e.to_state.name}"
        color = STATE_NOTIFICATION_COLOR[e.to_state]
        severe = max(e.from_state, e.to_state) >= SafetyState.HALT
        now = time.monotonic()
        clients = self._server.get_clients()
        self._minor = {k: v for k, v in self._minor.items() if k in clients}
        for client_id, client in clients.items():
            notice = self._minor.get(client_id)
            if not severe and notice is not None and now - notice.t_created < MINOR_NOTICE_S:
                notice.count += 1
                notice.handle.title = title
                notice.handle.body = (
                    f"{e.cause} ({notice.count} changes in {now - notice.t_created:.0f} s)"
                )
                notice.handle.color = color
                continue
            handle = client.add_notification(
                title,
                e.cause,
                color=color,
                auto_close_seconds=ALARM_NOTICE_S if severe else MINOR_NOTICE_S,
                with_close_button=True,
            )
            if not severe:
                self._minor[client_id] = _MinorNotice(handle, now, 1)
