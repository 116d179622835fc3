"""One locked input stream (``server.control.input_stream``): a second stream is counted, never
validated against the locked one, never engages and never halts."""

from __future__ import annotations

from typing import Any

import numpy as np

from server.control.input_stream import ANONYMOUS, TeleopInput
from server.loop import ControlLoop
from server.protocol import Keys, decode_pose, encode_pose, new_session, parse_command, pose_session
from server.teleop.teleop_config import ValidationConfig

A, B = "a1a1a1a1a1a1a1a1", "b2b2b2b2b2b2b2b2"


def pose(seq: int, session: str | None, *, clutch: bool = False, p: Any = (0.0, 0.0, 0.0)):
    return encode_pose(
        seq=seq, t_ns=seq, p_m=p, q_wxyz=(1, 0, 0, 0), clutch=clutch, grip=False, session=session
    )


def test_v3_round_trip_and_session_attribution() -> None:
    s = new_session()
    msg = decode_pose(pose(3, s))
    assert msg.v == 3 and msg.session == s
    assert decode_pose(pose(3, None)).v == 2 and pose_session(pose(3, None)) is None
    assert pose_session(pose(3, s)) == s
    for junk in (b"", b"\xff", b"[1]", b'{"session": 5}', b'{"session": "../x"}', b"x" * 5000):
        assert pose_session(junk) is None
    keys = Keys()
    assert keys.token_session(keys.bridge_token(s)) == s
    assert keys.token_session(keys.bridge_alive) == ANONYMOUS
    assert keys.token_session("sher/omni/alive/NOTHEX") is None
    assert keys.token_session("sher/other") is None


def test_first_token_locks_and_other_streams_are_foreign() -> None:
    ti = TeleopInput(ValidationConfig())
    ti.set_alive(True, A)
    assert ti.session == A and ti.alive is True
    assert ti.offer(pose(10, A), 0.0)
    # Another session, and a session-less pose, far ahead in seq: ignored, not validated.
    assert not ti.offer(pose(2**62, B, clutch=True), 0.001)
    assert not ti.offer(pose(11, None, clutch=True), 0.001)
    assert ti.offer(pose(11, A), 0.002)  # The locked stream goes on as if nothing happened.
    assert ti.foreign == 2 and ti.rejected() == 0 and not ti.input_alarm(0.002)
    warning = ti.foreign_warning(0.5)
    assert warning is not None and "foreign input stream" in warning and A in warning
    assert ti.foreign_warning(2.0) is None  # foreign_warn_s after the last foreign sample


def test_one_forged_seq_in_the_locked_session_is_one_refusal() -> None:
    """Even with the session copied, seq = 2^62 is refused (seq_gap), not the real stream."""
    ti = TeleopInput(ValidationConfig())
    ti.set_alive(True, A)
    for k in range(5):
        assert ti.offer(pose(k, A), k * 1e-3)
    assert not ti.offer(pose(2**62, A), 0.0051)
    for k in range(5, 100):
        assert ti.offer(pose(k, A), k * 1e-3)
    assert ti.rejected_by_reason() == {"seq_gap": 1} and not ti.input_alarm(0.1)


def test_lock_is_released_when_the_locked_token_goes() -> None:
    ti = TeleopInput(ValidationConfig())
    ti.set_alive(True, A)
    ti.set_alive(True, B)  # A second bridge: foreign while A holds the lock.
    assert ti.session == A and "bridge token(s) of " + B in (ti.foreign_warning(0.0) or "")
    switches = ti.switches
    ti.set_alive(False, A)
    assert ti.session is None and ti.alive is False and ti.switches > switches
    assert ti.offer(pose(0, B), 0.0) and ti.session == B and ti.alive is True


def test_session_less_stream_locks_only_when_nothing_is_locked() -> None:
    ti = TeleopInput(ValidationConfig())
    assert ti.offer(pose(0, None), 0.0) and ti.session == ANONYMOUS and ti.alive is None
    assert not ti.offer(pose(1, A), 0.001) and ti.foreign == 1
    assert ti.offer(pose(1, None), 0.001)


def test_operator_switch() -> None:
    ti = TeleopInput(ValidationConfig())
    ti.set_alive(True, A)
    assert ti.switch(B) is not None  # Never seen: refused.
    assert not ti.offer(pose(0, B), 0.0)  # Seen now (foreign).
    assert ti.switch(B) is None and ti.session == B and ti.alive is False
    assert ti.offer(pose(1, B), 0.001) and not ti.offer(pose(2, A), 0.002)
    assert ti.switch(None) is None and ti.session is None
    assert parse_command("input/switch", {"session": "-"}) == {"session": ""}
    assert parse_command("input/switch", {}) == {"session": None}


def _feed(loop: ControlLoop, seq: int, session: str | None, **kw: Any) -> None:
    loop.offer_pose(pose(seq, session, **kw))
    loop.step(1)


def test_loop_forged_clutch_from_a_foreign_stream_never_engages() -> None:
    loop = ControlLoop()
    mode = loop.commands.set_mode("omni")
    loop.step(1)
    assert mode.result(0)["ok"]
    loop.offer_liveliness(True, A)
    for k in range(300):
        _feed(loop, k, A)
        if k in (100, 101, 102):  # A forged clutch click a little ahead of the real seq.
            loop.offer_pose(pose(k + 5, B, clutch=True))
            loop.offer_pose(pose(k + 5, None, clutch=True))
    snap = loop.snapshot
    assert not snap.engaged and snap.input_session == A and snap.input_foreign == 6
    names = [w.name for w in snap.safety.warnings]
    assert "foreign_stream" in names and snap.safety.state.name == "WARN"
    assert snap.safety.latched == ()
    # The real operator's own click still engages, and a switch disengages again.
    for k in range(300, 600):
        _feed(loop, k, A, clutch=400 <= k < 450)
    assert loop.snapshot.engaged
    loop.offer_pose(pose(0, B))
    reply = loop.commands.call("input/switch", {"session": B})
    loop.step(10)  # A snapshot every 10 ticks.
    assert reply.result(0) == {"ok": True, "session": B}
    assert not loop.snapshot.engaged and loop.snapshot.input_session == B
    assert np.isfinite(loop.snapshot.tip_p_eye).all()


def test_a_stale_lock_without_a_token_passes_to_a_stream_with_one() -> None:
    """A bridge frozen past its lease lost its token; it resumed (relocking by its poses)
    without one, then exited: no token deletion came, and a new bridge stayed foreign for
    good (bench/faults.py: SIGSTOP, SIGCONT, exit, new bridge never engaged)."""
    from server.control.input_stream import STALE_LOCK_S

    ti = TeleopInput(ValidationConfig())
    assert ti.offer(pose(1, A), 0.0) and ti.session == A  # Locked by a pose, no token.
    ti.set_alive(True, B)
    assert not ti.offer(pose(1, B), 0.001)  # A was heard 1 ms ago: B is foreign.
    t_last = 0.1
    assert ti.offer(pose(2, A), t_last)
    assert not ti.offer(pose(2, B), t_last + STALE_LOCK_S * 0.9)  # Not stale yet.
    assert ti.offer(pose(3, B), t_last + STALE_LOCK_S * 1.1) and ti.session == B
    # A live token keeps its lock however silent its stream: B holds against A now.
    assert not ti.offer(pose(4, A), 10.0) and ti.session == B
    # A stream without a token never takes a stale lock.
    ti2 = TeleopInput(ValidationConfig())
    assert ti2.offer(pose(1, A), 0.0)
    assert not ti2.offer(pose(1, B), 5.0) and ti2.session == A


def test_scripted_token_keys() -> None:
    keys = Keys()
    token = keys.scripted_token(A)
    assert token == f"sher/omni/alive/{A}/scripted" and keys.scripted_session(token) == A
    assert keys.token_session(token) is None  # Not a bridge token of its own.
    for key in (keys.bridge_token(A), "sher/omni/alive/scripted", "sher/omni/alive/x/scripted"):
        assert keys.scripted_session(key) is None


def test_loop_engage_asks_only_a_scripted_locked_stream_in_omni_mode() -> None:
    loop = ControlLoop()
    seq = iter(range(10**6))

    def engage() -> dict[str, Any]:
        reply = loop.commands.call("input/engage")
        for _ in range(10):  # The reply, and a snapshot (every 10 ticks).
            if loop.arm.teleop_input.session is None:
                loop.step(1)
            else:
                _feed(loop, next(seq), A)
        return reply.result(0)

    assert "not in omni mode" in engage()["error"]
    loop.commands.set_mode("omni")
    loop.step(1)
    assert "no input stream" in engage()["error"]
    loop.offer_liveliness(True, A)
    for _ in range(50):
        _feed(loop, next(seq), A)
    assert loop.snapshot.input_clutch_wanted and not loop.snapshot.input_scripted
    assert "real device" in engage()["error"]
    assert not loop.snapshot.input_engage_requested
    loop.offer_scripted(True, A)
    assert engage() == {"ok": True, "engaged": False}
    snap = loop.snapshot
    assert snap.input_scripted and snap.input_engage_requested
    for _ in range(2000):  # The request stands 2 s, then lapses unanswered.
        _feed(loop, next(seq), A)
    assert loop.snapshot.input_clutch_wanted and not loop.snapshot.input_engage_requested
    # Answered by a click (what the bridge does): engaged, and engaging again is a no-op.
    assert engage()["ok"]
    for k in range(200):
        _feed(loop, next(seq), A, clutch=50 <= k < 100)
    assert loop.snapshot.engaged and not loop.snapshot.input_engage_requested
    assert engage() == {"ok": True, "engaged": True}
    loop.commands.estop(reason="test")
    loop.step(1)
    assert "E-STOP" in engage()["error"]
    loop.offer_scripted(False, A)
    assert not ControlLoop().snapshot.input_scripted
