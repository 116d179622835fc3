"""Eye boundary: the tip and the snake stay inside the retina and out of the lens."""

from __future__ import annotations

import math

import mink
import mujoco
import numpy as np
from mink.limits.limit import Constraint

from server.eye import EyeGeometry
from server.ik.config import IkConfig
from server.ik.point_jacobians import PointSet
from server.model import SNAKE_BODIES

SHAFT_BODY = "1_2"


def boundary_points(model: mujoco.MjModel) -> PointSet:
    """The snake base, the distal end of every snake link and the tool tip.

    Each link is straight between consecutive points and the retina sphere is convex, so
    points inside keep the whole snake inside. (The first half-transform of each pair is
    a virtual rolling centre 1.45 mm up the link, not a point of the tool's surface.)
    """
    return PointSet(model, [SHAFT_BODY, *SNAKE_BODIES[1::2]], tip_site="tip")


class EyeBoundaryLimit(mink.Limit):
    r"""Linearised eye boundary, in per-step displacement units.

    Retina: for every point p past the port, with depth :math:`d = R - |p - c|` inside the
    retina sphere, require :math:`d + \nabla d \cdot J \Delta q \ge m` with margin m:

    .. math:: n^T J \Delta q \le d - m, \qquad n = (p - c)/|p - c|.

    Lens: with the keep-out level :math:`\ell(p) = |D^{-1} R^T (p - c_L)|` (≥ 1 outside
    the grown ellipsoid), require :math:`-\nabla\ell^T J \Delta q \le \ell - 1` for the tip,
    the snake and the shaft point nearest the lens. Unlike ``CollisionAvoidanceLimit``
    there is no division by dt and no gain: h is the distance itself, so a step may reach
    but never cross the margin (to first order). Rows are added only for points near a
    boundary (``boundary_activation_m``, ``lens_activation``).
    """

    def __init__(self, model: mujoco.MjModel, eye: EyeGeometry, config: IkConfig):
        self.model = model
        self.eye = eye
        self.config = config
        self.points = boundary_points(model)
        self.shaft_body = model.body(SHAFT_BODY).id
        self.set_eye(eye)
        self.last_min_depth = math.inf
        self.last_min_lens_level = math.inf
        self._shaft_jac = np.zeros((3, model.nv))

    def set_eye(self, eye: EyeGeometry) -> None:
        """Put the boundary at another pose of the eye (the RCM policy's estimate)."""
        self.eye = eye
        # Lens coordinates u = (p - c_L) @ M (EyeGeometry.lens_metric); level = |u|.
        self._lens_M = eye.lens_metric()
        self._lens_Q = self._lens_M @ self._lens_M.T

    def shaft_point_nearest_lens(self, data: mujoco.MjData) -> np.ndarray:
        """The point of the shaft (port to "1_2") nearest the lens, in the lens metric."""
        z = data.xmat[self.shaft_body, 2::3]  # The body's z axis (column 2 of xmat).
        p0 = data.xpos[self.shaft_body]
        # In lens coordinates a = (p0 - c_L) @ M, b = z @ M: a·b and b·b through Q = M Mᵀ.
        Qz = self._lens_Q @ z
        bb = float(z @ Qz)
        length = max(0.0, float(z @ (self.eye.port_world - p0)))
        ab = float((p0 - self.eye.lens_center_world) @ Qz)
        s = min(max(-ab / bb, 0.0), length) if bb > 1e-18 else 0.0
        return p0 + s * z

    def compute_qp_inequalities(self, configuration: mink.Configuration, dt: float) -> Constraint:
        del dt
        data = configuration.data
        cfg = self.config
        eye = self.eye
        pts = self.points.positions(data)
        shaft_dir = -data.xmat[self.shaft_body].reshape(3, 3)[:, 2]
        past_port = (pts - eye.port_world) @ shaft_dir > cfg.port_exempt_m
        rel = pts - eye.center_world
        radius = np.sqrt(np.vecdot(rel, rel))
        depth = np.where(past_port, eye.retina_radius - radius, math.inf)
        self.last_min_depth = float(depth.min())
        retina = depth - cfg.eye_margin_m < cfg.boundary_activation_m
        shaft_pt = self.shaft_point_nearest_lens(data)
        u = (pts - eye.lens_center_world) @ self._lens_M
        levels = np.sqrt(np.vecdot(u, u))
        u_shaft = (shaft_pt - eye.lens_center_world) @ self._lens_M
        level_shaft = math.sqrt(float(u_shaft @ u_shaft))
        self.last_min_lens_level = min(float(levels.min()), level_shaft)
        lens = levels < cfg.lens_activation
        lens_shaft = level_shaft < cfg.lens_activation
        need = np.flatnonzero(retina | lens)
        if need.size == 0 and not lens_shaft:
            return Constraint()
        J = self.points.jacobians(data, pts, need)
        G: list[np.ndarray] = []
        h: list[np.ndarray] = []
        r_sel = retina[need]
        if r_sel.any():
            i = need[r_sel]
            normals = rel[i] / radius[i, None]
            G.append(np.vecmat(normals, J[r_sel]))
            h.append(depth[i] - cfg.eye_margin_m)
        l_sel = lens[need]
        if l_sel.any():
            i = need[l_sel]
            grads = (u[i] / levels[i, None]) @ self._lens_M.T
            G.append(-np.vecmat(grads, J[l_sel]))
            h.append(levels[i] - 1.0)
        if lens_shaft:
            mujoco.mj_jac(self.model, data, self._shaft_jac, None, shaft_pt, self.shaft_body)
            grad = self._lens_M @ u_shaft / level_shaft
            G.append(-(grad @ self._shaft_jac)[None, :])
            h.append(np.array([level_shaft - 1.0]))
        if len(G) == 1:
            return Constraint(G=G[0], h=h[0])
        return Constraint(G=np.vstack(G), h=np.concatenate(h))
