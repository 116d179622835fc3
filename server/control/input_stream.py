"""The Omni stream's entry into the server: one locked stream, validated on arrival.

The bus calls ``offer`` for every payload, so every bad payload is counted; the control
loop calls ``take`` once per tick and sees only the newest accepted sample (never an older
one after a newer one: the validator refuses non-increasing seq).

**One input stream at a time.** A v3 bridge draws a random session id and puts it in its
liveliness token (``<prefix>/omni/alive/<session>``) and in every pose. The input locks onto
one stream: the first bridge token, or the first schema-valid pose, seen while no stream is
locked. Session-less poses (v1, v2) and the plain ``omni/alive`` token form one anonymous
stream (``ANONYMOUS``), which locks the same way but can never drive while a v3 session is
locked. Every sample of another stream, and every payload whose session cannot be read while
a v3 session is locked, is *foreign*: counted in ``foreign``, never validated against the
locked stream's sequence, never engaging, never counted toward the input alarm (so it cannot
halt the robot); it raises the ``foreign_stream`` warning for ``foreign_warn_s``.

The lock is released when the locked bridge's token is deleted (the bridge exited, or its
lease ran out); the next stream to appear then locks. A lock whose stream has no token and
has been silent for ``STALE_LOCK_S`` is stale: a stream with its own token takes it (a bridge
frozen past its lease may resume without its token, and its exit then deletes nothing).
Switching while the locked bridge is still there is the operator's explicit
``input/switch`` command (``switch``).

The round-trip watch lives here too: the bus reports each force it sends
(``on_force_sent``), every accepted v2/v3 pose carries the newest force seq the bridge had,
and ``rtt_s`` gives the round trip the watchdog checks.
"""

from __future__ import annotations

import threading

from server.protocol import PayloadError, decode_pose, pose_session
from server.teleop.teleop_config import ValidationConfig
from server.teleop.validation import DeviceSample, PoseValidator, RejectedSample
from server.teleop.watchdog import RttWatch

ANONYMOUS = ""
"""The stream of session-less (v1, v2) poses and of the plain ``omni/alive`` token."""

STALE_LOCK_S = 0.5
"""A lock whose stream has no token and has sent no pose for this long is stale: another
stream with a token of its own may take it. (A bridge frozen past its lease loses its token;
on resume it may come back without one, and its exit then deletes nothing.)"""


def _show(session: str | None) -> str:
    if session is None:
        return "none"
    return "session-less" if session == ANONYMOUS else session


class TeleopInput:
    def __init__(self, config: ValidationConfig):
        self._lock = threading.Lock()
        self._config = config
        self._validator = PoseValidator(config)
        self._latest: tuple[DeviceSample, float] | None = None
        self._taken = 0
        self.accepted = 0
        self.alive: bool | None = None
        """The locked stream's token: True present, False gone, None never seen."""
        self.last_reject: str | None = None
        self.rtt = RttWatch()
        self.session: str | None = None
        """The locked stream (a session id, ``ANONYMOUS``), None when none is locked."""
        self.foreign = 0
        """Payloads not of the locked stream, since start."""
        self.missed = 0
        """Poses of the locked stream never accepted, since start: the ``seq`` gaps between
        consecutive accepted poses (not across a restart of the stream). Each is a pose shed
        by the bus (``shed``) or by Zenoh's ring during a long stall, lost on the way, a
        device tick the bridge skipped (its ``skipped_ticks``), or a refused pose (counted
        under its reason too)."""
        self.shed = 0
        """Poses the bus drained but did not validate (older than the newest of a tick's
        share, ``server/app/bus.py``), of any stream, since start."""
        self.switches = 0
        """Times the lock changed (a new stream locked, or the lock released)."""
        self._tokens: set[str] = set()
        self._scripted: set[str] = set()
        """Sessions whose bridge declared a scripted-device token."""
        self._foreign_last: tuple[str | None, float] | None = None
        self._own_last_s: float | None = None
        """When the locked stream last sent an accepted pose (or was first found silent)."""

    # --- the stream ------------------------------------------------------------------
    def offer(self, payload: bytes | str, t_s: float) -> bool:
        """Validate one payload received at ``t_s``; True if accepted."""
        with self._lock:
            claimed = pose_session(payload)
            stream = ANONYMOUS if claimed is None else claimed
            if self.session is None:
                try:
                    decode_pose(payload)
                except PayloadError:
                    self._note_foreign(claimed, t_s)
                    return False
                self._lock_onto(stream, alive=True if stream in self._tokens else None)
            elif stream != self.session:
                if not self._stale(stream, t_s):
                    self._note_foreign(claimed, t_s)
                    return False
                self._lock_onto(stream, alive=True)
            try:
                sample = self._validator.accept(payload, t_s)
            except RejectedSample as e:
                self.last_reject = f"{e.reason}: {e}"
                return False
            self._latest = (sample, t_s)
            self._own_last_s = t_s
            self.accepted += 1
            self.missed += self._validator.last_gap
            self.rtt.on_echo(sample.v, sample.force_seq, t_s)
            return True

    def note_shed(self, n: int) -> None:
        """The bus shed ``n`` poses unread (of the locked stream they show as ``missed``
        too, by their ``seq`` gaps)."""
        with self._lock:
            self.shed += n

    def _stale(self, stream: str, t_s: float) -> bool:
        """The lock is stale and ``stream`` (with a token of its own) may take it."""
        if self.session in self._tokens or stream not in self._tokens:
            return False
        if self._own_last_s is None:
            self._own_last_s = t_s  # Silent since the lock: count from now.
        return t_s - self._own_last_s > STALE_LOCK_S

    def _note_foreign(self, claimed: str | None, t_s: float) -> None:
        self.foreign += 1
        self._foreign_last = (claimed, t_s)

    def _lock_onto(self, stream: str | None, *, alive: bool | None) -> None:
        """Lock onto ``stream`` (None: release), a fresh validator and echo watch; the loop
        sees ``switches`` change and disengages (a new stream needs its own clutch click)."""
        self.switches += 1
        self.session = stream
        self.alive = alive
        self._validator.reset()
        self.rtt.reset()
        self._latest = None
        self._own_last_s = None
        self._taken = self.accepted

    # --- liveliness --------------------------------------------------------------------
    def set_alive(self, alive: bool, session: str = ANONYMOUS) -> None:
        """The token of ``session``'s bridge appeared (True) or went away (False)."""
        with self._lock:
            if alive:
                self._tokens.add(session)
            else:
                self._tokens.discard(session)
            if self.session is None and alive:
                self._lock_onto(session, alive=True)
            elif session == self.session:
                if alive:
                    self.alive = True
                    self._validator.reset()
                    self.rtt.reset()
                else:
                    # The locked bridge is gone: the next stream to appear may lock. alive
                    # stays False until then, so the watchdog disengages.
                    self._lock_onto(None, alive=False)

    def set_scripted(self, alive: bool, session: str) -> None:
        """The scripted-device token of ``session``'s bridge appeared or went away."""
        with self._lock:
            if alive:
                self._scripted.add(session)
            else:
                self._scripted.discard(session)

    @property
    def scripted(self) -> bool:
        """The locked stream's bridge has a scripted device (it clicks when asked)."""
        with self._lock:
            return self.session is not None and self.session in self._scripted

    # --- the operator's switch ---------------------------------------------------------
    def switch(self, session: str | None) -> str | None:
        """Lock onto ``session`` (a session id, ``ANONYMOUS``), or release the lock (None)
        so the next stream to appear locks. Returns an error message, or None when done."""
        with self._lock:
            if session is not None and session not in self._tokens:
                last = self._foreign_last
                if last is None or (ANONYMOUS if last[0] is None else last[0]) != session:
                    return f"no input stream {_show(session)} seen (no token, no recent pose)"
            self._lock_onto(session, alive=None if session is None else session in self._tokens)
            return None

    def foreign_warning(self, t_s: float) -> str | None:
        """The ``foreign_stream`` warning's message at ``t_s``, None when there is none."""
        with self._lock:
            parts = []
            last = self._foreign_last
            if last is not None and t_s - last[1] <= self._config.foreign_warn_s:
                parts.append(f"poses of {_show(last[0])}")
            others = sorted(self._tokens - {self.session}) if self.session is not None else []
            if others:
                parts.append(f"bridge token(s) of {', '.join(map(_show, others))}")
            if not parts:
                return None
            return (
                f"foreign input stream ignored ({' and '.join(parts)}; {self.foreign} "
                f"samples so far); locked: {_show(self.session)}; switch with input/switch"
            )

    # --- the round trip ------------------------------------------------------------------
    def on_force_sent(self, seq: int, t_s: float) -> None:
        """The bus published force ``seq`` at ``t_s`` (the clock ``offer`` is given)."""
        with self._lock:
            self.rtt.on_force_sent(seq, t_s)

    def rtt_s(self, t_s: float) -> float | None:
        """Force -> pose round trip at ``t_s`` (None: a v1 bridge, or no force sent)."""
        with self._lock:
            return self.rtt.rtt_s(t_s)

    # --- the loop's side -----------------------------------------------------------------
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

    def rejected_by_reason(self) -> dict[str, int]:
        with self._lock:
            counts = {str(k): v for k, v in self._validator.rejections.counts.items()}
            if self.foreign:
                counts["foreign_stream"] = self.foreign
            return counts

    def input_alarm(self, t_s: float) -> bool:
        with self._lock:
            return self._validator.input_alarm(t_s)
