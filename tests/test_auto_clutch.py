"""The bridge's automatic clutch: clicks only for its own session while the server waits."""

from __future__ import annotations

import json

import numpy as np

from haptics_bridge.auto_clutch import CLICK_AGAIN_S, CLICK_S, AutoClutch
from haptics_bridge.devices.base import Buttons, DeviceReading

READING = DeviceReading(np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), Buttons())


def state(session: str | None, wanted: bool) -> bytes:
    return json.dumps({"t": 1.0, "input": {"session": session, "clutch_wanted": wanted}}).encode()


def clutch(auto: AutoClutch, t: float) -> bool:
    return auto.apply(READING, t).buttons.clutch


def test_a_click_while_the_server_waits_for_this_session_then_a_pause() -> None:
    auto = AutoClutch("a1")
    assert not clutch(auto, 0.0)
    auto.on_state(state("a1", True))
    assert clutch(auto, 1.0) and clutch(auto, 1.0 + CLICK_S / 2)
    assert not clutch(auto, 1.0 + CLICK_S)  # Released: the server engages on the release.
    auto.on_state(state("a1", True))  # Still waiting (the state lags): not again at once.
    assert not clutch(auto, 1.0 + CLICK_S + CLICK_AGAIN_S / 2)
    assert clutch(auto, 1.0 + CLICK_S + CLICK_AGAIN_S)
    assert auto.clicks == 2


def test_no_click_for_another_session_or_when_not_waiting() -> None:
    auto = AutoClutch("a1")
    for payload in (state("b2", True), state("a1", False), state(None, True)):
        auto.on_state(payload)
        assert not clutch(auto, 5.0)
    assert auto.clicks == 0


def test_a_bad_state_payload_is_counted_and_clicks_nothing() -> None:
    auto = AutoClutch("a1")
    auto.on_state(state("a1", True))
    for payload in (b"", b"{", b'{"input": 3}', b'{"input": {"clutch_wanted": "yes"}}', b"\xff"):
        auto.on_state(payload)
    auto.on_state(state("a1", False) + b" " * 70_000)  # Too big: refused unread.
    assert auto.states_refused == 6
    # The last good state still holds; a refused one changes nothing.
    assert clutch(auto, 1.0)
    held = auto.apply(READING._replace(buttons=Buttons(clutch=False, grip=True)), 1.0)
    assert held.buttons == Buttons(clutch=True, grip=True)  # Only the clutch is touched.


def test_without_auto_clutch_it_clicks_only_while_the_operator_asks() -> None:
    """A scripted bridge without --auto-clutch: the page's Engage (engage_requested)."""
    auto = AutoClutch("a1", always=False)
    auto.on_state(state("a1", True))
    assert not clutch(auto, 1.0) and auto.clicks == 0  # Waiting alone is not enough.
    asked = json.dumps(
        {"input": {"session": "a1", "clutch_wanted": True, "engage_requested": True}}
    ).encode()
    auto.on_state(asked)
    assert clutch(auto, 2.0) and auto.clicks == 1
    other = asked.replace(b'"a1"', b'"b2"')  # A request for another stream: nothing.
    auto.on_state(other)
    assert not clutch(auto, 2.0 + CLICK_S + CLICK_AGAIN_S) and auto.clicks == 1
