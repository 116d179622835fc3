"""Input watchdog on the 1 kHz device stream.

With ``age`` the time since the last accepted sample (server clock):

* ``age <= hold_after_s`` (20 ms): ``OK``, the stream drives the goal;
* ``hold_after_s < age <= disengage_after_s`` (250 ms): ``HOLD``, the goal
  holds (call ``TeleopMapper.hold()``);
* ``age > disengage_after_s``, or the bridge's liveliness token went away:
  ``LOST``, teleoperation disengages (``TeleopMapper.disengage(reason)``);
  re-engaging needs a fresh clutch press and release.

Before the first sample the state is ``NO_INPUT``. Time is passed in, so the
same code runs in real time and in simulated time. ``on_liveliness`` may be
called from a Zenoh callback thread: it only stores a flag.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

from .config import WatchdogConfig


class InputState(Enum):
    """Health of the device stream."""

    NO_INPUT = "no_input"
    OK = "ok"
    HOLD = "hold"
    LOST = "lost"


@dataclass(frozen=True)
class WatchdogStatus:
    """Result of one watchdog check.

    Attributes:
        state: Stream health.
        input_age_s: Time since the last accepted sample (None before the first).
        reason: Why the state is not OK (None when OK).
        changed: The state differs from the previous check.
    """

    state: InputState
    input_age_s: float | None
    reason: str | None
    changed: bool


class InputWatchdog:
    """Tracks the age of the device stream and the bridge's liveliness.

    Args:
        config: Hold and disengage thresholds.
    """

    def __init__(self, config: WatchdogConfig | None = None) -> None:
        self.config = config or WatchdogConfig()
        self._last_sample_s: float | None = None
        self._alive: bool | None = None
        self._state = InputState.NO_INPUT

    def on_sample(self, t_s: float) -> None:
        """An accepted sample arrived at ``t_s``."""
        self._last_sample_s = t_s

    def on_liveliness(self, alive: bool) -> None:
        """The bridge's liveliness token appeared (True) or went away (False)."""
        self._alive = alive

    def input_age_s(self, t_s: float) -> float | None:
        """Seconds since the last accepted sample, None before the first."""
        return None if self._last_sample_s is None else t_s - self._last_sample_s

    @property
    def state(self) -> InputState:
        """State found by the last ``check``."""
        return self._state

    def check(self, t_s: float) -> WatchdogStatus:
        """Evaluate the stream at ``t_s``; call once per control tick."""
        age = self.input_age_s(t_s)
        cfg = self.config
        if self._alive is False:
            state, reason = InputState.LOST, "bridge liveliness token lost"
        elif age is None:
            state, reason = InputState.NO_INPUT, "no device input yet"
        elif age > cfg.disengage_after_s:
            state, reason = InputState.LOST, f"no device input for {age * 1e3:.0f} ms"
        elif age > cfg.hold_after_s:
            state, reason = InputState.HOLD, f"device input {age * 1e3:.0f} ms old"
        else:
            state, reason = InputState.OK, None
        changed = state is not self._state
        self._state = state
        return WatchdogStatus(state, age, reason, changed)
