"""The shared readouts: alarm banner, E-STOP, forces, goal panel, force plots, joints, status.

One set of handles for every browser (``server.gui``), refreshed from snapshots; plus
``AlarmNotifier``, which turns each safety state transition into a notification on every
connected browser. When no state has arrived for ``STALE_S`` the readouts are redrawn grey
with the data's age (``Readouts.update(snap, stale_s=...)``), so a dead server never looks
live.
"""

from __future__ import annotations

import html
import math
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np
import viser

from server.model.robot_config import JOINT_LABELS
from server.protocol.state import InputMsg
from server.safety import SafetyState
from web_ui.alarm_text import EventLog, active_lines, alarm_list_html, is_note
from web_ui.levels import (
    GREY,
    RGB,
    STATE_NOTIFICATION_COLOR,
    STATE_RGB,
    Level,
    css,
    level_of,
)
from web_ui.link import ServerLink, UiEvent, UiView
from web_ui.plots import ChannelPlot, ForcePlot

LINEAR_JOINTS = 3
"""q1..q3 are the linear stages (shown in mm); q4..q7 are angles (shown in degrees)."""
NEAR_LIMIT_FRACTION = 0.05
REALTIME_OK = 0.99
"""Simulated seconds per wall second below this colour the real-time readout as a problem."""
PLOT_SAMPLE_HZ = 15.0
"""150 points over 10 s: finer than the chart's pixels need, and light on the wire."""
STALE_S = 0.25
"""No state for this long: the page shows DISCONNECTED and greys its readouts."""
BANNER_PX = 68
"""The banner's fixed height: a change of state or of its reasons never moves the layout."""
BANNER_LINES = 2
NEAR_PORT_MM = 3.0
"""A tip this close to the port is in the entry region, where the retina beside the port is
the nearest (about 1 mm at home)."""


REFUSED_TEXT = {
    "safety_refuse": "The safety monitor refuses every motion of the goal.",
    "safety_retract_only": "The safety monitor allows only retraction along the shaft (or, "
    "for a tip-force alarm, motion away from the tissue).",
}
"""Why the goal does not move, when the safety monitor filters it (``goal.modifications``)."""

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


def signed(value: float, digits: int) -> str:
    """``+1.25``/``-0.50``, and ``+0.00`` for anything that rounds to zero (never ``-0.00``)."""
    if not math.isfinite(value):
        return "—"
    r = round(value, digits)
    return f"{(r if r != 0 else 0.0):+.{digits}f}"


def _vec(v: np.ndarray, scale: float, digits: int) -> list[str]:
    return [signed(float(x) * scale, digits) for x in v]


def _colour(level: Level, stale: bool) -> str:
    return css(GREY if stale else RGB[level])


InputChip = tuple[str, str, Level | None, str]
"""The input chip: its state (``data-input``), its text, its level (None: grey) and why."""


def input_chip(snap: UiView) -> InputChip:
    """What drives the robot and whether it can: in omni mode ENGAGED, PRESS THE CLUTCH
    (with the reason), OMNI LOST (red, with how long ago) or NO INPUT; in another mode that
    mode (the Omni's health is in Status)."""
    st = snap.state
    inp = st.input
    if st.mode != "omni":
        return "MODE", st.mode.upper(), None, ""
    if inp.state == "lost":
        ago = "" if inp.age_ms is None else f" · {inp.age_ms / 1e3:.1f} s ago"
        return "LOST", f"OMNI LOST{ago}", "alarm", inp.disengaged or ""
    if inp.state == "no_input":
        return "NO_INPUT", "NO INPUT", "warn", "no Omni bridge is sending: start one"
    if st.engaged:
        return "ENGAGED", "ENGAGED", "normal", ""
    return "CLUTCH", "PRESS THE CLUTCH", "warn", inp.disengaged or ""


def _chip_html(snap: UiView, stale: bool) -> str:
    state, text, level, why = input_chip(snap)
    colour = css(GREY) if stale or level is None else css(RGB[level])
    return (
        f'<span id="sher-input-chip" data-input="{state}" title="{html.escape(why)}" '
        f'style="float:right;background:white;color:{colour};border-radius:4px;'
        f'padding:0 6px;font-size:0.7em;font-weight:700;margin-top:2px">'
        f"{html.escape(text)}</span>"
    )


def more_html(n: int) -> str:
    """The banner's last line when ``n`` reasons do not fit: a click opens the alarm list's
    fold (the page's script, ``web_ui/page_script.py``)."""
    return (
        '<div id="sher-more" style="text-decoration:underline;cursor:pointer">'
        f"+{n} more: open Alarms and events</div>"
    )


def banner_html(snap: UiView, loop: ServerLink, stale_s: float | None = None) -> str:
    """The state, what raised it, and why goals are being modified or refused; or, with
    ``stale_s``, DISCONNECTED and the data's age. Always ``BANNER_PX`` high."""
    s = snap.safety
    if stale_s is not None:
        state_attr, colour = "DISCONNECTED", css(GREY)
        title = f"DISCONNECTED — data {stale_s:.1f} s old"
        hint = ""
        lines = [
            f"no state from the server for {stale_s:.1f} s: the readouts are frozen",
            f"last state {s.state.name} at t = {snap.t:.2f} s",
        ]
    else:
        state_attr, colour = s.state.name, css(STATE_RGB[s.state])
        title, hint = s.state.name, _STATE_HINT[s.state]
        lines = active_lines(snap, loop)
        refused = [m for m in snap.modifications if m.startswith("safety_")]
        if refused:
            lines.append(REFUSED_TEXT.get(refused[0], f"goal {refused[0]}"))
        if snap.ik_guard:
            lines.append(f"IK guard: {snap.ik_guard}")
    more = len(lines) - BANNER_LINES
    shown = lines[:BANNER_LINES] if more <= 0 else lines[: BANNER_LINES - 1]
    detail = "".join(
        f'<div style="white-space:nowrap;overflow:hidden;text-overflow:ellipsis">'
        f"{html.escape(line)}</div>"
        for line in shown
    )
    if more > 0:
        detail += more_html(more + 1)
    return (
        f'<div id="sher-banner" data-state="{state_attr}" data-t="{snap.t:.1f}" '
        f'style="background:{colour};color:white;border-radius:6px;padding:6px 10px;'
        f"height:{BANNER_PX}px;box-sizing:border-box;overflow:hidden;"
        f'font-family:sans-serif">'
        f'<div style="font-size:1.2em;font-weight:700;white-space:nowrap;overflow:hidden;'
        f'text-overflow:ellipsis">{_chip_html(snap, stale_s is not None)}{html.escape(title)}'
        f'<span style="font-size:0.65em;font-weight:400;margin-left:8px">{html.escape(hint)}'
        f"</span></div>"
        f'<div style="font-size:0.78em;line-height:1.35">{detail}</div></div>'
    )


def forces_html(snap: UiView, loop: ServerLink, stale: bool = False) -> str:
    cfg = loop.config.safety
    cells = []
    for key, label, value, band, digits in (
        ("tip", "Tip force", snap.tip_force_mN, cfg.tip_force_mN, 2),
        ("sclera", "Sclera force", snap.sclera_force_mN, cfg.sclera_force_mN, 1),
    ):
        color = _colour(level_of(value, band), stale)
        cells.append(
            f'<div style="flex:1;border:2px solid {color};border-radius:6px;padding:2px 8px">'
            f'<div style="font-size:0.78em;color:#555">{label}'
            f"{' (stale)' if stale else ''}</div>"
            f'<div id="sher-{key}-force" data-stale="{int(stale)}" style="font-size:1.5em;'
            f'font-weight:700;color:{color}">{_fmt(value, digits, "mN")}</div>'
            f'<div style="font-size:0.68em;color:#777">warn {band.warn:g} · alarm {band.alarm:g}'
            f"</div></div>"
        )
    return f'<div style="display:flex;gap:6px;font-family:sans-serif">{"".join(cells)}</div>'


def _cone_deg(loop: ServerLink, p_eye_mm: np.ndarray) -> float:
    """The direction cone's half-angle at a goal (GoalShaper.cone_half_angle), degrees."""
    c = loop.config.ik.shaping
    eye = loop.eye
    p = p_eye_mm * 1e-3
    rel = p - eye.center_eye
    if float(rel @ p) <= 0.0:
        return c.cone_far_deg
    dist = eye.retina_radius - float(np.linalg.norm(rel))
    s = (dist - c.goal_margin_m) / max(c.cone_far_m - c.goal_margin_m, 1e-9)
    return c.cone_near_deg + (c.cone_far_deg - c.cone_near_deg) * min(1.0, max(0.0, s))


def goal_reasons(snap: UiView, loop: ServerLink) -> list[tuple[str, str]]:
    """Each goal modification of this state, in words: ``(modification, sentence)``."""
    c = loop.config.ik.shaping
    g = snap.state.goal
    eye = loop.eye
    requested = np.array(g.requested_p_eye_mm)
    target = np.array(g.target_p_eye_mm)
    mods = g.modifications
    out: list[tuple[str, str]] = []
    for m in mods:
        if m == "retina_margin":
            past = (
                float(np.linalg.norm(requested * 1e-3 - eye.center_eye)) - eye.retina_radius
            ) * 1e3
            where = f"the request is {past:.2f} mm past it" if past > 0 else "the request is closer"
            out.append((m, f"held {c.goal_margin_m * 1e3:.2f} mm above the retina ({where})"))
        elif m == "lens":
            grown = (eye.config.lens_margin_m + c.goal_margin_m) * 1e3
            out.append((m, f"outside the lens keep-out (the lens grown by {grown:.2f} mm)"))
        elif m == "cone":
            out.append(
                (m, f"direction limited to {_cone_deg(loop, target):.0f}° from the retina normal")
            )
        elif m == "reach":
            out.append(
                (m, f"direction limited to the snake's {c.reach_cone_deg:.0f}° bend from the shaft")
            )
        elif m == "rate_limited" and "slow_zone" not in mods:
            out.append((m, f"speed capped at {g.speed_cap_mm_s:.1f} mm/s (max speed)"))
        elif m == "slow_zone":
            near = (c.slow_zone_m + c.slow_ramp_m) * 1e3
            out.append(
                (
                    m,
                    f"speed capped at {g.speed_cap_mm_s:.1f} mm/s near the retina "
                    f"(slower within {near:.1f} mm of it)",
                )
            )
        elif m == "lens_path":
            out.append((m, f"around the lens keep-out, at most {c.lens_slide_speed_mm_s:.1f} mm/s"))
        elif m == "safety_refuse":
            out.append((m, f"motion refused by the safety monitor ({snap.safety.state.name})"))
        elif m == "safety_retract_only":
            out.append((m, "HALT: only the retraction along the shaft is executed"))
        elif m != "rate_limited":
            out.append((m, m.replace("_", " ")))
    return out


def goal_html(snap: UiView, loop: ServerLink, stale: bool = False) -> str:
    """Requested and shaped goal side by side, the tip, the gaps between them, and why."""
    g = snap.state.goal
    requested = np.array(g.requested_p_eye_mm)
    target = np.array(g.target_p_eye_mm)
    active = np.array(g.p_eye_mm)
    tip = np.array(snap.state.tip.p_eye_mm)
    shaped_gap = float(np.linalg.norm(target - requested))
    to_go = float(np.linalg.norm(tip - requested))
    tracking = float(np.linalg.norm(tip - active))
    rows = []
    for key, label, v in (
        ("requested", "Requested", requested),
        ("shaped", "Shaped", target),
        ("tip", "Tip", tip),
    ):
        cells = "".join(f'<td style="text-align:right">{x}</td>' for x in _vec(v, 1.0, 2))
        rows.append(f'<tr id="sher-goal-{key}"><td style="color:#666">{label}</td>{cells}</tr>')
    d = "".join(
        f'<td style="text-align:right">{x}</td>' for x in _vec(np.array(snap.state.tip.dir), 1, 2)
    )
    rows.append(f'<tr id="sher-goal-tipdir"><td style="color:#666">Tip dir</td>{d}</tr>')
    reasons = goal_reasons(snap, loop)
    grey = "color:#888;" if stale else ""
    if reasons:
        colour = "#888" if stale else "#a15c00"
        items = "".join(
            f'<li data-reason="{m}" style="color:{colour}">{html.escape(text)}</li>'
            for m, text in reasons
        )
        why = f'<ul id="sher-goal-reasons" style="margin:2px 0 0 0;padding-left:16px">{items}</ul>'
    else:
        why = '<div id="sher-goal-reasons" style="color:#2e7d32">goal as requested</div>'
    return (
        f'<div id="sher-goal" style="font-family:sans-serif;font-size:0.78em;'
        f'padding:0 12px 0 4px;box-sizing:border-box;{grey}">'
        f'<table style="border-collapse:collapse;width:100%;table-layout:fixed;'
        f'font-variant-numeric:tabular-nums"><colgroup><col style="width:31%">'
        f'<col style="width:23%"><col style="width:23%"><col style="width:23%"></colgroup>'
        f'<tr style="color:#888"><td>eye mm</td><td style="text-align:right">x</td>'
        f'<td style="text-align:right">y</td><td style="text-align:right">z</td></tr>'
        f"{''.join(rows)}</table>"
        f'<div id="sher-goal-gap">shaped − requested <b>{shaped_gap:.2f} mm</b> · '
        f'<span id="sher-to-go" title="from the tip to the goal that was asked for">'
        f"to go <b>{to_go:.3f} mm</b></span> · "
        f'<span id="sher-tracking" title="from the tip to the rate-limited goal the IK tracks '
        f'now">tracking <b>{tracking:.3f} mm</b></span></div>{why}</div>'
    )


def joints_html(q: np.ndarray, lower: np.ndarray, upper: np.ndarray, stale: bool = False) -> str:
    rows = []
    for i, name in enumerate(JOINT_LABELS):
        span = upper[i] - lower[i]
        frac = float(np.clip((q[i] - lower[i]) / span, 0.0, 1.0))
        near = min(frac, 1.0 - frac) < NEAR_LIMIT_FRACTION
        color = _colour("alarm" if near else "normal", stale)
        value = q[i] * 1e3 if i < LINEAR_JOINTS else math.degrees(q[i])
        unit = "mm" if i < LINEAR_JOINTS else "°"
        rows.append(
            f'<div style="display:flex;align-items:center;gap:6px;height:15px">'
            f'<span style="width:118px;white-space:nowrap">{name}</span>'
            f'<div style="flex:1;height:8px;background:#e6e6e6;border-radius:4px;'
            f'position:relative"><div style="position:absolute;left:calc({frac * 100:.1f}% - 3px);'
            f'top:-2px;width:6px;height:12px;border-radius:2px;background:{color}"></div></div>'
            f'<span style="width:72px;text-align:right">{signed(value, 2)} {unit}</span></div>'
        )
    return f'<div style="font-family:monospace;font-size:0.75em">{"".join(rows)}</div>'


def recording_html(path: str | None, error: str | None, stale: bool = False) -> str:
    """The recording's path; once one stopped by itself (a write failed), why, in red."""
    if path:
        return html.escape(path)
    if error:
        colour = _colour("alarm", stale)
        return f'<span id="sher-recording-error" style="color:{colour}">{html.escape(error)}</span>'
    return "—"


def input_html(inp: InputMsg) -> str:
    """The input's state and age, and what of it was not used: rejected, and, once any, the
    locked stream's missed poses, the poses shed by a flood, and other streams' poses."""
    parts = [f"{html.escape(inp.state)} · age {_fmt(inp.age_ms, 0, 'ms')}"]
    parts.append(f"{inp.rejected} rejected")
    parts += [
        f'<span id="sher-input-{name}">{n} {name}</span>'
        for name, n in (("missed", inp.missed), ("shed", inp.shed), ("foreign", inp.foreign))
        if n
    ]
    return " · ".join(parts)


def status_html(snap: UiView, loop: ServerLink, stale: bool = False) -> str:
    cfg = loop.config.safety
    st = snap.state
    lp, inp, traj = st.loop, st.input, st.trajectory
    rcm_color = _colour(level_of(st.rcm_err_mm, cfg.rcm_error_mm), stale)
    retina_color = _colour(level_of(st.retina_dist_mm, cfg.eye_margin_mm), stale)
    if inp.bridge_alive is None:
        bridge = "no bridge seen"
    else:
        bridge = "connected" if inp.bridge_alive else "LOST"
    slow = lp.realtime_factor < REALTIME_OK and lp.rate_hz > 0
    rt_color = _colour("alarm" if slow else "normal", stale)
    nominal = lp.rate_hz / lp.realtime_factor if lp.realtime_factor > 0 else math.nan
    near_port = float(np.linalg.norm(st.tip.p_eye_mm)) < NEAR_PORT_MM
    retina_note = (
        " · beside the port" if near_port else f" · warns below {cfg.eye_margin_mm.warn:g} mm"
    )
    notes = [w for w in snap.safety.warnings if is_note(w.name, loop)]
    rows = [
        (
            "Mode",
            html.escape(st.mode)
            + (" (engaged)" if st.engaged else "")
            + (
                f' · <span id="sher-disengaged">{html.escape(inp.disengaged)}</span>'
                if inp.disengaged
                else ""
            ),
        ),
        ("RCM error", f'<span style="color:{rcm_color}">{_fmt(st.rcm_err_mm, 3, "mm")}</span>'),
        (
            "Retina distance",
            f'<span id="sher-retina" style="color:{retina_color}">'
            f"{_fmt(st.retina_dist_mm, 2, 'mm')}</span>{retina_note}",
        ),
        (
            "Real time",
            f'<span id="sher-realtime" style="color:{rt_color}">'
            f"×{lp.realtime_factor:.3f}</span> · lag {lp.lag_ms:.1f} ms"
            + (" · RT" if lp.rt_sched else ""),
        ),
        (
            "Loop rate",
            f'<span id="sher-loop-rate" style="color:{rt_color}">{_fmt(lp.rate_hz, 0, "Hz")}'
            f"</span>"
            + (f" of {nominal:.0f}" if slow and math.isfinite(nominal) else "")
            + f" · {lp.deadline_misses} missed, {lp.miss_pct:.1f} % in the last second",
        ),
        ("Tick p50 / p99", f"{lp.tick_ms_p50:.2f} / {lp.tick_ms_p99:.2f} ms"),
        ("IK p50 / p99", f"{lp.ik_ms_p50:.2f} / {lp.ik_ms_p99:.2f} ms"),
        ("Bridge", bridge),
        ("Input", input_html(inp)),
        ("Round trip", _fmt(inp.rtt_ms, 1, "ms")),
        (
            "Notes",
            '<span id="sher-notes">'
            + ("<br>".join(html.escape(f"{n.name}: {n.message}") for n in notes) or "—")
            + "</span>",
        ),
        (
            "Trajectory",
            f"{html.escape(traj.name)} · {traj.phase} {traj.progress:.0%}" if traj.name else "—",
        ),
        ("Recording", recording_html(st.recording, st.recording_error, stale)),
    ]
    body = "".join(
        f'<tr><td style="color:#666;padding-right:8px;vertical-align:top">{k}</td><td>{v}</td></tr>'
        for k, v in rows
    )
    grey = "color:#888;" if stale else ""
    return (
        f'<table id="sher-status" style="font-size:0.8em;font-family:sans-serif;{grey}">'
        f"{body}</table>"
    )


def eye_html(snap: UiView, stale: bool = False) -> str:
    """The globe's pose, what the loop believes of it, and the RCM policy."""
    e = snap.state.eye
    off = math.sqrt(sum(x * x for x in e.rcm_offset_mm))
    grey = ' style="color:#999"' if stale else ""
    return (
        f'<div id="sher-eye" data-policy="{e.rcm_policy}" data-motion="{e.motion}"{grey} '
        'style="font-family:sans-serif;font-size:0.85em">'
        f"Eye turned <b>{e.angle_deg:.2f}°</b> (believed {e.est_angle_deg:.2f}°) · "
        f"motion <b>{e.motion}</b><br>RCM policy <b>{e.rcm_policy}</b> · "
        f"RCM offset {off:.3f} mm · true sclera {snap.state.forces.true_sclera_mN:.1f} mN</div>"
    )


def task_html(snap: UiView, stale: bool = False) -> str:
    """The vessel task's live score (ground truth, in the true eye frame)."""
    t = snap.state.task
    if t is None:
        return (
            '<div id="sher-task" data-active="0" style="font-family:sans-serif;'
            'font-size:0.85em;color:#777">Vessel task not started</div>'
        )
    now = "—" if t.lateral_mm is None else f"{t.lateral_mm * 1e3:.0f} µm"
    height = "—" if t.height_mm is None else f"{t.height_mm:.2f} mm"
    state = "scoring" if t.active else "stopped"
    grey = ";color:#999" if stale else ""
    return (
        f'<div id="sher-task" data-active="{int(t.active)}" data-lateral-mean='
        f'"{t.lateral_mean_mm:.6f}" style="font-family:sans-serif;font-size:0.85em{grey}">'
        f"<b>{state}</b> · fixture {'on' if t.fixture else 'off'} · {t.elapsed_s:.1f} s<br>"
        f"lateral now {now} · mean {t.lateral_mean_mm * 1e3:.1f} µm · max "
        f"{t.lateral_max_mm * 1e3:.1f} µm<br>height {height} (mean {t.height_mean_mm:.2f})"
        f" · progress {t.progress:.0%}<br>peak tip {t.peak_tip_force_mN:.2f} mN · peak "
        f"sclera {t.peak_sclera_force_mN:.1f} mN · alarms {t.alarms}</div>"
    )


class Readouts:
    """Shared readout handles in the current GUI container; ``update`` refreshes them.

    ``on_estop(event)`` is called when any browser clicks the E-STOP button, which sits
    right under the banner so that it is in view whenever the banner is.
    """

    def __init__(
        self,
        gui: viser.GuiApi,
        loop: ServerLink,
        *,
        plot_window_s: float,
        rate_hz: float,
        on_estop: Callable[[viser.GuiEvent], None],
    ):
        self._loop = loop
        self._lower = np.asarray(loop.config.robot.lower())
        self._upper = np.asarray(loop.config.robot.upper())
        snap = loop.snapshot
        cfg = loop.config.safety
        self.banner = gui.add_html(banner_html(snap, loop))
        self.estop = gui.add_button(
            "E-STOP  (Esc)", color="red", icon=viser.Icon.HAND_STOP, hint="Stops all motion"
        )
        self.estop.on_click(on_estop)
        self.forces = gui.add_html(forces_html(snap, loop))
        self.goal = gui.add_html(goal_html(snap, loop))
        # What matters fits one 1280×720 screen: the eye and RCM policy and the task's
        # score come before the plots; the rest is in folds below them.
        self.eye = gui.add_html(eye_html(snap))
        self.task = gui.add_html(task_html(snap), visible=snap.state.task is not None)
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
        plots = (self.tip_plot, self.sclera_plot)  # Pause, and a chart of a chosen channel.
        self.channels = ChannelPlot(
            gui, loop, window_s=plot_window_s, sample_hz=min(rate_hz, PLOT_SAMPLE_HZ), also=plots
        )
        self._events = EventLog()
        with gui.add_folder("Alarms and events"):
            self.alarm_list = gui.add_html(alarm_list_html(snap, loop, self._events))
        with gui.add_folder("Status"):
            self.status = gui.add_html(status_html(snap, self._loop))
        with gui.add_folder("Joints"):
            self.joints = gui.add_html(joints_html(snap.q, self._lower, self._upper))

    def sample(self, snap: UiView) -> None:
        """Record this snapshot's forces for the plots (every UI frame)."""
        self.tip_plot.push(snap.t, snap.tip_force_mN)
        self.sclera_plot.push(snap.t, snap.sclera_force_mN)
        self.channels.push(snap)

    def update(self, snap: UiView, stale_s: float | None = None) -> None:
        """Refresh text and plots (a few times per second is enough to read); with
        ``stale_s`` (seconds since the last state), the grey DISCONNECTED look."""
        stale = stale_s is not None
        self.banner.content = banner_html(snap, self._loop, stale_s)
        self.forces.content = forces_html(snap, self._loop, stale)
        self.goal.content = goal_html(snap, self._loop, stale)
        self.joints.content = joints_html(snap.q, self._lower, self._upper, stale)
        self.status.content = status_html(snap, self._loop, stale)
        self._events.update(snap)
        self.alarm_list.content = alarm_list_html(snap, self._loop, self._events, stale)
        self.eye.content = eye_html(snap, stale)
        self.task.content = task_html(snap, stale)
        self.task.visible = snap.state.task is not None
        if not stale:
            self.tip_plot.refresh(snap.t)
            self.sclera_plot.refresh(snap.t)
            self.channels.refresh(snap.t)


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
        self._last_t = snap.t
        self._minor: dict[int, _MinorNotice] = {}
        self.notified = 0
        """Transitions notified so far (each once, by its sequence number)."""

    def _new_events(self, events: tuple[UiEvent, ...]) -> Iterable[UiEvent]:
        new = [e for e in events if e.seq > self._last_seq]
        if events:
            self._last_seq = max(self._last_seq, events[-1].seq)
        return new

    def update(self, snap: UiView) -> None:
        if snap.t < self._last_t:
            # A new server run: its events count from 1 again. Like at start-up, what it
            # logged before this message is history; what comes after is notified.
            events = snap.safety.events
            self._last_seq = events[-1].seq if events else 0
        self._last_t = snap.t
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
