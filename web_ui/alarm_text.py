"""Alarms and warnings as sentences an operator can act on, and the list the banner points to.

The monitor's messages are for logs ("sclera_force 143 mN ≥ alarm 120"); the page says the
same in words, with the figure, the threshold and what to do: "Sclera force 143 mN is over
the 120 mN alarm. The eye is moving: switch the RCM policy to adaptive, or retract along
the shaft; then Acknowledge." An alarm that is both active and latched is one line.
"""

from __future__ import annotations

import html
import math
from collections import deque

from server.protocol.state import Alarm
from web_ui.link import ServerLink, UiEvent, UiView

LABELS = {
    "tip_force": "Tip force",
    "sclera_force": "Sclera force",
    "rcm_error": "RCM error (the shaft off the sclerotomy)",
    "eye_margin": "Distance to the retina",
    "joint_limit": "Joint near its limit",
    "estimator_fault": "Force estimate not trustworthy",
    "input_fault": "Omni input refused",
    "input_lost": "Omni lost",
    "foreign_stream": "Another input stream",
    "ik_guard": "IK guard",
    "low_observability": "Tip force partly unobservable",
}
"""Each condition's name in words (the monitor's names are keys: ``server/safety``)."""
EVENTS_SHOWN = 50
NOTE_FLAGS = {
    "low_observability": "low_observability_level",
    "ik_guard": "ik_guard_level",
    "input_fault": "input_fault_level",
    "estimator_fault": "estimator_fault_level",
    "foreign_stream": "foreign_stream_level",
    "input_lost": "input_lost_level",
}
"""Flag conditions and the SafetyConfig field that sets their level ("note" keeps them out
of the banner)."""


def is_note(name: str, loop: ServerLink) -> bool:
    """A condition the safety config reports at "note" level (status list, not banner)."""
    field = NOTE_FLAGS.get(name)
    return field is not None and getattr(loop.config.safety, field, "warn") == "note"


def _figure(name: str, snap: UiView) -> tuple[float, str] | None:
    """The condition's live value and unit, where the state carries it."""
    st = snap.state
    figures = {
        "tip_force": (snap.tip_force_mN, "mN"),
        "sclera_force": (snap.sclera_force_mN, "mN"),
        "rcm_error": (st.rcm_err_mm, "mm"),
        "eye_margin": (st.retina_dist_mm, "mm"),
    }
    return figures.get(name)


def _advice(name: str, level: str, snap: UiView) -> str:
    if level != "alarm":
        return ""
    st = snap.state
    moving = st.eye.motion != "still"
    if name == "sclera_force" and moving and st.eye.rcm_policy == "registered":
        return (
            " The eye is moving: switch the RCM policy to adaptive, or retract along the "
            "shaft; then Acknowledge."
        )
    if name in ("sclera_force", "rcm_error") and moving:
        return " The eye moved: retract along the shaft, then Acknowledge."
    if name == "tip_force":
        return " Move away from the tissue or retract, then Acknowledge."
    return " Only retraction is allowed until you Acknowledge."


def sentence(name: str, level: str, message: str, snap: UiView, loop: ServerLink) -> str:
    """One condition in words: what, the figure against its threshold, and what to do."""
    label = LABELS.get(name, name.replace("_", " ").capitalize())
    band = getattr(loop.config.safety, f"{name}_mN", None) or getattr(
        loop.config.safety, f"{name}_mm", None
    )
    figure = _figure(name, snap)
    if band is not None and figure is not None and math.isfinite(figure[0]):
        value, unit = figure
        level_word = "alarm" if level == "alarm" else "warning"
        threshold = band.alarm if level == "alarm" else band.warn
        side = "over" if band.trip == "above" else "under"
        text = f"{label} {value:.3g} {unit} is {side} the {threshold:g} {unit} {level_word}."
    else:
        # Flags and the joint limit: the monitor's message says which and why.
        detail = message.split(": ", 1)[1] if message.startswith(f"{name}: ") else message
        # A message that already starts with the label ("Omni lost: ...") is the sentence.
        text = f"{detail}." if detail.startswith(label) else f"{label}: {detail}."
    return text + _advice(name, level, snap)


def active_lines(snap: UiView, loop: ServerLink, *, notes: bool = False) -> list[str]:
    """Active alarms, then warnings, then latched alarms whose condition is gone; each
    condition once (an alarm both active and latched is marked latched)."""
    s = snap.safety
    latched = {a.name for a in s.latched}
    lines = [
        sentence(a.name, "alarm", a.message, snap, loop)
        + (" (latched)" if a.name in latched else "")
        for a in s.alarms
    ]
    shown = {a.name for a in s.alarms}
    for w in s.warnings:
        if w.name in shown or (is_note(w.name, loop) and not notes):
            continue
        shown.add(w.name)
        lines.append(sentence(w.name, "warn", w.message, snap, loop))
    for a in s.latched:
        if a.name not in shown:
            shown.add(a.name)
            lines.append(f"Latched until Acknowledge: {_latched(a)}")
    return lines


def _latched(a: Alarm) -> str:
    label = LABELS.get(a.name, a.name)
    return f"{label} ({a.message})"


class EventLog:
    """The last ``EVENTS_SHOWN`` safety events, each once by its ``seq`` (a state message
    carries only the newest few); a new server run (its time going back) starts it anew."""

    def __init__(self) -> None:
        self.events: deque[UiEvent] = deque(maxlen=EVENTS_SHOWN)
        self._last_seq = 0
        self._last_t = -math.inf

    def update(self, snap: UiView) -> None:
        if snap.t < self._last_t:
            self.events.clear()
            self._last_seq = 0
        self._last_t = snap.t
        for e in snap.safety.events:
            if e.seq > self._last_seq:
                self.events.append(e)
                self._last_seq = e.seq


def alarm_list_html(snap: UiView, loop: ServerLink, events: EventLog, stale: bool = False) -> str:
    """The active conditions and the newest events, newest first: time, change, cause."""
    active = active_lines(snap, loop, notes=True)
    items = "".join(f"<li>{html.escape(x)}</li>" for x in active) or "<li>none</li>"
    shown = list(events.events)[::-1]
    rows = "".join(
        f'<tr><td style="color:#666;padding-right:6px">{e.t:.2f} s</td>'
        f"<td>{e.from_state.name} → {e.to_state.name}</td>"
        f'<td style="padding-left:6px">{html.escape(e.cause)}</td></tr>'
        for e in shown
    )
    grey = "color:#888;" if stale else ""
    return (
        f'<div id="sher-alarms" style="font-family:sans-serif;font-size:0.78em;{grey}">'
        f'<b>Active</b><ul id="sher-alarms-active" style="margin:2px 0 4px 0;padding-left:16px">'
        f"{items}</ul><b>Events</b> (newest first)"
        f'<table id="sher-events" style="border-collapse:collapse">{rows}</table></div>'
    )
