"""The eye boundary's row pruning: the step reach bounds every point, and pruning changes
no solution and lets no margin be crossed."""

from __future__ import annotations

import itertools
import math

import mujoco
import numpy as np

from server.ik import IkConfig, TipIK
from server.model.eye import register_eye
from server.model.robot_config import RobotConfig

CONFIG = RobotConfig()
EYE = register_eye(CONFIG)
IK = IkConfig()


class _Unbounded:
    """A reach that prunes nothing: every point past the port gets its rows."""

    def bound(self, data: mujoco.MjData, rho: float, dt: float) -> float:
        del data, rho, dt
        return math.inf


def test_step_reach_bounds_every_point_over_the_speed_box():
    """At random configurations, every vertex of the joint speed box (where a linear map's
    norm peaks) moves no boundary point, nor the shaft, farther than the bound."""
    ik = TipIK(CONFIG, IK, EYE)
    limit, data, model = ik.eye_limit, ik.configuration.data, ik.model
    rng = np.random.default_rng(11)
    w = np.array(CONFIG.max_velocity()) * 1e-3
    vertices = np.array(list(itertools.product((-1.0, 1.0), repeat=7))) * w
    jac = np.zeros((3, model.nv))
    worst = 0.0
    for _ in range(30):
        q = rng.uniform(np.array(CONFIG.lower()) * 0.9, np.array(CONFIG.upper()) * 0.9)
        ik.reset(q)
        pts = limit.points.positions(data)
        points = [(p, b) for p, b in zip(pts, limit.points.point_body, strict=True)]
        points.append((limit.shaft_point_nearest_lens(data), limit.shaft_body))
        x = data.xpos[limit.shaft_body]
        rho = max(float(np.linalg.norm(p - x)) for p, _ in points)
        reach = limit.reach.bound(data, rho, 1e-3)
        for p, body in points:
            mujoco.mj_jac(model, data, jac, None, p, body)
            moved = np.linalg.norm((jac @ ik.C) @ vertices.T, axis=0).max()
            assert moved <= reach
            worst = max(worst, moved / reach)
    assert worst > 0.3  # The bound is not vacuous.


def test_pruned_rows_never_bind_and_change_no_solution():
    """Over random goals pressing the retina and the lens, the IK with pruned rows takes the
    same steps as with every row, and every row it left out holds at its step."""
    pruned, full = TipIK(CONFIG, IK, EYE), TipIK(CONFIG, IK, EYE)
    full.eye_limit.reach = _Unbounded()  # type: ignore[assignment]
    rng = np.random.default_rng(5)
    p, d = pruned.tip_pose()
    goal = EYE.center_world + np.array([0.0, 0.0, -0.005])
    kept, checked = 0, 0
    for k in range(3000):
        if k % 40 == 0:
            u = rng.normal(size=3)
            u[2] = -abs(u[2]) - 0.5
            u /= np.linalg.norm(u)
            goal = (
                EYE.lens_center_world + rng.normal(size=3) * 0.001
                if k % 200 == 160
                else EYE.center_world + u * (EYE.retina_radius + rng.uniform(-0.0015, 0.001))
            )
            d = rng.normal(size=3)
        delta = goal - p
        n = float(np.linalg.norm(delta))
        p = p + (delta if n < 2e-5 else delta * 2e-5 / n)
        q0 = pruned.q
        full.reset(q0)
        rows = full.eye_limit.compute_qp_inequalities(full.configuration, 1e-3)
        ours = pruned.eye_limit.compute_qp_inequalities(full.configuration, 1e-3)
        r_pruned = pruned.step(p, d, 1e-3)
        r_full = full.step(p, d, 1e-3)
        assert r_pruned.ok == r_full.ok
        assert np.abs(r_pruned.q - r_full.q).max() <= 1e-9
        if not rows.inactive:
            assert rows.G is not None and rows.h is not None
            dq = (r_pruned.q - q0) @ pruned.C.T
            assert np.all(rows.G @ dq <= rows.h + 1e-9)
            checked += len(rows.h)
            kept += 0 if ours.h is None else len(ours.h)
        assert r_pruned.min_retina_depth_m >= IK.eye_margin_m - 1e-6
        assert r_pruned.min_lens_level >= 1.0 - 1e-3
    assert checked > 10 * kept > 0  # Most rows were pruned, and some were kept.
