"""The Omni stream's entry into the server: validate on arrival, keep the newest sample.

The bus calls ``offer`` for every payload, so every bad payload is counted; the control
loop calls ``take`` once per tick and sees only the newest accepted sample (never an older
one after a newer one: the validator refuses non-increasing seq).

The round-trip watch lives here too: the bus reports each force it sends
(``on_force_sent``), every accepted v2 pose carries the newest force seq the bridge had, and
``rtt_s`` gives the round trip the watchdog checks.
"""

from __future__ import annotations

import threading

from server.teleop.config import ValidationConfig
from server.teleop.validation import DeviceSample, PoseValidator, RejectedSample
from server.teleop.watchdog import RttWatch


class TeleopInput:
    def __init__(self, config: ValidationConfig):
        self._lock = threading.Lock()
        self._validator = PoseValidator(config)
        self._latest: tuple[DeviceSample, float] | None = None
        self._taken = 0
        self.accepted = 0
        self.alive: bool | None = None
        self.last_reject: str | None = None
        self.rtt = RttWatch()

    def offer(self, payload: bytes | str, t_s: float) -> bool:
        """Validate one payload received at ``t_s``; True if accepted."""
        with self._lock:
            try:
                sample = self._validator.accept(payload, t_s)
            except RejectedSample as e:
                self.last_reject = f"{e.reason}: {e}"
                return False
            self._latest = (sample, t_s)
            self.accepted += 1
            self.rtt.on_echo(sample.v, sample.force_seq, t_s)
            return True

    def on_force_sent(self, seq: int, t_s: float) -> None:
        """The bus published force ``seq`` at ``t_s`` (the clock ``offer`` is given)."""
        with self._lock:
            self.rtt.on_force_sent(seq, t_s)

    def rtt_s(self, t_s: float) -> float | None:
        """Force -> pose round trip at ``t_s`` (None: a v1 bridge, or no force sent)."""
        with self._lock:
            return self.rtt.rtt_s(t_s)

    def set_alive(self, alive: bool) -> None:
        with self._lock:
            self.alive = alive
            if alive:
                self._validator.reset()
                self.rtt.reset()

    def take(self) -> tuple[DeviceSample, float] | None:
        """The newest accepted sample and its arrival time, if not taken before."""
        with self._lock:
            if self._latest is None or self._taken == self.accepted:
                return None
            self._taken = self.accepted
            return self._latest

    def newest(self) -> DeviceSample | None:
        """The newest accepted sample (taken or not), for latency measurements."""
        with self._lock:
            return None if self._latest is None else self._latest[0]

    def rejected(self) -> int:
        with self._lock:
            return self._validator.rejections.total

    def input_alarm(self, t_s: float) -> bool:
        with self._lock:
            return self._validator.input_alarm(t_s)
