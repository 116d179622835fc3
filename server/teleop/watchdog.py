"""Input watchdog on the 1 kHz device stream.

With ``age`` the time since the last accepted sample (server clock):

* ``age <= hold_after_s`` (20 ms): ``OK``, the stream drives the goal;
* ``hold_after_s < age <= disengage_after_s`` (250 ms): ``HOLD``, the goal
  holds (call ``TeleopMapper.hold()``);
* ``age > disengage_after_s``, or the bridge's liveliness token went away:
  ``LOST``, teleoperation disengages (``TeleopMapper.disengage(reason)``);
  re-engaging needs a fresh clutch press and release.

A round-trip watch (``RttWatch``) times force -> pose: the server notes when it sent each
force ``seq``, a v2 pose echoes the newest one the bridge received, and ``check`` is given
the round trip: above ``rtt_hold_s`` (50 ms) the state is ``HOLD``; above it for
``rtt_disengage_after_s`` (80 ms), or above ``rtt_disengage_s`` (250 ms) at all, ``LOST``.
So a link that stays slow (any round trip over 50 ms) disengages within 100 ms, while one
scheduling stall on a busy machine (a round trip of 100 ms once) only holds the goal. A
force not echoed yet counts as a round trip of at least its age, so a link that goes slow
or silent is seen while it happens, not when (or if) the late echo arrives.

Before the first sample the state is ``NO_INPUT``. Time is passed in, so the
same code runs in real time and in simulated time. ``on_liveliness`` may be
called from a Zenoh callback thread: it only stores a flag.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

from .teleop_config import WatchdogConfig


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
        rtt_s: The round trip the check was given (None: unknown).
    """

    state: InputState
    input_age_s: float | None
    reason: str | None
    changed: bool
    rtt_s: float | None = None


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
        self._rtt_high_since: float | None = None

    def on_sample(self, t_s: float) -> None:
        """An accepted sample arrived at ``t_s``."""
        self._last_sample_s = t_s

    def on_liveliness(self, alive: bool | None) -> None:
        """The bridge's liveliness token appeared (True), went away (False), or is not known
        for the stream now driving (None: a new stream locked without a token)."""
        self._alive = alive

    def input_age_s(self, t_s: float) -> float | None:
        """Seconds since the last accepted sample, None before the first."""
        return None if self._last_sample_s is None else t_s - self._last_sample_s

    @property
    def state(self) -> InputState:
        """State found by the last ``check``."""
        return self._state

    def check(self, t_s: float, rtt_s: float | None = None) -> WatchdogStatus:
        """Evaluate the stream at ``t_s``; call once per control tick.

        Args:
            t_s: Now (the clock of ``on_sample``).
            rtt_s: Force -> pose round trip now (``RttWatch.rtt_s``), None if unknown.
        """
        age = self.input_age_s(t_s)
        cfg = self.config
        if self._alive is False:
            state, reason = InputState.LOST, "bridge liveliness token lost"
        elif age is None:
            state, reason = InputState.NO_INPUT, "no device input yet"
        elif age > cfg.disengage_after_s:
            state, reason = InputState.LOST, f"no device input for {age * 1e3:.0f} ms"
        elif rtt_s is not None and rtt_s > cfg.rtt_disengage_s:
            state, reason = InputState.LOST, f"round trip {rtt_s * 1e3:.0f} ms"
        elif rtt_s is not None and (held := self._rtt_high_for(t_s, rtt_s)) > (
            cfg.rtt_disengage_after_s
        ):
            state = InputState.LOST
            reason = (
                f"round trip {rtt_s * 1e3:.0f} ms "
                f"(over {cfg.rtt_hold_s * 1e3:.0f} ms for {held * 1e3:.0f} ms)"
            )
        elif age > cfg.hold_after_s:
            state, reason = InputState.HOLD, f"device input {age * 1e3:.0f} ms old"
        elif rtt_s is not None and rtt_s > cfg.rtt_hold_s:
            state, reason = InputState.HOLD, f"round trip {rtt_s * 1e3:.0f} ms"
        else:
            state, reason = InputState.OK, None
        if rtt_s is None or rtt_s <= cfg.rtt_hold_s:
            self._rtt_high_since = None
        elif self._rtt_high_since is None:
            self._rtt_high_since = t_s
        changed = state is not self._state
        self._state = state
        return WatchdogStatus(state, age, reason, changed, rtt_s)

    def _rtt_high_for(self, t_s: float, rtt_s: float) -> float:
        """How long the round trip has been over ``rtt_hold_s`` (0 if it is not, or from
        this check on)."""
        if rtt_s <= self.config.rtt_hold_s or self._rtt_high_since is None:
            return 0.0
        return t_s - self._rtt_high_since


class RttWatch:
    """Force -> pose round trip, from the force ``seq`` a v2 pose echoes.

    ``on_force_sent(seq, t)`` for every force published (a ring of ``capacity`` send
    times); ``on_echo(force_seq, t)`` for every accepted pose. ``rtt_s(now)`` is the larger
    of the last measured round trip and the age of the oldest force sent after the newest
    echoed one (a lower bound of its round trip), or None when the stream does not echo
    (v1) or nothing was sent.

    Args:
        capacity: Send times kept (4096: about 4 s at 1 kHz).
    """

    def __init__(self, capacity: int = 4096) -> None:
        self._cap = capacity
        self._sent_seq = [-1] * capacity
        self._sent_t = [0.0] * capacity
        self._newest_sent: int | None = None
        self._echoed: int | None = None
        self._echoing = False
        self.last_rtt_s: float | None = None
        """The newest measured round trip (echo arrival - send time)."""
        self.max_rtt_s = 0.0

    def reset(self) -> None:
        """Forget the echo stream (a new bridge; a new force stream keeps its send times)."""
        self._echoed = None
        self._echoing = False
        self.last_rtt_s = None

    def on_force_sent(self, seq: int, t_s: float) -> None:
        newest = self._newest_sent
        if newest is not None and seq <= newest:
            # The force stream started again (a new bus): older echoes mean nothing now.
            self._sent_seq = [-1] * self._cap
            self._echoed = None
        i = seq % self._cap
        self._sent_seq[i] = seq
        self._sent_t[i] = t_s
        self._newest_sent = seq

    def _sent_at(self, seq: int) -> float | None:
        i = seq % self._cap
        return self._sent_t[i] if self._sent_seq[i] == seq else None

    def on_echo(self, version: int, force_seq: int | None, t_s: float) -> None:
        """An accepted pose of schema ``version`` echoing ``force_seq`` arrived at ``t_s``."""
        # A v2 stream echoes once its bridge has received a force; until then (None) the
        # stream watchdog alone covers it.
        self._echoing = version >= 2 and (self._echoing or force_seq is not None)
        if force_seq is None or self._newest_sent is None or force_seq > self._newest_sent:
            return  # Nothing received yet, or an echo of another server run's stream.
        if self._echoed is not None and force_seq <= self._echoed:
            return
        sent = self._sent_at(force_seq)
        if sent is None:
            return  # Older than the ring: rtt_s bounds it by the oldest send time kept.
        self._echoed = force_seq
        rtt = t_s - sent
        self.last_rtt_s = rtt
        self.max_rtt_s = max(self.max_rtt_s, rtt)

    def rtt_s(self, t_s: float) -> float | None:
        """Round trip now: None if the stream does not echo or no force was sent."""
        newest = self._newest_sent
        if not self._echoing or newest is None:
            return None
        first = newest - self._cap + 1
        start = max(0, first) if self._echoed is None else max(self._echoed + 1, first)
        if start > newest:
            return self.last_rtt_s or 0.0
        sent = self._sent_at(start)
        if sent is None:  # The echoed seq aged out of the ring: bound by the oldest kept.
            sent = self._sent_at(max(0, first))
        pending = 0.0 if sent is None else t_s - sent
        return max(pending, self.last_rtt_s or 0.0)
