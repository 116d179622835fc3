"""The force -> pose round-trip watch (issue 12): a slow link holds, then disengages."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from haptics_bridge.devices.sim import SimOmni, SimOmniConfig, parse_button_schedule
from server.loop import ControlLoop, to_state
from server.protocol import decode_pose, decode_state, encode_pose, encode_state
from server.teleop.teleop_config import WatchdogConfig
from server.teleop.watchdog import InputState, InputWatchdog, RttWatch
from tests.conftest import offer_device_pose


def test_rtt_measured_from_the_echo():
    w = RttWatch()
    assert w.rtt_s(0.0) is None
    for k in range(10):
        w.on_force_sent(k, k * 1e-3)
    w.on_echo(2, 7, 0.0095)
    assert w.last_rtt_s == pytest.approx(0.0025)
    # Forces 8 and 9 not echoed yet: the round trip is at least the age of force 8.
    assert w.rtt_s(0.0100) == pytest.approx(0.0025)
    assert w.rtt_s(0.060) == pytest.approx(0.052)


def test_v1_stream_has_no_round_trip():
    w = RttWatch()
    w.on_force_sent(0, 0.0)
    w.on_echo(1, None, 0.001)
    assert w.rtt_s(1.0) is None


def test_echo_of_another_server_run_is_ignored_and_a_restarted_stream_resets():
    w = RttWatch()
    w.on_force_sent(0, 0.0)
    w.on_echo(2, 5000, 0.001)  # Newer than anything sent: the old server's seq.
    assert w.last_rtt_s is None
    for k in range(5):
        w.on_force_sent(100 + k, 1.0 + k * 1e-3)
    w.on_echo(2, 104, 1.006)
    w.on_force_sent(0, 2.0)  # A new force stream.
    w.on_echo(2, 0, 2.001)
    assert w.last_rtt_s == pytest.approx(0.001)


def test_watchdog_thresholds():
    wd = InputWatchdog(WatchdogConfig())
    wd.on_liveliness(True)
    wd.on_sample(0.0)
    assert wd.check(0.001, 0.030).state is InputState.OK
    assert wd.check(0.001, 0.060).state is InputState.HOLD
    assert wd.check(0.002, 0.120).state is InputState.HOLD  # Over 50 ms for 1 ms so far.
    st = wd.check(0.003, 0.260)
    assert st.state is InputState.LOST and "round trip" in (st.reason or "")
    assert st.rtt_s == 0.260


def test_v1_and_v2_poses_both_decode():
    kw: dict[str, Any] = dict(seq=3, t_ns=4, p_m=[0, 0, 0], q_wxyz=[1, 0, 0, 0], clutch=False)
    v1 = decode_pose(encode_pose(**kw, grip=False, version=1))
    v2 = decode_pose(encode_pose(**kw, grip=False, force_seq=17))
    assert (v1.v, v1.force_seq) == (1, None)
    assert (v2.v, v2.force_seq) == (2, 17)


class EchoIO:
    """The bus's part in the test: each force gets a seq and its send time is noted."""

    def __init__(self, loop: ControlLoop) -> None:
        self.loop = loop
        self.seq = 0
        self.sent_at_tick: dict[int, int] = {}

    def poll(self) -> None:
        pass

    def feedback(self, f_N: np.ndarray, active: bool) -> None:
        self.loop.arm.teleop_input.on_force_sent(self.seq, self.loop.clock())
        self.sent_at_tick[self.loop.tick_count] = self.seq
        self.seq += 1

    def publish(self, snapshot: Any) -> None:
        pass


def _run(loop: ControlLoop, io: EchoIO, device: Any, seq: int, delay_ticks: int, v: int = 2):
    echo = io.sent_at_tick.get(loop.tick_count - delay_ticks)
    offer_device_pose(loop, device, seq, force_seq=echo, version=v)
    loop.step(1)


def _engaged_loop() -> tuple[ControlLoop, EchoIO, Any]:
    loop = ControlLoop()
    io = EchoIO(loop)
    loop.io = io
    loop.commands.set_mode("omni")
    loop.offer_liveliness(True)
    device = SimOmni(
        SimOmniConfig(motion="circle", buttons=parse_button_schedule("clutch:0.1-0.2"))
    )
    return loop, io, device


def test_a_slow_round_trip_disengages_within_100_ms_and_stops_the_tool():
    """Old code: only the input's age was watched, so a link that delivers poses in time but
    forces 80 ms late kept teleop engaged."""
    loop, io, device = _engaged_loop()
    for seq in range(3000):
        _run(loop, io, device, seq, delay_ticks=2)
    snap = loop.snapshot
    assert snap.engaged and snap.input_state == "ok"
    assert snap.input_rtt_ms is not None and snap.input_rtt_ms <= 5.0
    state = decode_state(encode_state(to_state(snap)))
    assert state.input.rtt_ms == pytest.approx(snap.input_rtt_ms)
    t_slow = loop.t
    detected_at = None
    tip_at_detection = None
    for seq in range(3000, 3300):
        _run(loop, io, device, seq, delay_ticks=150)  # 150 ms round trip from now on
        if detected_at is None and loop.arm.input_status.state is not InputState.OK:
            detected_at = loop.t
            tip_at_detection = loop.eye.world_to_eye(loop.sim.tip()[0])
    assert detected_at is not None and tip_at_detection is not None
    assert not loop.arm.mapper.engaged
    assert loop.arm.input_status.state is InputState.LOST
    assert loop.t - t_slow <= 0.4
    # HOLD from ~50 ms, LOST from ~100 ms: held within 100 ms.
    assert detected_at - t_slow <= 0.100
    after = loop.eye.world_to_eye(loop.sim.tip()[0])
    assert np.linalg.norm(after - tip_at_detection) <= 1e-5


def test_a_v1_bridge_keeps_working_without_a_round_trip():
    loop, io, device = _engaged_loop()
    for seq in range(2000):
        _run(loop, io, device, seq, delay_ticks=200, v=1)
    assert loop.snapshot.engaged and loop.snapshot.input_rtt_ms is None


def test_a_round_trip_that_stays_over_the_hold_limit_disengages():
    """A steady 60 ms round trip (under the old 100 ms limit) held the goal for good and
    never disengaged: over 50 ms for 80 ms now disengages."""
    wd = InputWatchdog(WatchdogConfig())
    wd.on_liveliness(True)
    states = []
    for k in range(200):
        t = k * 1e-3
        wd.on_sample(t)
        states.append(wd.check(t, 0.060))
    assert states[0].state is InputState.HOLD
    lost = next(k for k, st in enumerate(states) if st.state is InputState.LOST)
    assert 80 <= lost <= 82
    assert "over 50 ms for 8" in (states[lost].reason or "")


def test_one_stall_of_the_round_trip_holds_and_does_not_disengage():
    """One 110 ms stall of the echoes (a busy machine's scheduling), then a healthy link
    again: the goal holds during the stall, teleoperation stays engaged (the old limit,
    100 ms at once, disengaged it)."""
    loop, io, device = _engaged_loop()
    seq = 0
    for seq in range(3000):
        _run(loop, io, device, seq, delay_ticks=2)
    assert loop.snapshot.engaged
    stalled = loop.tick_count
    echo = io.sent_at_tick[stalled - 2]
    held = False
    for seq in range(3000, 3110):  # No new echo for 110 ms.
        offer_device_pose(loop, device, seq, force_seq=echo)
        loop.step(1)
        held |= loop.arm.input_status.state is InputState.HOLD
    for seq in range(3110, 3400):
        _run(loop, io, device, seq, delay_ticks=2)
    assert held
    assert loop.arm.mapper.engaged and loop.arm.input_status.state is InputState.OK
