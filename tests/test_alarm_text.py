"""The page's alarm texts: sentences with the figure, the threshold and what to do, each
condition once, and the event list the banner points to (from a real loop's wire state)."""

from __future__ import annotations

import time
from types import SimpleNamespace
from typing import Any

from server.config import ServerConfig, merge
from server.loop import ControlLoop, to_state
from server.protocol import decode_state, encode_state
from web_ui import readouts
from web_ui.alarm_text import EventLog, active_lines, alarm_list_html
from web_ui.link import _Kinematics, view_of


def page_view(loop: ControlLoop) -> Any:
    return view_of(
        decode_state(encode_state(to_state(loop.snapshot))),
        _Kinematics(loop.sim.model),
        time.monotonic(),
        loop.eye.center_eye,
    )


def test_a_latched_alarm_is_one_sentence_with_its_figure_and_what_to_do() -> None:
    # The retina "alarm" raised to 20 mm: the tip at home (about 10 mm away) is in it.
    band = {"warn": 30.0, "alarm": 20.0, "hysteresis": 1.0}
    loop = ControlLoop(merge(ServerConfig(), {"safety": {"eye_margin_mm": band}}))
    loop.step(loop.config.loop.snapshot_every * 2)
    view = page_view(loop)
    link: Any = SimpleNamespace(config=loop.config)
    assert [a.name for a in view.safety.alarms] == ["eye_margin"]
    assert [a.name for a in view.safety.latched] == ["eye_margin"]
    lines = active_lines(view, link)
    assert len(lines) == 1, lines  # Active, warned and latched: one line.
    retina = view.state.retina_dist_mm
    assert lines[0] == (
        f"Distance to the retina {retina:.3g} mm is under the 20 mm alarm. Only retraction is "
        "allowed until you Acknowledge. (latched)"
    )
    banner = readouts.banner_html(view, link)
    assert "Distance to the retina" in banner and "eye_margin" not in banner
    log = EventLog()
    log.update(view)
    listed = alarm_list_html(view, link, log)
    assert listed.count("Distance to the retina") == 1
    assert "NORMAL → HALT" in listed


def test_the_event_list_keeps_each_event_once_past_what_a_state_carries() -> None:
    loop = ControlLoop(ServerConfig())
    log = EventLog()
    for i in range(30):  # 60 transitions: more than one state message carries.
        loop.commands.estop(f"press {i}")
        loop.step(loop.config.loop.snapshot_every)
        log.update(page_view(loop))
        loop.commands.reset()
        loop.step(loop.config.loop.snapshot_every)
        log.update(page_view(loop))
    seqs = [e.seq for e in log.events]
    assert len(seqs) == 50 and seqs == sorted(set(seqs))
    assert seqs[-1] == loop.snapshot.safety.events[-1].seq


def test_a_flag_whose_message_names_it_is_not_named_twice() -> None:
    loop = ControlLoop(ServerConfig())
    loop.step(10)
    view = page_view(loop)
    link: Any = SimpleNamespace(config=loop.config)
    from web_ui.alarm_text import sentence

    lost = "Omni lost: bridge liveliness token lost; teleoperation disengaged, the tool holds"
    assert sentence("input_lost", "warn", lost, view, link) == lost + "."
    guard = sentence("ik_guard", "warn", "step clamped", view, link)
    assert guard == "IK guard: step clamped."
