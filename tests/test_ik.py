"""The constrained IK: tasks against finite differences, and limits that really bind."""

from __future__ import annotations

import math

import mink
import numpy as np
import pytest

from server.ik import GoalShaper, IkConfig, RcmTask, TipIK
from server.model.eye import register_eye
from server.model.kinematics import TOOL_AXIS
from server.model.mjcf import EYE_JOINTS, joint_map, load_model
from server.model.robot_config import RobotConfig

CONFIG = RobotConfig()
EYE = register_eye(CONFIG)
IK = IkConfig()


@pytest.fixture()
def ik() -> TipIK:
    return TipIK(CONFIG, IK, EYE)


def _random_qpos(rng: np.random.Generator, model) -> np.ndarray:
    jm = joint_map(model)
    return jm.to_qpos(rng.uniform(np.array(CONFIG.lower()) * 0.8, np.array(CONFIG.upper()) * 0.8))


def test_rcm_jacobian_matches_finite_differences():
    model = load_model(CONFIG)
    conf = mink.Configuration(model)
    task = RcmTask("snake_base", EYE.port_world)
    rng = np.random.default_rng(0)
    for _ in range(10):
        q = _random_qpos(rng, model)
        conf.update(q)
        r, J = task.offset_and_jacobian(conf)
        J_fd = np.zeros_like(J)
        for i in range(model.nv):
            dq = np.zeros(model.nv)
            dq[i] = 1e-7
            conf.update(q + dq)
            rp = task.offset_and_jacobian(conf)[0]
            conf.update(q - dq)
            rm = task.offset_and_jacobian(conf)[0]
            J_fd[:, i] = (rp - rm) / 2e-7
        assert np.abs(J - J_fd).max() < 1e-6
        conf.update(q)
        assert task.compute_error(conf) == pytest.approx(r[:2])


def test_coupling_matrix_spans_the_mujoco_equalities():
    """The IK eliminates the coupling (qpos = C q): C must lie in the null space of
    MuJoCo's own equality constraints, and they must see any motion off it."""
    model = load_model(CONFIG)
    jm = joint_map(model)
    conf = mink.Configuration(model)
    equality = mink.EqualityConstraintTask(model, cost=1.0)
    conf.update(jm.to_qpos(np.random.default_rng(1).uniform(-0.3, 0.3, 7) * 0.1))
    assert np.abs(equality.compute_error(conf)).max() < 1e-12
    J = equality.compute_jacobian(conf)
    n_eye = len(EYE_JOINTS)  # The globe's hinges: neither coupled nor commanded.
    assert J.shape == (model.neq, model.nv) and model.neq == model.nv - 7 - n_eye
    assert np.abs(J @ jm.C).max() < 1e-12
    assert np.linalg.matrix_rank(np.vstack([J, jm.C.T])) == model.nv - n_eye
    q = conf.q.copy()
    q[10] += 1e-3  # One hinge moved alone.
    conf.update(q)
    assert np.abs(equality.compute_error(conf)).max() > 1e-4


def _worst_case_run(ik: TipIK, goals: list[np.ndarray], dirs: np.ndarray, ticks: int):
    """Approach each raw goal (no goal shaping) at ≤ 20 µm per tick, tracking the worst
    margin, lens level, RCM error, joint speed and range over every tick."""
    vmax = np.array(CONFIG.max_velocity())
    lo, hi = np.array(CONFIG.lower()), np.array(CONFIG.upper())
    worst = {"depth": math.inf, "lens": math.inf, "rcm": 0.0, "vel": 0.0, "range": -math.inf}
    bent_shallow = 0.0
    p, _ = ik.tip_pose()
    q_prev = ik.q
    for goal, d in zip(goals, dirs, strict=True):
        for _ in range(ticks):
            delta = goal - p
            n = float(np.linalg.norm(delta))
            p = p + (delta if n < 2e-5 else delta * 2e-5 / n)
            r = ik.step(p, d, 1e-3)
            q = r.q
            worst["depth"] = min(worst["depth"], r.min_retina_depth_m)
            worst["lens"] = min(worst["lens"], r.min_lens_level)
            worst["rcm"] = max(worst["rcm"], r.rcm_err_m)
            worst["vel"] = max(worst["vel"], float(np.max(np.abs(q - q_prev) / (vmax * 1e-3))))
            worst["range"] = max(worst["range"], float(np.max(np.maximum(q - hi, lo - q))))
            if r.dist_m < IK.bend_depth_m:
                bent_shallow = max(bent_shallow, float(np.abs(q[5:]).max()))
            q_prev = q
        p, _ = ik.tip_pose()
    return worst, bent_shallow


def test_constraints_bind_over_random_goals(ik: TipIK):
    """1000 raw goals wandering over the back of the eye at radii from 1.5 mm inside to
    1 mm beyond the retina, every sixth one inside the lens keep-out, with random
    directions (many need more than the snake's 45°)."""
    rng = np.random.default_rng(7)
    goals, u = [], np.array([0.0, 0.0, -1.0])
    for k in range(1000):
        u = u + 0.08 * rng.normal(size=3)
        u[2] = min(u[2], -0.3)
        u /= np.linalg.norm(u)
        if k % 6 == 5:
            goals.append(EYE.lens_center_world + rng.normal(size=3) * 0.001)
        else:
            goals.append(EYE.center_world + u * (EYE.retina_radius + rng.uniform(-0.0015, 0.001)))
    dirs = rng.normal(size=(len(goals), 3))
    ik_start = [EYE.center_world + np.array([0.0, 0.0, -0.005])]
    _worst_case_run(ik, ik_start, np.array([[0.0, 0.0, -1.0]]), 1500)
    worst, bent_shallow = _worst_case_run(ik, goals, dirs, 40)
    margin = IK.eye_margin_m
    assert worst["depth"] >= margin - 1e-6, worst
    assert worst["lens"] >= 1.0 - 1e-3, worst
    assert worst["rcm"] <= 1e-6, worst
    assert worst["vel"] <= 1.0 + 1e-6, worst
    assert worst["range"] <= 1e-7, worst
    assert bent_shallow < 1e-6
    # The limits really were pressed.
    outside = sum(EYE.retina_depth(g) < margin for g in goals)
    assert outside > 200
    assert worst["depth"] < margin + 2e-5, worst
    assert worst["lens"] < 1.0 + 2e-2, worst


def test_unreachable_direction_gets_the_best_reachable(ik: TipIK):
    shaper = GoalShaper(EYE, IK.shaping)
    p_goal = EYE.center_eye + np.array([0.0, 0.0, -0.004])
    # Pointing sideways (along y, clear of the lens) by 80° needs more than the 45° bend.
    requested = np.array([0.0, 1.0, -0.18])
    target_p, target_d, mods = shaper.constrain(p_goal, requested / np.linalg.norm(requested))
    assert "reach" in mods
    shaft = shaper.shaft_axis(target_p, target_d)
    assert math.degrees(math.acos(float(shaft @ target_d))) <= 45.0 + 1e-6
    p, d = ik.tip_pose()
    shaper.reset(EYE.world_to_eye(p), d)
    shaper.set_max_speed(20.0)
    for _ in range(4000):
        g = shaper.shape(p_goal, requested, 1e-3)
        r = ik.step(EYE.eye_to_world(g.p_eye), g.dir, 1e-3)
    tip_p, tip_d = ik.tip_pose()
    assert np.linalg.norm(tip_p - EYE.eye_to_world(target_p)) < 2e-5
    # The IK reaches the best reachable direction closely, not the requested one.
    assert math.degrees(math.acos(float(np.clip(tip_d @ target_d, -1, 1)))) < 0.5
    assert math.degrees(math.acos(float(tip_d @ (requested / np.linalg.norm(requested))))) > 20
    assert r.ok


@pytest.mark.parametrize("bad", [[math.nan, 0, 0], [0, math.inf, 0]])
def test_non_finite_goal_holds_still_with_guard(ik: TipIK, bad):
    q0 = ik.q
    r = ik.step(np.array(bad, dtype=float), np.array([0, 0, -1.0]), 1e-3)
    assert not r.ok and r.guard is not None and "invalid goal" in r.guard
    assert np.array_equal(r.q, q0)
    r = ik.step(EYE.center_world, np.zeros(3), 1e-3)
    assert not r.ok and np.array_equal(r.q, q0)


def test_infeasible_problem_holds_still_with_guard(ik: TipIK):
    # A port 5 mm away cannot be met within one tick's joint speeds: the QP is infeasible.
    p, d = ik.tip_pose()
    q0 = ik.q
    ik.rcm_task.p_world_port = EYE.port_world + np.array([0.005, 0.0, 0.0])
    r = ik.step(p, d, 1e-3)
    assert not r.ok and r.guard is not None
    assert np.array_equal(r.q, q0)


def test_tool_axis_is_minus_z():
    assert np.array_equal(TOOL_AXIS, [0.0, 0.0, -1.0])


def test_commanded_joint_bounds_equal_mink_limits_after_the_reduction():
    from server.ik.joint_limit import CommandedJointLimit
    from server.ik.solver import velocity_limits

    model = load_model(CONFIG)
    jm = joint_map(model)
    conf = mink.Configuration(model)
    limits = [
        mink.ConfigurationLimit(model),
        mink.VelocityLimit(model, velocity_limits(CONFIG, model)),
    ]
    ours = CommandedJointLimit(CONFIG)
    rng = np.random.default_rng(3)
    for _ in range(20):
        q = rng.uniform(CONFIG.lower(), CONFIG.upper())
        conf.update(jm.to_qpos(q))
        G = np.vstack([lim.compute_qp_inequalities(conf, 1e-3).G for lim in limits]) @ jm.C
        h = np.concatenate([lim.compute_qp_inequalities(conf, 1e-3).h for lim in limits])
        lb, ub = ours.bounds(q, 1e-3)
        # Every mink row, reduced, is implied by our bounds, and each bound is attained.
        for row, hi in zip(G, h, strict=True):
            i = int(np.argmax(np.abs(row)))
            g = row[i]
            assert np.count_nonzero(np.abs(row) > 1e-12) == 1
            assert (ub[i] <= hi / g + 1e-12) if g > 0 else (lb[i] >= hi / g - 1e-12)
        for i in range(7):
            ups = [hi / r[i] for r, hi in zip(G, h, strict=True) if r[i] > 1e-12]
            los = [hi / r[i] for r, hi in zip(G, h, strict=True) if r[i] < -1e-12]
            assert ub[i] == pytest.approx(min(ups), abs=1e-12)
            assert lb[i] == pytest.approx(max(los), abs=1e-12)


def test_a_straight_snake_retracts_toward_a_goal_it_cannot_point_at():
    """Shallow, the snake may not bend; a tilted goal direction once left a 1e-8 rad bend
    that forbade retraction, and the tip stayed 0.16 mm deeper than its goal for good."""
    from server.loop import ControlLoop

    loop = ControlLoop()
    # The state a stopped "line" trajectory left (from a server run): 0.16 mm too deep.
    q = np.array([4.0e-05, -1.5e-07, -3.3988e-03, -1.5e-06, -3.878e-04, -1.8e-10, -8.4e-09])
    loop.sim.reset(q)
    loop.arm.ik.reset(q)
    loop.arm.q_cmd = q.copy()
    tilted = np.array([0.00075, -0.19617, -0.98057])
    loop.commands.set_goal([0.0, 0.0, -5.0], tilted / np.linalg.norm(tilted))
    loop.step(3000)
    p_eye_mm = loop.eye.world_to_eye(loop.sim.tip()[0]) * 1e3
    assert np.linalg.norm(p_eye_mm - [0.0, 0.0, -5.0]) < 0.01
    bend = np.abs(loop.sim.q()[5:7])
    assert (
        bend.max() <= 2.0 * loop.arm.ik.ik.straight_tol_rad
    )  # Straight, as far as retraction goes.
