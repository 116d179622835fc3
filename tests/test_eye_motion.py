"""The eye in its socket: the orbit's dynamics against their analytic response, the eye
frame, the patient's motion, and the adaptive sclera force law."""

from __future__ import annotations

import math
from typing import Any

import mujoco
import numpy as np
import pytest

from server.config import ServerConfig, merge
from server.control.rcm_policy import AdaptiveRcmConfig, RcmPolicy, RcmPolicyConfig, adaptive_step
from server.loop.control import ControlLoop
from server.model.eye import EyeFrame, register_eye, rotation_from_gimbal, rotation_taking
from server.model.mjcf import EYE_JOINTS, load_model
from server.model.robot_config import OrbitConfig, RobotConfig
from server.plant.patient import PatientMotion, PatientMotionConfig
from server.protocol.commands import EYE_MOTIONS
from server.safety import SafetyState

ORBIT = OrbitConfig()
EYE = register_eye(RobotConfig())


def _eye_model():
    model = load_model()
    data = mujoco.MjData(model)
    adr = int(model.jnt_qposadr[model.joint(EYE_JOINTS[1]).id])
    return model, data, adr


def test_static_deflection_under_a_known_torque_is_torque_over_stiffness():
    model, data, adr = _eye_model()
    torque = 1e-3  # N·m about world y
    data.xfrc_applied[model.body("eye").id, 3:] = (0.0, torque, 0.0)
    for _ in range(3000):  # 15 slow time constants (B/K = 0.2 s).
        mujoco.mj_step(model, data)
    assert data.qpos[adr] == pytest.approx(torque / ORBIT.stiffness_Nm_rad, rel=2e-3)


def test_100_mN_across_the_port_turns_the_eye_by_a_few_degrees():
    deflection = 0.1 * EYE.config.port_radius_m / ORBIT.stiffness_Nm_rad
    assert 3.0 < math.degrees(deflection) < 5.0


def test_step_response_is_the_overdamped_second_order_one():
    """J θ'' + B θ' + K θ = K θ_ref: with ζ ≫ 1, two real roots s1, s2 and
    θ(t) = θ_ref (1 + (s2 e^{s1 t} - s1 e^{s2 t}) / (s1 - s2))."""
    model, data, adr = _eye_model()
    J, B, K = ORBIT.inertia_kgm2, ORBIT.damping_Nms_rad, ORBIT.stiffness_Nm_rad
    zeta = B / (2.0 * math.sqrt(K * J))
    assert zeta > 10.0  # Robinson 1964: heavily overdamped.
    disc = math.sqrt(B * B - 4.0 * J * K)
    s1, s2 = (-B + disc) / (2.0 * J), (-B - disc) / (2.0 * J)
    ref = 0.05
    model.qpos_spring[adr] = ref
    for k in range(1, 1001):
        mujoco.mj_step(model, data)
        if k in (5, 20, 100, 200, 500, 1000):
            t = k * model.opt.timestep
            want = ref * (1.0 + (s2 * math.exp(s1 * t) - s1 * math.exp(s2 * t)) / (s1 - s2))
            assert data.qpos[adr] == pytest.approx(want, abs=0.01 * ref), t
    assert abs(data.qpos[adr - 1]) < 1e-12 and abs(data.qpos[adr + 1]) < 1e-12


def test_the_gimbal_is_the_bodys_rotation():
    model, data, adr = _eye_model()
    angles = np.array([0.03, -0.05, 0.02])
    data.qpos[adr - 1 : adr + 2] = angles
    mujoco.mj_kinematics(model, data)
    R = data.xmat[model.body("eye").id].reshape(3, 3) @ EYE.R_world_anat.T
    assert np.allclose(R, rotation_from_gimbal(angles), atol=1e-12)


def test_eye_frame_keeps_the_eye_points_where_the_globe_takes_them():
    R = rotation_from_gimbal([0.02, 0.1, -0.03])
    frame = EyeFrame(EYE, R)
    p_eye = np.array([1e-3, -2e-3, -15e-3])
    assert np.allclose(frame.to_eye(frame.to_world(p_eye)), p_eye, atol=1e-15)
    # The port's eye-frame origin goes where the globe turns the port.
    assert np.allclose(frame.to_world(np.zeros(3)), frame.port_world, atol=1e-15)
    assert np.allclose(frame.geometry().port_world, frame.port_world, atol=1e-15)
    # The centre does not move; the retina is a sphere about it.
    assert np.allclose(frame.to_world(EYE.center_eye), EYE.center_world, atol=1e-15)
    d = np.array([0.0, 0.6, -0.8])
    assert np.allclose(frame.dir_to_eye(frame.dir_to_world(d)), d, atol=1e-15)


def test_rotation_taking_turns_one_direction_onto_another():
    u, v = np.array([0.0, 0.0, 1.0]), np.array([0.1, -0.05, 1.0])
    R = rotation_taking(u, v)
    assert np.allclose(R @ u, v / np.linalg.norm(v), atol=1e-15)
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-14)


def test_patient_motion_programs():
    c = PatientMotionConfig()
    deg = math.pi / 180.0
    m = PatientMotion(c)
    assert not m.rest_angles(3.0).any()
    m.start("drift", 1.0)
    assert m.rest_angles(1.0 + c.drift_s + 1.0) == pytest.approx(
        np.array(c.drift_axis) * c.drift_deg * deg
    )
    m.start("saccade", 0.0)
    assert not m.rest_angles(0.5).any()
    assert m.rest_angles(0.5 + c.saccade_s) == pytest.approx(
        np.array(c.saccade_axis) * c.saccade_deg * deg
    )
    m.start("oscillation", 0.0)
    quarter = 0.25 / c.oscillation_hz
    assert m.rest_angles(quarter) == pytest.approx(
        np.array(c.oscillation_axis) * c.oscillation_deg * deg
    )
    with pytest.raises(ValueError):
        m.start("wobble", 0.0)


# --- the adaptive law ------------------------------------------------------------------

CFG = AdaptiveRcmConfig()
Z = np.array([0.0, 0.0, 1.0])
DT = 1e-3


def test_adaptive_law_holds_inside_the_deadband():
    step = adaptive_step(np.zeros(3), np.array([4.9e-3, 0.0, 0.0]), Z, DT, CFG)
    assert not step.offset_m.any() and step.clipped is None


def test_adaptive_law_moves_along_the_force_past_the_deadband():
    f = np.array([0.0, 15e-3, 0.0])  # 10 mN past the 5 mN deadband.
    step = adaptive_step(np.zeros(3), f, Z, DT, CFG)
    assert step.velocity_m_s == pytest.approx(np.array([0.0, 10e-3 * CFG.gain_mm_s_per_mN, 0.0]))
    assert step.offset_m == pytest.approx(step.velocity_m_s * DT)


def test_adaptive_law_ignores_the_axial_part():
    f = np.array([0.0, 15e-3, 80e-3])
    assert adaptive_step(np.zeros(3), f, Z, DT, CFG).offset_m[2] == 0.0


def test_adaptive_law_bounds_its_rate_and_its_offset():
    big = np.array([0.5, 0.0, 0.0])
    step = adaptive_step(np.zeros(3), big, Z, DT, CFG)
    assert step.clipped == "rate"
    assert np.linalg.norm(step.velocity_m_s) == pytest.approx(CFG.max_rate_mm_s * 1e-3)
    near = np.array([CFG.max_offset_mm * 1e-3 - 1e-6, 0.0, 0.0])
    step = adaptive_step(near, big, Z, DT, CFG)
    assert step.clipped == "offset"
    assert np.linalg.norm(step.offset_m) == pytest.approx(CFG.max_offset_mm * 1e-3)


def test_adaptive_law_holds_on_a_faulted_estimate():
    o = np.array([1e-4, 0.0, 0.0])
    step = adaptive_step(o, np.array([math.nan, 0.0, 0.0]), Z, DT, CFG)
    assert np.array_equal(step.offset_m, o)


def test_adaptive_policy_estimates_the_port_from_the_force():
    policy = RcmPolicy(EYE, RcmPolicyConfig(policy="adaptive"))
    f = np.array([3e-3, 0.0, 0.0])  # Inside the deadband: the RCM stays, the estimate moves.
    for _ in range(200):
        policy.update(DT, f_world_sclera_N=f, shaft_axis=Z, R_tracked=np.eye(3))
    assert not policy.offset_m.any()
    p_port = EYE.center_world + policy.R_est @ (EYE.port_world - EYE.center_world)
    want = EYE.port_world + f / CFG.sclera_stiffness_N_m
    # The estimate puts the port on the sphere through the registered one, above ``want``.
    assert np.linalg.norm(p_port - want) < 1e-7


def test_policy_switch_moves_the_targets_at_the_bounded_rate():
    policy = RcmPolicy(EYE, RcmPolicyConfig(policy="tracked"))
    R = rotation_from_gimbal([0.0, 0.1, 0.0])  # The port 1.15 mm away.
    for _ in range(50):
        policy.update(DT, f_world_sclera_N=np.zeros(3), shaft_axis=Z, R_tracked=R)
    max_step = CFG.max_rate_mm_s * 1e-3 * DT
    assert np.linalg.norm(policy.offset_m) == pytest.approx(50 * max_step, rel=1e-6)
    for _ in range(200):
        policy.update(DT, f_world_sclera_N=np.zeros(3), shaft_axis=Z, R_tracked=R)
    assert np.allclose(policy.R_est, R, atol=1e-12)
    policy.set_policy("registered")
    before = policy.offset_m.copy()
    policy.update(DT, f_world_sclera_N=np.zeros(3), shaft_axis=Z, R_tracked=R)
    assert np.linalg.norm(before - policy.offset_m) == pytest.approx(max_step, rel=1e-6)


# --- in the loop --------------------------------------------------------------------------


def _held_loop(policy: str) -> tuple[ControlLoop, np.ndarray]:
    loop = ControlLoop(merge(ServerConfig(), {"rcm": {"policy": policy}}))
    target = loop.eye.center_eye + np.array([0.0, 0.0, -(loop.eye.retina_radius - 1.5e-3)])
    loop.apply("goal", {"p_eye_mm": tuple(target * 1e3), "dir": (0.0, 0.0, -1.0)})
    loop.step(6000)
    return loop, target


def test_the_sclera_force_turns_the_eye_and_the_eye_balances_it():
    loop, _ = _held_loop("registered")
    for _ in range(500):
        loop.arm.push_port(np.array([0.4e-6, 0.0, 0.0]))  # 0.2 mm in 0.5 s.
        loop.step(1)
    loop.step(1500)  # Settle (the orbit's 0.2 s, several times).
    truth = loop.sim.truth
    assert truth.p_world_sclera is not None
    f = truth.f_world_sclera
    torque = np.cross(truth.p_world_sclera - loop.eye.center_world, -f)  # On the globe.
    angles = loop.sim.eye_angles()
    assert angles[1] > 0.0  # The shaft pushed toward +x turns the globe about +y.
    assert angles[1] == pytest.approx(torque[1] / ORBIT.stiffness_Nm_rad, rel=0.02)
    # The port moved with the globe toward the shaft.
    assert (loop.sim.port_world() - loop.eye.port_world)[0] > 0.0


def test_commands_switch_policy_and_motion():
    loop, _ = _held_loop("registered")
    policy = loop.commands.call("rcm/policy", {"policy": "tracked"})
    motion = loop.commands.call("eye/motion", {"motion": "drift"})
    loop.step(1)
    assert policy.result()["ok"] and motion.result()["ok"]
    bad = loop.commands.call("rcm/policy", {"policy": "psychic"})
    loop.step(1)
    assert not bad.result()["ok"]
    loop.step(2000)
    assert loop.arm.rcm_policy.policy == "tracked" and loop.robot.motion == "drift"
    assert np.linalg.norm(loop.arm.rcm_policy.offset_m) > 1e-5


def _reach(loop: ControlLoop, p_eye_mm: tuple[float, float, float], timeout_s: float) -> None:
    """Send a goal and step until the tip is within 0.05 mm of it; never HALT on the way."""
    loop.commands.set_goal(list(p_eye_mm))
    goal = np.array(p_eye_mm) * 1e-3
    for _ in range(int(timeout_s / loop.dt / 50)):
        loop.step(50)
        assert loop.arm.safety.state in (SafetyState.NORMAL, SafetyState.WARN), (
            loop.arm.safety.status
        )
        if np.linalg.norm(loop.snapshot.tip_p_eye - goal) < 0.05e-3:
            return
    raise AssertionError(f"{p_eye_mm} not reached in {timeout_s} s")


def _readme_sequence(loop: ControlLoop, motion: str, keep_policy: bool = False) -> Any:
    """goal 0 0 -3, the eye motion, a second as a user types, goal 0 2 -6 (README)."""
    _reach(loop, (0.0, 0.0, -3.0), 10.0)
    reply = loop.commands.call("eye/motion", {"motion": motion, "keep_policy": keep_policy})
    loop.step(int(1.0 / loop.dt))
    _reach(loop, (0.0, 2.0, -6.0), 10.0)
    return reply.result()


@pytest.mark.parametrize("motion", [m for m in EYE_MOTIONS if m != "still"])
def test_the_readmes_goal_after_each_eye_motion_ends_without_a_halt(motion: str) -> None:
    """The README's goals around an eye motion the page offers, under the default
    (registered) policy: the motion switches it to tracked, and the tip reaches its goal
    and holds through the rest of the motion (scripted's saccade at 9 s included) with no
    HALT. (Kept registered, the saccade's port met the shaft with 268 mN: below.)"""
    loop = ControlLoop(merge(ServerConfig(), {"loop": {"rate_hz": 500.0}}))
    assert loop.arm.rcm_policy.policy == "registered"
    t0 = loop.t
    reply = _readme_sequence(loop, motion)
    assert reply["rcm_policy"] == "tracked" and "cannot follow" in reply["note"]
    assert loop.arm.rcm_policy.policy == "tracked"
    assert any("tracked" in e.cause for e in loop.arm.safety.status.events)
    hold_s = PatientMotionConfig().saccade_at_s + 1.0 if motion == "scripted" else 1.0
    while loop.t - t0 < hold_s:
        loop.step(50)
        assert loop.arm.safety.state in (SafetyState.NORMAL, SafetyState.WARN), (
            loop.arm.safety.status
        )


def test_a_saccade_under_the_registered_policy_kept_halts_on_the_sclera_force() -> None:
    """Why the switch: kept registered, the RCM stays where the port was while the globe
    turns 5°; the shaft entering the moved port presses the sclera, the FBG estimate sees
    it (not at the tip: the port is below set I there) and the monitor halts."""
    loop = ControlLoop(merge(ServerConfig(), {"loop": {"rate_hz": 500.0}}))
    with pytest.raises(AssertionError, match="sclera_force"):
        _readme_sequence(loop, "saccade", keep_policy=True)
    assert loop.arm.safety.state == SafetyState.HALT
    assert {a.name for a in loop.arm.safety.status.latched} == {"sclera_force"}
    assert loop.snapshot.tip_force_mN < 2.0


def test_an_eye_motion_keeps_a_policy_it_is_told_to_or_that_follows_the_eye() -> None:
    loop = ControlLoop(merge(ServerConfig(), {"loop": {"rate_hz": 500.0}}))
    kept = loop.commands.call("eye/motion", {"motion": "saccade", "keep_policy": True})
    loop.step(1)
    assert kept.result() == {"ok": True, "rcm_policy": "registered"}
    loop.commands.call("rcm/policy", {"policy": "tracked"})
    tracked = loop.commands.call("eye/motion", {"motion": "drift"})
    loop.step(1)
    assert tracked.result() == {"ok": True, "rcm_policy": "tracked"}
    loop.commands.call("rcm/policy", {"policy": "registered"})
    still = loop.commands.call("eye/motion", {"motion": "still"})
    loop.step(1)
    assert still.result() == {"ok": True, "rcm_policy": "registered"}
