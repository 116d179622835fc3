"""Automatic clutch clicks for the simulated and replayed devices (``--auto-clutch``).

Teleoperation engages only after a clutch press and release of the locked stream. A person
at a real Omni clicks when the page says so; a scripted device clicked once, at 0.5 s, and a
bridge started before omni mode was chosen had clicked too early and never engaged. So the
bridge watches the server's state (``<prefix>/state``, 100 Hz), and while
``input.clutch_wanted`` holds for its own session it clicks: the clutch down for
``CLICK_S``, then up, at most once every ``CLICK_S + CLICK_AGAIN_S``. Without
``--auto-clutch`` a sim or replay bridge clicks only while the operator's request stands
too (``input.engage_requested``: the page's Engage button, ``input/engage``).

Nothing here weakens the forged-clutch protection: the click is in this bridge's own pose
stream, which engages only if it is the locked one; a forged state can make a simulated
device click, never make another stream drive.
"""

from __future__ import annotations

import logging

import msgspec

from .devices.base import DeviceReading

log = logging.getLogger("haptics_bridge")

CLICK_S = 0.15
"""How long an automatic click holds the clutch down (the server engages on its release)."""
MAX_STATE_BYTES = 65536
"""A state message is about 2 KB; a larger payload is refused unread (a flood of big ones
must not cost the device loop's process its time decoding)."""
CLICK_AGAIN_S = 1.0
"""After a click, the next is this much later at the earliest (the server's state takes a
few of its 10 ms periods to show the engagement)."""


class _Input(msgspec.Struct):
    session: str | None = None
    clutch_wanted: bool = False
    engage_requested: bool = False


class _StateView(msgspec.Struct):
    """The two fields of ``sher/state`` that matter here (msgspec skips the rest)."""

    input: _Input


class AutoClutch:
    """Clicks the clutch while the server waits for one from ``session``.

    Args:
        session: This bridge's session id (the server's ``input.session`` when locked).
        always: Click whenever the server waits (``--auto-clutch``); otherwise only while
            the operator's request stands too (``input.engage_requested``, the page's
            Engage button).
    """

    def __init__(self, session: str, *, always: bool = True) -> None:
        self.session = session
        self.always = always
        self.clicks = 0
        """Clicks made so far."""
        self.states_refused = 0
        """State payloads that did not decode (counted, never raised)."""
        self._wanted = False
        self._down_until = -1.0
        self._next_click_s = 0.0

    def on_state(self, payload: bytes) -> None:
        """A state message (Zenoh's thread): note whether the server waits for this stream."""
        if len(payload) > MAX_STATE_BYTES:
            self.states_refused += 1
            return
        try:
            view = msgspec.json.decode(payload, type=_StateView)
        except (msgspec.DecodeError, msgspec.ValidationError):
            self.states_refused += 1
            return
        asked = self.always or view.input.engage_requested
        self._wanted = asked and view.input.clutch_wanted and view.input.session == self.session

    def apply(self, reading: DeviceReading, now_s: float) -> DeviceReading:
        """``reading`` with the clutch held while a click is under way (device loop)."""
        if now_s < self._down_until:
            return reading._replace(buttons=reading.buttons._replace(clutch=True))
        if not self._wanted or now_s < self._next_click_s:
            return reading
        self._wanted = False  # The next state says whether it still waits.
        self._down_until = now_s + CLICK_S
        self._next_click_s = now_s + CLICK_S + CLICK_AGAIN_S
        self.clicks += 1
        log.info("the server waits for a clutch click: clicking (%d so far)", self.clicks)
        return reading._replace(buttons=reading.buttons._replace(clutch=True))
