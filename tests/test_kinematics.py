"""The seed's kinematics: MuJoCo agrees with F1..F12 and the snake chain; eye frame; Jacobians."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from server.model import kinematics as K
from server.model.eye import register_eye
from server.model.mjcf import SNAKE_BODIES, joint_map, load_model
from server.model.robot_config import RobotConfig

CONFIG = RobotConfig()


@pytest.fixture(scope="module")
def mj():
    model = load_model(CONFIG)
    return model, mujoco.MjData(model), joint_map(model)


def _random_q(rng: np.random.Generator) -> np.ndarray:
    return rng.uniform(CONFIG.lower(), CONFIG.upper())


def test_mujoco_frames_match_seed_chain(mj):
    model, data, jm = mj
    rng = np.random.default_rng(1)
    worst_p, worst_r = 0.0, 0.0
    for _ in range(200):
        q = _random_q(rng)
        data.qpos[:] = jm.to_qpos(q)
        mujoco.mj_kinematics(model, data)
        for name, T in zip(K.SHER_FRAMES, K.sher_frames(q), strict=True):
            body = data.body(name)
            worst_p = max(worst_p, float(np.abs(body.xpos - T[:3, 3]).max()))
            worst_r = max(worst_r, float(np.abs(body.xmat.reshape(3, 3) - T[:3, :3]).max()))
        T_tip = K.tip_pose(q)
        worst_p = max(worst_p, float(np.abs(data.site("tip").xpos - T_tip[:3, 3]).max()))
        R_site = data.site("tip").xmat.reshape(3, 3)
        worst_r = max(worst_r, float(np.abs(R_site - T_tip[:3, :3]).max()))
        for name, T in zip(SNAKE_BODIES, K.snake_frames(q[5], q[6])[:-1], strict=True):
            T_world = K.sher_fk(q) @ T
            worst_p = max(worst_p, float(np.abs(data.body(name).xpos - T_world[:3, 3]).max()))
        assert np.allclose(jm.from_qpos(data.qpos), q, atol=1e-12)
    assert worst_p <= 1e-6
    assert worst_r <= 1e-6


def test_mujoco_equalities_hold_at_coupled_configuration(mj):
    model, data, jm = mj
    data.qpos[:] = jm.to_qpos(_random_q(np.random.default_rng(2)))
    mujoco.mj_forward(model, data)
    eq_residual = data.efc_pos[data.efc_type == mujoco.mjtConstraint.mjCNSTR_EQUALITY]
    assert eq_residual.size == model.neq
    assert np.abs(eq_residual).max() < 1e-12


def test_sher_fk_is_the_printed_product():
    q = np.array([0.01, -0.02, 0.015, 0.2, -0.3])
    T = K.sher_fk(q)
    # At q = 0 the chain is a pure translation: the printed offsets summed.
    T0 = K.sher_fk(np.zeros(5))
    assert np.allclose(T0[:3, :3], np.eye(3))
    assert np.allclose(T0[:3, 3], [0.0, 0.62029, 0.17392], atol=1e-12)
    # The stages translate along world y (q1), x (q2), z (q3), before any rotation.
    dq = np.array([1e-3, 0, 0, 0, 0])
    assert np.allclose(K.sher_fk(q + dq)[:3, 3] - T[:3, 3], [0, 1e-3, 0])
    # The net rotation is Rot(y, q4)·Rot(x, q5): the four-bar keeps its parallelogram.
    assert np.allclose(T[:3, :3], K.rot_y(q[3]) @ K.rot_x(q[4]))


@pytest.mark.parametrize("theta", [-math.pi / 4, -0.3, 0.1, math.pi / 4])
def test_single_axis_bend_turns_tip_exactly(theta: float):
    for joint, axis in ((5, np.array([0.0, 1.0, 0.0])), (6, np.array([1.0, 0.0, 0.0]))):
        q = np.zeros(7)
        q[3], q[4] = 0.1, -0.2
        q[joint] = theta
        R_base = K.sher_fk(q)[:3, :3]
        R_tip = K.tip_pose(q)[:3, :3]
        R_rel = R_base.T @ R_tip
        rotvec = np.zeros(3)
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, R_rel.reshape(9))
        mujoco.mju_quat2Vel(rotvec, quat, 1.0)
        assert np.allclose(rotvec, theta * axis, atol=1e-12)


def test_straight_snake_tip_is_on_shaft_axis():
    q = np.array([0.0, 0.0, 0.0, 0.2, 0.1, 0.0, 0.0])
    T_base, T_tip = K.sher_fk(q), K.tip_pose(q)
    assert np.allclose(T_base[:3, :3], T_tip[:3, :3])
    local = T_base[:3, :3].T @ (T_tip[:3, 3] - T_base[:3, 3])
    assert np.allclose(local, [0, 0, 12 * (0.00145 - 0.0016) - 0.00195], atol=1e-12)


def test_eye_robot_round_trip():
    eye = register_eye(CONFIG)
    rng = np.random.default_rng(3)
    for _ in range(100):
        q_eye = np.array(
            [
                rng.uniform(-0.4, 0.4),
                rng.uniform(-0.4, 0.4),
                rng.uniform(-0.005, 0.015),
                rng.uniform(-0.7, 0.7),
                rng.uniform(-0.7, 0.7),
            ]
        )
        q = K.eye_to_robot_q(q_eye, eye.port_world)
        back, rcm = K.robot_to_eye_q(q, eye.port_world)
        assert rcm < 1e-12
        assert np.allclose(back, q_eye, atol=1e-12)
        # The eye-frame model F_rod·F_snake and the robot chain agree on the tip.
        T_eye = K.eye_fk(q_eye)
        T_world = K.tip_pose(q)
        assert np.allclose(T_eye[:3, 3] + eye.port_world, T_world[:3, 3], atol=1e-12)
        assert np.allclose(T_eye[:3, :3], T_world[:3, :3], atol=1e-12)


def _fd_jacobian(f, x: np.ndarray, eps: float = 1e-7) -> np.ndarray:
    cols = []
    for i in range(x.size):
        dx = np.zeros_like(x)
        dx[i] = eps
        cols.append((f(x + dx) - f(x - dx)) / (2 * eps))
    return np.stack(cols, axis=1)


def _pose_vector(T: np.ndarray) -> np.ndarray:
    return np.concatenate([T[:3, 3], K.tip_direction(T)])


def test_tip_jacobian_matches_finite_differences():
    rng = np.random.default_rng(4)
    for _ in range(20):
        q = _random_q(rng)
        J = K.tip_jacobian(q)
        J_fd = _fd_jacobian(lambda x: _pose_vector(K.tip_pose(x)), q)
        assert np.abs(J - J_fd).max() < 1e-7


def test_eye_jacobian_matches_finite_differences():
    rng = np.random.default_rng(5)
    for _ in range(20):
        q_eye = rng.uniform([-0.4, -0.4, 0.0, -0.7, -0.7], [0.4, 0.4, 0.015, 0.7, 0.7])
        J = K.eye_jacobian(q_eye)
        assert J.shape == (6, 5)
        J_fd = _fd_jacobian(lambda x: _pose_vector(K.eye_fk(x)), q_eye)
        assert np.abs(J - J_fd).max() < 1e-7


def test_eye_geometry_as_configured():
    eye = register_eye(CONFIG)
    cfg = CONFIG.eye
    # The port lies inside the wall, on the home shaft line, 4 mm (arc) behind the limbus.
    r_port = np.linalg.norm(eye.port_world - eye.center_world)
    assert cfg.inner_radius_m < r_port < cfg.outer_radius_m
    T_home = K.sher_fk(np.zeros(5))
    _, rcm = K.robot_to_eye_q(np.zeros(7), eye.port_world)
    assert rcm < 1e-9
    optical = eye.R_world_anat @ [0.0, 0.0, 1.0]
    port_dir = (eye.port_world - eye.center_world) / r_port
    arc_from_axis = math.acos(float(optical @ port_dir)) * cfg.outer_radius_m
    limbus_arc = math.asin(cfg.limbus_radius_m / cfg.outer_radius_m) * cfg.outer_radius_m
    assert arc_from_axis - limbus_arc == pytest.approx(cfg.port_behind_limbus_m, abs=1e-9)
    # Home tip just inside the retina, snake base still outside the globe's inner wall.
    p_tip = K.tip_pose(np.zeros(7))[:3, 3]
    assert eye.retina_depth(p_tip) == pytest.approx(cfg.home_tip_depth_m, abs=1e-9)
    assert np.linalg.norm(T_home[:3, 3] - eye.center_world) > cfg.inner_radius_m
    # Retina radius and the lens keep-out.
    assert cfg.retina_radius_m == pytest.approx(0.01075)
    assert eye.lens_level(eye.lens_center_world) == 0.0
    edge = eye.lens_center_world + eye.R_world_anat @ [0, 0, cfg.lens_semi_axes_m[2]]
    assert eye.lens_level(edge) < 1.0  # Inside the keep-out, thanks to the margin.
    assert eye.lens_level(eye.center_world) > 1.0


def test_bad_input_raises_value_error_naming_argument():
    with pytest.raises(ValueError, match="q must"):
        K.tip_pose(np.zeros(6))
    with pytest.raises(ValueError, match="q must"):
        K.tip_pose([0, 0, 0, float("nan"), 0, 0, 0])
    with pytest.raises(ValueError, match="q_eye"):
        K.eye_fk([0, 0, 0, 0])
    with pytest.raises(ValueError, match="p_world_port"):
        K.robot_to_eye_q(np.zeros(7), [0, float("inf"), 0])


def test_out_of_range_joints_are_reported_not_clipped():
    q = np.zeros(7)
    q[5] = math.radians(50)
    assert K.check_joint_range(q, CONFIG) == ["q6"]
    assert K.tip_pose(q)[:3, 3] is not None
