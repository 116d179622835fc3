"""The compiled core (``server/kernels/``) against mink and the equations it implements.

The IK's QP, as the kernels assemble it, is rebuilt at 1,200 reachable states from mink's
own ``compute_qp_objective`` (the tip tasks, ``AxisAlignTask``, ``DampingTask``) and from
this file's plain-numpy form of the RCM, insertion, joint and eye-boundary rows
(docs/kinematics.md, the limits' docstrings). The states come from a goal wandering over
the back of the eye, pressing the retina and the lens, with the eye turned in half of
them. Run under ``NUMBA_DISABLE_JIT=1`` too (``make test``): the same code as Python.
"""

from __future__ import annotations

import os
import sys
import types

import daqp
import mink
import mujoco
import numpy as np
import pytest

import server.kernels as kernels
from server.ik import IkConfig, TipIK
from server.ik.tip_tasks import TipPositionTask
from server.model.eye import EyeFrame, EyeGeometry, register_eye, rotation_from_gimbal
from server.model.kinematics import TOOL_AXIS
from server.model.robot_config import RobotConfig

CONFIG = RobotConfig()
EYE = register_eye(CONFIG)
IK = IkConfig()
DT = 1e-3
STATES = 1200
JIT = os.environ.get("NUMBA_DISABLE_JIT", "0") in ("", "0")


def _set_eye(ik: TipIK, eye: EyeGeometry) -> None:
    ik.eye_limit.set_eye(eye)
    ik.rcm_task.p_world_port = eye.port_world


def _states() -> list[tuple[np.ndarray, np.ndarray, np.ndarray, EyeGeometry]]:
    """(q, goal, direction, eye) along a goal wandering near the retina and into the lens
    keep-out, then backing out toward the port; the eye turning (its port with it) toward a
    new pose of up to 8° every 200 ticks, at 10°/s, and the RCM following it."""
    rng = np.random.default_rng(5)
    ik = TipIK(CONFIG, IK, EYE)
    for depth in (0.005, EYE.retina_radius - 0.0003):
        for _ in range(1500):
            ik.step(EYE.center_world + np.array([0.0, 0.0, -depth]), [0.0, 0.0, -1.0], DT)
    out = []
    u, eye = np.array([0.0, 0.0, -1.0]), EYE
    angles, target = np.zeros(3), np.zeros(3)
    for k in range(STATES):
        if k % 200 == 0:
            target = rng.uniform(-8.0, 8.0, size=3) * (np.pi / 180.0)
        angles += np.clip(target - angles, -1e-2 * DT * 17.5, 1e-2 * DT * 17.5)
        eye = EyeFrame(EYE, rotation_from_gimbal(angles)).geometry()
        _set_eye(ik, eye)
        if k % 10 == 0:
            u = u + 0.05 * rng.normal(size=3)
            u[2] = min(u[2], -0.3)
            u /= np.linalg.norm(u)
        direction = rng.normal(size=3)
        if k >= STATES - 400:  # Straight back out toward the port: the snake not yet inside.
            inward = eye.center_world - eye.port_world
            goal = eye.port_world + 0.0015 * inward / np.linalg.norm(inward)
            direction = inward + 0.05 * direction
        elif k % 300 >= 250:
            goal = eye.lens_center_world + rng.normal(size=3) * 0.001
        else:
            goal = eye.center_world + u * (eye.retina_radius + rng.uniform(-0.0015, 0.001))
        out.append((ik.q, goal, direction, eye))
        ik.step(goal, direction, DT)
    return out


def _reference_objective(ik: TipIK) -> tuple[np.ndarray, np.ndarray]:
    """H, c from mink's tasks on the full model, reduced by C, plus the constant LM term."""
    conf, C = ik.configuration, ik.C
    pos = TipPositionTask("tip", cost=IK.position_cost)
    pos.target = ik.position_task.target
    axis = mink.AxisAlignTask("tip", "site", axis=TOOL_AXIS, cost=IK.direction_cost)
    assert ik.direction_task.target is not None
    axis.set_target(ik.direction_task.target)
    damping = mink.DampingTask(ik.model, cost=IK.damping_cost)
    objectives = [t.compute_qp_objective(conf) for t in (pos, axis, damping)]
    H = C.T @ sum(o.H for o in objectives) @ C + IK.lm_damping * np.eye(7)
    c = C.T @ sum(o.c for o in objectives)
    return H, c


def _jac_site(ik: TipIK, name: str) -> tuple[np.ndarray, np.ndarray]:
    jv, jw = np.zeros((3, ik.model.nv)), np.zeros((3, ik.model.nv))
    mujoco.mj_jacSite(ik.model, ik.configuration.data, jv, jw, ik.model.site(name).id)
    return jv, jw


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _reference_rcm(ik: TipIK, port: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """r = Rᵀ(port - p) in the shaft frame and ṙ's Jacobian [r]ₓRᵀJ_ω - RᵀJ_v, times C."""
    data, site = ik.configuration.data, ik.model.site("snake_base").id
    R, p = data.site_xmat[site].reshape(3, 3), data.site_xpos[site]
    r = R.T @ (port - p)
    jv, jw = _jac_site(ik, "snake_base")
    return r, (_skew(r) @ R.T @ jw - R.T @ jv) @ ik.C


def _reference_insertion(q: np.ndarray, dist: float, J_dist: np.ndarray):
    """|q_s| ≤ k (dist - d_b) linearised, or (shallow) bends only toward straight."""
    k, d_b, tol = IK.bend_per_depth_rad_m, IK.bend_depth_m, IK.straight_tol_rad
    E = np.zeros((4, 7))
    E[0, 5], E[1, 5], E[2, 6], E[3, 6] = 1.0, -1.0, 1.0, -1.0
    q_pm = E @ q
    if dist >= d_b:
        return E - k * J_dist, k * (dist - d_b) - q_pm
    h = np.maximum(tol - q_pm, 0.0)
    if max(abs(q[5]), abs(q[6])) > 2.0 * tol:
        return np.vstack([E, -J_dist]), np.append(h, 0.0)
    return E, h


def _reference_eye_rows(ik: TipIK, eye: EyeGeometry, reach: float):
    """Retina rows n·J C ≤ d - m (n the outward normal) and lens rows -∇ℓ·J C ≤ ℓ - 1
    for the points a step of ``reach`` could take across, in the limit's order."""
    model, data, lim = ik.model, ik.configuration.data, ik.eye_limit
    bodies = lim.points.point_body
    pts = [data.xpos[b].copy() for b in lim.points.body_ids] + [
        data.site_xpos[model.site("tip").id].copy()
    ]
    x = data.xpos[lim.shaft_body]
    z = data.xmat[lim.shaft_body].reshape(3, 3)[:, 2]
    M = eye.lens_metric()
    # The shaft point nearest the lens: p = x + s z, s in [0, |port - x|·z].
    a, b = (x - eye.lens_center_world) @ M, z @ M
    length = max(0.0, float(z @ (eye.port_world - x)))
    s = float(np.clip(-(a @ b) / (b @ b), 0.0, length))
    shaft = x + s * z
    margin = IK.eye_margin_m
    grads, h, where = [], [], []
    for p, body in zip(pts, bodies, strict=True):
        in_wall = (p - eye.port_world) @ z >= -IK.port_exempt_m
        depth = eye.retina_radius - np.linalg.norm(p - eye.center_world)
        if not in_wall and depth <= margin + reach:
            grads.append((p - eye.center_world) / np.linalg.norm(p - eye.center_world))
            h.append(depth - margin)
            where.append((p, body))
    n_retina = len(h)
    shaft_row = False
    for p, body in [*zip(pts, bodies, strict=True), (shaft, lim.shaft_body)]:
        u = (p - eye.lens_center_world) @ M
        level = np.linalg.norm(u)
        if level <= 1.0 + np.linalg.norm(M) * reach:
            grads.append(-M @ u / level)
            h.append(level - 1.0)
            where.append((p, body))
            shaft_row = p is shaft
    rows = []
    for g, (p, body) in zip(grads, where, strict=True):
        J = np.zeros((3, model.nv))
        mujoco.mj_jac(model, data, J, None, p, body)
        rows.append(g @ J @ ik.C)
    return np.array(rows).reshape(-1, 7), np.array(h), n_retina, shaft_row


def _reference_bounds(ik: TipIK, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    lim, v = ik.joint_limit, np.array(CONFIG.max_velocity()) * DT
    lo = np.minimum(lim.lower_keep - q, np.maximum(lim.lower - q, 0.0))
    hi = np.maximum(lim.upper_keep - q, np.minimum(lim.upper - q, 0.0))
    return np.maximum(lo, -v), np.minimum(hi, v)


def _close(ours: np.ndarray, ref: np.ndarray, what: str, state: int) -> float:
    """The error relative to the reference's scale; fails over 1e-9."""
    assert ours.shape == ref.shape, (what, state, ours.shape, ref.shape)
    if ours.size == 0:
        return 0.0
    err = float(np.max(np.abs(ours - ref)) / max(1.0, float(np.max(np.abs(ref)))))
    assert err <= 1e-9, (what, state, err)
    return err


def _daqp(H, c, G, h, A, b, lb, ub) -> np.ndarray | None:
    """The step daqp returns, as ``TipIK`` calls it; None when it finds none."""
    m = len(h)
    upper = np.concatenate([ub, h, b])
    lower = np.concatenate([lb, np.full(m, -1e30), b])
    sense = np.concatenate([np.zeros(7 + m, dtype=np.intc), np.full(len(b), 5, dtype=np.intc)])
    x, _, exitflag, _ = daqp.solve(H, c, np.vstack([G, A]), upper, lower, sense, primal_tol=1e-10)
    return np.asarray(x) if exitflag > 0 else None


def test_the_compiled_qp_equals_minks_at_reachable_states():
    ik = TipIK(CONFIG, IK, EYE, joint_margin=np.array([0.02] * 5 + [0.0] * 2))
    worst: dict[str, float] = {}
    rows_seen = {"retina": 0, "lens": 0, "shaft lens": 0, "shallow": 0}
    step_err, solved = 0.0, 0
    for i, (q, goal, direction, eye) in enumerate(_states()):
        _set_eye(ik, eye)
        ik.reset(q)
        ik.position_task.target = goal
        ik.direction_task.target = ik._direction_step(direction / np.linalg.norm(direction))
        qp, rcm_err = ik._qp(DT)
        H, c = _reference_objective(ik)
        r, J_rcm = _reference_rcm(ik, eye.port_world)
        G_ins, h_ins = _reference_insertion(q, float(r[2]), J_rcm[2])
        G_eye, h_eye, n_retina, shaft_row = _reference_eye_rows(ik, eye, ik.eye_limit.last_reach_m)
        G, h = np.vstack([G_ins, G_eye]), np.concatenate([h_ins, h_eye])
        A, b = J_rcm[:2], -ik.rcm_task.gain * r[:2]
        lb, ub = _reference_bounds(ik, q)
        for what, ours, ref in [
            ("H", qp.H, H), ("c", qp.c, c), ("G", qp.G, G), ("h", qp.h, h),
            ("A", qp.A, A), ("b", qp.b, b), ("lb", qp.lb, lb), ("ub", qp.ub, ub),
            ("rcm error", np.array(rcm_err), np.hypot(r[0], r[1])),
        ]:  # fmt: skip
            worst[what] = max(worst.get(what, 0.0), _close(ours, ref, what, i))
        rows_seen["retina"] += int(n_retina > 0)
        rows_seen["lens"] += int(len(h_eye) > n_retina)
        rows_seen["shaft lens"] += int(shaft_row)
        rows_seen["shallow"] += int(r[2] < IK.bend_depth_m)
        x_ref = _daqp(H, c, G, h, A, b, lb, ub)
        x = _daqp(qp.H, qp.c, qp.G, qp.h, qp.A, qp.b, qp.lb, qp.ub)
        assert (x is None) == (x_ref is None), i
        if x is not None and x_ref is not None:
            solved += 1
            scale = max(float(np.max(np.abs(x_ref))), 1e-9)
            step_err = max(step_err, float(np.max(np.abs(x - x_ref))) / scale)
    assert step_err <= 1e-9, step_err
    assert solved > STATES // 2, solved
    print(f"worst relative errors {worst}, step {step_err:.2e} over {solved} solved, {rows_seen}")
    # The states pressed what they were meant to: the retina, the lens (the snake's points
    # and the shaft's), and a snake not yet past the insertion depth.
    assert rows_seen["retina"] > STATES // 4, rows_seen
    assert rows_seen["lens"] > STATES // 10, rows_seen
    assert rows_seen["shaft lens"] > STATES // 10, rows_seen
    assert rows_seen["shallow"] > 20, rows_seen


def test_every_kernel_is_compiled_before_use_and_never_again():
    """Typed signatures compile at import (or load numba's cache) and turn compiling off:
    a call with other types is refused, never compiled inside a tick. Under
    ``NUMBA_DISABLE_JIT=1`` every kernel is instead the plain Python function it is
    written as (the same code, run by the interpreter)."""
    assert len(kernels.KERNELS) >= 10
    if not JIT:
        for k in kernels.KERNELS:
            assert isinstance(k, types.FunctionType), k
        assert "plain Python" in kernels.summary()
        return
    for k in kernels.KERNELS:
        assert k.signatures, k
        assert not k._can_compile, k  # numba's flag, cleared by explicit signatures.
    f32, f64 = np.zeros(7, dtype=np.float32), np.zeros(7)
    with pytest.raises(TypeError, match="No matching definition"):
        kernels.qp.joint_bounds(f32, f32, f32, f32, f32, f32, True, f64, f64)


def _mode_runs():
    """(name, set-up) of each mode the loop ticks in: each set-up takes a fresh loop and
    returns a per-tick hook (or None)."""
    from haptics_bridge.devices.sim import SimOmni, SimOmniConfig, parse_button_schedule
    from tests.conftest import offer_device_pose

    def hold(loop):
        return None

    def gizmo(loop):
        loop.commands.set_goal([0.5, 1.0, -9.0], [0.1, 0.2, -1.0])

    def trajectory(loop):
        loop.commands.start_trajectory("circle")

    def omni(loop):
        loop.commands.set_mode("omni")
        loop.offer_liveliness(True)
        device = SimOmni(
            SimOmniConfig(motion="circle", buttons=parse_button_schedule("clutch:0.1-0.2"))
        )
        seq = iter(range(10**9))
        return lambda: offer_device_pose(loop, device, next(seq))

    def estop(loop):
        loop.commands.set_goal([0.5, 1.0, -9.0])
        loop.step(200)
        loop.commands.estop("test")

    def eye_adaptive_vessel(loop):
        loop.commands.call("eye/motion", {"motion": "drift"})
        loop.commands.call("rcm/policy", {"policy": "adaptive"})
        loop.commands.call("task/start", {})

    return [hold, gizmo, trajectory, omni, estop, eye_adaptive_vessel]


REACHED = {
    "hold": lambda s: s.mode == "hold" and s.safety.state.name == "NORMAL",
    "gizmo": lambda s: s.mode == "gizmo",
    "trajectory": lambda s: s.trajectory == "circle",
    "omni": lambda s: s.mode == "omni" and s.engaged,
    "estop": lambda s: s.safety.state.name == "ESTOP",
    "eye_adaptive_vessel": lambda s: (
        s.eye_motion == "drift" and s.rcm_policy == "adaptive" and s.task_active
    ),
}
"""What each run must have reached, so that its ticks ran the mode's code."""


def _dispatchers() -> dict[str, int]:
    """Every numba dispatcher a module of ``server`` holds, with its signatures' count: a
    kernel made without ``server.kernels.jit.kernel`` (lazily compiled) shows here too."""
    from numba.core.registry import CPUDispatcher

    return {
        f"{name}.{attr}": len(value.signatures)
        for name, module in list(sys.modules.items())
        if name.startswith("server.")
        for attr, value in list(vars(module).items())
        if isinstance(value, CPUDispatcher)
    }


@pytest.mark.parametrize("setup", _mode_runs(), ids=lambda f: f.__name__)
def test_a_thousand_ticks_in_each_mode_compile_nothing(setup):
    """No kernel is handed arguments it was not compiled for (that would be a TypeError out
    of the tick), and no dispatcher in ``server`` gains a signature, in any mode."""
    from server.loop import ControlLoop

    loop = ControlLoop()
    before = _dispatchers()
    if JIT:
        assert len(before) >= len(kernels.KERNELS), before
    hook = setup(loop)
    for _ in range(1000):
        if hook is not None:
            hook()
        loop.step(1)
    assert _dispatchers() == before
    assert REACHED[setup.__name__](loop.snapshot), loop.snapshot
