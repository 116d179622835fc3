"""The control loop: determinism, the command API, E-STOP, HALT and retraction."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from server.config import ServerConfig, merge
from server.loop import ControlLoop, to_state
from server.protocol import decode_state, encode_state
from server.safety import SafetyState
from tests.conftest import offer_device_pose


def _run(commands: list[tuple[int, str, dict]], ticks: int) -> ControlLoop:
    loop = ControlLoop()
    loop.records = []
    tickets = []
    for k in range(ticks):
        for when, name, args in commands:
            if when == k:
                tickets.append((name, loop.commands.call(name, args)))
        loop.step(1)
    for name, ticket in tickets:
        reply = ticket.result(0)
        assert reply["ok"], (name, reply)
    return loop


def test_headless_runs_are_bit_identical():
    cmds = [
        (0, "goal", {"p_eye_mm": [0.5, 1.0, -9.0], "dir": [0.1, 0.2, -1.0]}),
        (400, "max_speed", {"max_speed_mm_s": 8.0}),
    ]
    a, b = _run(cmds, 800), _run(cmds, 800)
    assert a.records is not None and b.records is not None
    qa = np.stack([r.q for r in a.records])
    qb = np.stack([r.q for r in b.records])
    assert np.array_equal(qa, qb)
    fa = np.array([r.estimate.tip_force_mN for r in a.records])
    fb = np.array([r.estimate.tip_force_mN for r in b.records])
    assert np.array_equal(fa, fb)
    assert np.linalg.norm(qa[-1] - qa[0]) > 1e-3  # It moved.


@pytest.mark.parametrize(
    ("name", "args", "fragment"),
    [
        ("goal", {"p_eye_mm": [0, float("nan"), 0]}, "finite"),
        ("goal", {"p_eye_mm": [0, 0]}, "3 numbers"),
        ("goal", {"p_eye_mm": [0, 0, -5], "dir": [0, 0, 0]}, "non-zero"),
        ("goal", {"p_eye_mm": [0, 0, -500]}, "within 50"),
        ("goal", {"p_eye_mm": [0, 0, 10**400]}, "out of range"),
        ("mode", {"mode": "fly"}, "mode must be"),
        ("max_speed", {"max_speed_mm_s": -1}, "must be in"),
        ("max_speed", {"max_speed_mm_s": True}, "must be a number"),
        ("scale", {"scale": 7}, "must be in"),
        ("trajectory/start", {"path": "zigzag"}, "path must be one of"),
        ("trajectory/start", {}, "exactly one of"),
        ("trajectory/start", {"points": [{"p_eye_mm": [0, 0, 1]}]}, "p_eye_mm"),
        ("record/start", {"path": "x.txt"}, ".mcap"),
        ("warp", {}, "unknown command"),
        ("goal", {"p_eye": [0, 0, 0]}, "unknown argument"),
    ],
)
def test_bad_commands_are_refused_with_a_reason(name, args, fragment):
    loop = ControlLoop()
    q0 = loop.sim.q()
    reply = loop.commands.call(name, args).result(0.1)
    assert reply["ok"] is False and fragment in reply["error"]
    loop.step(50)
    assert np.allclose(loop.sim.q(), q0, atol=1e-6)


@pytest.mark.parametrize(
    "args",
    [{"reason": "r" * 500, "by": "script"}, {"reason": 7}, {"stop": True}, ["estop"], "now"],
)
def test_an_estop_with_arguments_that_do_not_fit_still_stops(args: Any) -> None:
    loop = ControlLoop()
    loop.commands.set_goal([0.0, 0.0, -6.0])
    loop.step(100)
    ticket = loop.commands.call("estop", args)
    loop.step(1)
    reply = ticket.result(0)
    assert reply["ok"] is True and reply["dropped"], reply
    assert loop.arm.safety.state == SafetyState.ESTOP
    if isinstance(args, dict) and "by" in args:
        assert loop.arm.safety.status.events[-1].cause.endswith("(by script)")


@pytest.mark.parametrize("rate_hz", [250.0, 500.0, 1000.0])
def test_simulated_time_advances_by_the_tick_at_any_rate(rate_hz: float) -> None:
    """The physics steps as many substeps as the control period holds: at 250 Hz a tick
    is 4 ms of MuJoCo time, not 1 ms (which ran the tissue and the globe at a quarter of
    the loop's time, and doubled velocities at 500 Hz)."""
    loop = ControlLoop(merge(ServerConfig(), {"loop": {"rate_hz": rate_hz}}))
    loop.commands.set_goal([0.0, 0.0, -4.0])
    loop.step(int(rate_hz // 2))
    assert loop.sim.substeps == round(1000.0 / rate_hz)
    assert abs(loop.sim.time - loop.t) < 1e-9 and abs(loop.t - 0.5) < 1e-9
    # The commanded joint speed is the measured one: no factor of rate/1 kHz between them.
    q_prev = loop.sim.q()
    loop.step(1)
    qd = (loop.sim.q() - q_prev) * rate_hz
    np.testing.assert_allclose(loop.sim.data.qvel[loop.sim.jm.qpos_index[:5]], qd[:5], atol=2e-5)


def test_estop_freezes_and_refuses_goals_until_reset():
    loop = ControlLoop()
    loop.commands.set_goal([0.0, 0.0, -6.0])
    loop.step(300)
    loop.commands.estop()
    loop.step(1)
    assert loop.arm.safety.state == SafetyState.ESTOP
    frozen, tip = loop.sim.q(), loop.sim.tip()[0]
    loop.step(500)
    # The stages hold to 0.1 µm; the compliant snake coupling settles by < 1 µrad (1 nm at
    # the tip), so the tip itself holds to 10 nm.
    assert np.allclose(loop.sim.q()[:5], frozen[:5], atol=1e-7)
    assert np.allclose(loop.sim.q()[5:], frozen[5:], atol=1e-6)
    assert np.linalg.norm(loop.sim.tip()[0] - tip) < 1e-8
    # It was stopped on its way: 1.5 mm down, more than 2 mm short of the goal.
    assert frozen[2] < -1e-3 and loop.arm.eye_frame.to_eye(tip)[2] > -4e-3
    t = loop.commands.set_goal([0.0, 0.0, -9.0])
    loop.step(1)
    assert t.result(0)["ok"] is False and "E-STOP" in t.result(0)["error"]
    loop.commands.reset()
    loop.step(1)
    assert loop.arm.safety.state != SafetyState.ESTOP
    t = loop.commands.set_goal([0.0, 0.0, -9.0])
    loop.step(400)
    assert t.result(0)["ok"]
    assert np.linalg.norm(loop.sim.q() - frozen) > 1e-4


def test_halt_refuses_deeper_motion_but_allows_retraction():
    """A fast retina press: HALT stops the tip going deeper; retraction still works."""
    config = merge(
        ServerConfig(),
        {
            "ik": {"eye_margin_m": -0.0008, "shaping": {"goal_margin_m": -0.0008}},
            "safety": {"eye_margin_mm": {"warn": -5.0, "alarm": -6.0, "hysteresis": 0.1}},
        },
    )
    loop = ControlLoop(config)
    a = math.radians(55.0)
    n = np.array([0.0, math.sin(a), -math.cos(a)])
    surface = loop.eye.center_eye + loop.eye.retina_radius * n
    loop.arm.shaper.set_max_speed(5.0)
    loop.commands.set_goal((surface - 0.0004 * n) * 1e3, n)
    loop.step(6000)
    loop.arm.shaper.set_max_speed(0.5)
    loop.commands.set_goal((surface + 0.0008 * n) * 1e3, n)
    for _ in range(4000):
        loop.step(1)
        if loop.arm.safety.state == SafetyState.HALT:
            break
    assert loop.arm.safety.state == SafetyState.HALT
    depth_at_halt = -loop.eye.retina_depth(loop.sim.tip()[0])
    loop.step(1000)  # Still commanded deeper: refused.
    assert -loop.eye.retina_depth(loop.sim.tip()[0]) < depth_at_halt + 5e-6
    assert np.linalg.norm(loop.sim.truth.f_world_tip) * 1e3 < 8.0
    loop.commands.set_goal((surface - 0.002 * n) * 1e3, n)  # Back out along the tool.
    loop.step(3000)
    assert loop.eye.retina_depth(loop.sim.tip()[0]) > 0.0005
    assert np.linalg.norm(loop.sim.truth.f_world_tip) == 0.0
    loop.commands.ack()
    loop.step(1)
    assert loop.arm.safety.state in (SafetyState.NORMAL, SafetyState.WARN)


def test_nan_reading_is_an_alarm_not_a_silent_zero():
    loop = ControlLoop()
    loop.step(10)
    loop.fbg.inject_fault("I", 1, "nan")
    loop.step(loop.config.loop.snapshot_every)
    status = loop.arm.safety.status
    assert status.state >= SafetyState.HALT
    assert any(a.name == "estimator_fault" for a in status.latched)
    # The faulted estimate is NaN in the loop and null on the wire, never a silent zero.
    assert math.isnan(loop.snapshot.tip_force_mN)
    wire = decode_state(encode_state(to_state(loop.snapshot)))
    assert wire.forces.tip_mN is None


def test_trajectory_runs_and_reports_progress():
    loop = ControlLoop()
    t = loop.commands.start_trajectory("circle")
    loop.step(20)
    assert t.result(0)["ok"] and loop.arm.mode == "trajectory"
    # The first point is the circle's start: the tool is on its way there.
    assert loop.snapshot.trajectory_phase == "approach"
    assert loop.snapshot.trajectory_progress == 0.0
    loop.commands.start_trajectory("line")
    loop.step(3000)
    assert loop.snapshot.trajectory == "line" and loop.snapshot.trajectory_phase == "run"
    assert 0.0 < loop.snapshot.trajectory_progress < 1.0
    stop = loop.commands.stop_trajectory()
    loop.step(5)
    assert stop.result(0)["ok"] and loop.arm.mode == "hold"


def _omni_loop() -> tuple[ControlLoop, Any]:
    from haptics_bridge.devices.sim import SimOmni, SimOmniConfig, parse_button_schedule

    loop = ControlLoop()
    loop.commands.set_mode("omni")
    loop.offer_liveliness(True)
    clutch = parse_button_schedule("clutch:0.5-0.7")
    device = SimOmni(SimOmniConfig(motion="circle", buttons=clutch))
    return loop, device


def test_the_operator_feels_the_tip_force_in_the_eye_frame_when_the_eye_turns():
    """The force fed back is the estimate (world frame) turned into the eye frame, the
    frame of the goals and of the device mapping; with the eye turned 90° about world z,
    a tip force along world x is one along eye -y."""
    import copy

    import msgspec

    loop, device = _omni_loop()
    loop.io = _Recorder(loop)
    for seq in range(3000):
        offer_device_pose(loop, device, seq)
        loop.step(1)
    assert loop.snapshot.engaged
    Rz = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    loop.arm.eye_frame.set_rotation(Rz)  # As the tracked policy sets it for a turned globe.
    f_world = np.array([4e-3, 0.0, 0.0])
    sensing = loop.arm.sensing
    assert sensing.estimate is not None
    sensing.estimate = msgspec.structs.replace(sensing.estimate, f_world_tip=f_world)
    reference = copy.deepcopy(loop.arm.feedback)
    loop.arm.haptic_feedback()
    shaped = loop.arm.shaped
    assert shaped is not None
    args = {
        "requested_p_eye": loop.arm.requested[0],
        "shaped_p_eye": shaped.target_p_eye,
        "dt_s": loop.dt,
        "engaged": True,
        "stale": False,
        "clutched": loop.arm.mapper.clutched,
    }
    in_eye = copy.deepcopy(reference).compute(tip_force_eye_N=f_world @ Rz, **args)
    as_world = copy.deepcopy(reference).compute(tip_force_eye_N=f_world, **args)
    np.testing.assert_allclose(f_world @ Rz, [0.0, -4e-3, 0.0], atol=1e-15)
    np.testing.assert_allclose(loop.arm.feedback_N, in_eye, atol=1e-12)
    assert np.linalg.norm(in_eye - as_world) > 1e-3


def test_lost_input_stops_motion_where_the_tip_is():
    """A stream that stops mid-motion: from the tick the watchdog sees it, the tool stays."""
    loop, device = _omni_loop()
    assert "clutch" in (to_state(loop.step(10)).input.disengaged or "")  # Says what to do.
    for seq in range(3000):
        offer_device_pose(loop, device, seq)
        loop.step(1)
    assert loop.snapshot.engaged and loop.snapshot.input_state == "ok"
    assert to_state(loop.snapshot).input.disengaged is None
    before = loop.snapshot.tip_p_eye
    for seq in range(3000, 3050):
        offer_device_pose(loop, device, seq)
        loop.step(1)
    moving = np.linalg.norm(loop.snapshot.tip_p_eye - before)
    assert moving > 2e-5  # The hand is moving the tool when the stream stops.
    while loop.step(1).input_state == "ok" or loop.tick_count % 10:
        pass
    at_detection = loop.eye.world_to_eye(loop.sim.tip()[0])
    loop.step(500)  # HOLD, then LOST: teleop disengages.
    after = loop.eye.world_to_eye(loop.sim.tip()[0])
    assert loop.snapshot.input_state == "lost" and not loop.snapshot.engaged
    assert np.linalg.norm(after - at_detection) <= 1e-5  # 0.01 mm
    reason = to_state(loop.snapshot).input.disengaged  # The page and sherctl say why.
    assert reason and reason == loop.arm.mapper.disengage_reason and "clutch" not in reason
    assert to_state(ControlLoop().step(10)).input.disengaged is None  # Not in omni mode.


def test_a_stream_that_resumes_after_a_hold_does_not_jump():
    """A 100 ms gap (HOLD, not LOST) while the hand moves on: the mapping re-anchors where
    the tool stopped instead of jumping to where the hand is now."""
    loop, device = _omni_loop()
    for seq in range(3000):
        offer_device_pose(loop, device, seq)
        loop.step(1)
    assert loop.snapshot.engaged
    loop.step(100)  # The hand keeps moving (device time runs with loop.t); no samples.
    assert loop.arm.input_status.state.value == "hold"
    held = loop.eye.world_to_eye(loop.sim.tip()[0])
    offer_device_pose(loop, device, 3100)
    loop.step(1)
    assert loop.snapshot.engaged
    requested = loop.arm.requested[0]
    assert np.linalg.norm(requested - held) < 2e-5, np.linalg.norm(requested - held)


@pytest.mark.parametrize("mode", ["hold", "trajectory"])
def test_the_input_is_watched_in_every_mode(mode: str):
    """A bridge that stops streaming while the loop is not in omni mode: the state says the
    input went stale and its age grows. Before, the watchdog ran in omni mode only, and the
    page showed "ok · age 0 ms" for a bridge killed minutes before."""
    loop, device = _omni_loop()
    for seq in range(600):
        offer_device_pose(loop, device, seq)
        loop.step(1)
    assert loop.snapshot.input_state == "ok"
    if mode == "trajectory":
        loop.commands.start_trajectory("line")
    else:
        loop.commands.set_mode("hold")
    for seq in range(600, 700):
        offer_device_pose(loop, device, seq)
        loop.step(1)
    assert loop.arm.mode == mode and loop.snapshot.input_state == "ok"
    assert loop.snapshot.input_age_ms is not None and loop.snapshot.input_age_ms < 5.0
    loop.offer_liveliness(False)  # kill -9: the stream stops, its token goes.
    loop.step(300)
    assert loop.snapshot.input_state == "lost", loop.snapshot.input_state
    assert loop.snapshot.input_age_ms is not None and loop.snapshot.input_age_ms >= 290.0
    assert loop.arm.mode == mode  # Watched, not acted on: the mode's own goal still runs.


class _Recorder:
    """A LoopIO that keeps what the loop publishes (tick, input state)."""

    def __init__(self, loop: ControlLoop) -> None:
        self.loop = loop
        self.published: list[tuple[int, str]] = []

    def poll(self) -> None:
        pass

    def feedback(self, f_N: np.ndarray, active: bool) -> None:
        pass

    def publish(self, snapshot: Any) -> None:
        self.published.append((self.loop.tick_count, snapshot.input_state))


@pytest.mark.parametrize("lost_by", ["stream", "liveliness"])
def test_a_change_of_input_health_is_published_in_its_own_tick(lost_by: str):
    """A stopped stream (HOLD after 20 ms) or a deleted bridge token (LOST) reaches
    ``sher/state`` in the tick that sees it; before, the next 10th tick published it (up to
    10 ms later: kill -9 was seen in 30 ms against a 25 ms target)."""
    loop, device = _omni_loop()
    io = _Recorder(loop)
    loop.io = io
    seq = 0
    while loop.tick_count < 3000 or loop.tick_count % 10 != 3:
        offer_device_pose(loop, device, seq)
        loop.step(1)
        seq += 1
    assert loop.snapshot.input_state == "ok"
    if lost_by == "liveliness":
        loop.offer_liveliness(False)
    while loop.arm.input_status.state.value == "ok":
        loop.step(1)
    changed_at = loop.tick_count
    assert changed_at % 10 != 0
    assert (changed_at, "hold" if lost_by == "stream" else "lost") in io.published, io.published[
        -3:
    ]


def test_a_tip_withdrawn_into_the_port_raises_no_eye_margin_alarm():
    """Within ``ik.port_exempt_m`` past the port the tip is in the sclerotomy's wall, where
    the IK has no retina rows: nor does the safety monitor alarm on the retina's sphere there
    (a retraction in HALT withdraws the tool so far, and the alarm then kept the HALT)."""
    # Goals up to 0.8 mm outside the retina's sphere, so that one can lie in the wall.
    loop = ControlLoop(merge(ServerConfig(), {"ik": {"shaping": {"goal_margin_m": -0.0008}}}))
    goal = np.array([0.0, 0.0, -0.6])  # 0.6 mm past the port, 0.15 mm outside the sphere.
    loop.commands.set_goal(goal)
    loop.step(4000)
    tip = loop.snapshot.tip_p_eye * 1e3
    assert np.linalg.norm(tip - goal) < 0.02
    assert loop.eye.retina_depth(loop.sim.tip()[0]) < 0.0  # Outside the sphere ...
    status = loop.arm.safety.status
    names = {a.name for a in (*status.alarms, *status.latched)}
    assert "eye_margin" not in names and status.state < SafetyState.HALT  # ... in the wall.


def test_a_named_path_is_not_built_in_the_tick(monkeypatch: pytest.MonkeyPatch) -> None:
    """``trajectory/start`` of a named path built it in the tick, a point at a time (spiral:
    3.3 ms of the tick's CPU); the loop builds the named paths once, when it starts."""
    import server.loop.control as control
    from server.control.paths import make_path

    loop = ControlLoop()
    built = {name: make_path(name, loop.eye) for name in ("line", "arc", "circle", "spiral")}

    def in_the_tick(name: str, eye: Any) -> Any:
        raise AssertionError(f"make_path({name!r}) in the tick")

    monkeypatch.setattr(control, "make_path", in_the_tick)
    for name, points in built.items():
        ticket = loop.commands.call("trajectory/start", {"path": name})
        loop.step(1)
        reply = ticket.result(0.1)
        assert reply == {"ok": True, "points": len(points)}, reply
        assert loop.arm.trajectory.name == name
        assert all(
            np.array_equal(a.p_eye, b.p_eye)
            for a, b in zip(loop.arm.trajectory.points, points, strict=True)
        )
