"""Eye boundary: the tip and the snake stay inside the retina and out of the lens."""

from __future__ import annotations

import math

import mink
import mujoco
import numpy as np
import numpy.typing as npt
from mink.limits.limit import Constraint

from server.ik.ik_config import IkConfig
from server.ik.point_jacobians import PointSet
from server.ik.step_reach import StepReach
from server.model.eye import EyeGeometry
from server.model.mjcf import SNAKE_BODIES

SHAFT_BODY = "1_2"

Vec3 = tuple[float, float, float]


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
    but never cross the margin (to first order).

    Only rows that some allowed step could violate are added. ``StepReach`` bounds every
    point's displacement :math:`|J C \Delta q| \le r` over the joint speed box (all
    points lie within :math:`\rho` of the shaft body's origin); a row :math:`g^T J
    \Delta q \le h` with :math:`h > |g|\, r` then holds for every such step, and dropping
    it leaves the feasible set, hence the solution, unchanged. :math:`|n| = 1`, and
    :math:`|\nabla\ell| = |M u| / \ell \le \|M\|_2 \le \|M\|_F`.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        eye: EyeGeometry,
        config: IkConfig,
        *,
        C: np.ndarray,
        max_velocity: npt.ArrayLike,
    ):
        """``C`` (qpos = C q) and ``max_velocity`` (of q) define the joint speed box."""
        self.model = model
        self.eye = eye
        self.config = config
        self.points = boundary_points(model)
        self.shaft_body = model.body(SHAFT_BODY).id
        self.reach = StepReach(
            model, C, max_velocity, self.shaft_body, self.points.body_ids.tolist()
        )
        self.last_reach_m = 0.0
        """The last step's displacement bound (``StepReach``)."""
        self.set_eye(eye)
        self.last_min_depth = math.inf
        self.last_min_lens_level = math.inf
        self._jac_rows = np.zeros((2 * len(self.points) + 1, 3, model.nv))
        """Row Jacobians: at most a retina and a lens row per point, and the shaft's."""

    def set_eye(self, eye: EyeGeometry) -> None:
        """Put the boundary at another pose of the eye (the RCM policy's estimate)."""
        self.eye = eye
        # Lens coordinates u = (p - c_L) @ M (EyeGeometry.lens_metric); level = |u|.
        self._lens_M = eye.lens_metric()
        self._lens_Q = self._lens_M @ self._lens_M.T
        self._port_from_center = (eye.center_world - eye.port_world).tolist()
        """c - port, for the wall test."""
        self._lens_norm = math.sqrt(sum(x * x for x in self._lens_M.ravel().tolist()))
        """‖M‖_F ≥ ‖M‖₂ ≥ |∇ℓ|."""

    def shaft_point_nearest_lens(self, data: mujoco.MjData) -> np.ndarray:
        """The point of the shaft (port to "1_2") nearest the lens, in the lens metric."""
        return np.array(self._shaft_lens_point(data)[0])

    def _shaft_lens_point(self, data: mujoco.MjData) -> tuple[Vec3, Vec3]:
        """(p, u): the shaft point nearest the lens and its lens coordinates u = (p - c_L) M.

        With z the body's axis (xmat column 2) the point is p0 + s z; in lens coordinates
        a = (p0 - c_L) M, b = z M, so a·b and b·b go through Q = M Mᵀ. Plain floats.
        """
        z0, z1, z2 = data.xmat[self.shaft_body, 2::3].tolist()
        p0, p1, p2 = data.xpos[self.shaft_body].tolist()
        (q00, q01, q02), (q10, q11, q12), (q20, q21, q22) = self._lens_Q.tolist()
        w0 = q00 * z0 + q01 * z1 + q02 * z2
        w1 = q10 * z0 + q11 * z1 + q12 * z2
        w2 = q20 * z0 + q21 * z1 + q22 * z2
        bb = z0 * w0 + z1 * w1 + z2 * w2
        o0, o1, o2 = self.eye.port_world.tolist()
        length = max(0.0, z0 * (o0 - p0) + z1 * (o1 - p1) + z2 * (o2 - p2))
        c0, c1, c2 = self.eye.lens_center_world.tolist()
        ab = (p0 - c0) * w0 + (p1 - c1) * w1 + (p2 - c2) * w2
        s = min(max(-ab / bb, 0.0), length) if bb > 1e-18 else 0.0
        x0, x1, x2 = p0 + s * z0, p1 + s * z1, p2 + s * z2
        d0, d1, d2 = x0 - c0, x1 - c1, x2 - c2
        (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = self._lens_M.tolist()
        u = (
            d0 * m00 + d1 * m10 + d2 * m20,
            d0 * m01 + d1 * m11 + d2 * m21,
            d0 * m02 + d1 * m12 + d2 * m22,
        )
        return (x0, x1, x2), u

    def compute_qp_inequalities(self, configuration: mink.Configuration, dt: float) -> Constraint:
        data = configuration.data
        cfg = self.config
        eye = self.eye
        pts = self.points.positions(data)
        x = data.xpos[self.shaft_body]
        z = data.xmat[self.shaft_body, 2::3]  # The shaft points along -z.
        rel = pts - eye.center_world
        radius = np.sqrt(np.vecdot(rel, rel))
        depth = eye.retina_radius - radius
        # Points not past the port ((p - port)·(-z) ≤ exempt) are in the wall: no rows.
        # (p - port)·z = (p - c)·z + (c - port)·z.
        z0, z1, z2 = z.tolist()
        o0, o1, o2 = self._port_from_center
        wall = -cfg.port_exempt_m - (o0 * z0 + o1 * z1 + o2 * z2)
        depth[rel @ z >= wall] = math.inf
        u = (pts - eye.lens_center_world) @ self._lens_M
        levels = np.sqrt(np.vecdot(u, u))
        shaft_pt, (v0, v1, v2) = self._shaft_lens_point(data)
        level_shaft = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
        depth_l, levels_l = depth.tolist(), levels.tolist()
        self.last_min_depth = min(depth_l)
        self.last_min_lens_level = min(min(levels_l), level_shaft)
        # The reach of this step: every point (and the shaft point) lies within rho of x.
        d = pts - x
        x0, x1, x2 = x.tolist()
        s0, s1, s2 = shaft_pt[0] - x0, shaft_pt[1] - x1, shaft_pt[2] - x2
        rho = math.sqrt(max(*np.vecdot(d, d).tolist(), s0 * s0 + s1 * s1 + s2 * s2))
        reach = self.last_reach_m = self.reach.bound(data, rho, dt)
        # Which points need rows, and their rows, on plain floats: a few points of 14.
        margin = cfg.eye_margin_m
        retina_max, lens_max = margin + reach, 1.0 + self._lens_norm * reach
        retina = [i for i, d in enumerate(depth_l) if d <= retina_max]
        lens = [i for i, level in enumerate(levels_l) if level <= lens_max]
        lens_shaft = level_shaft <= lens_max
        if not retina and not lens and not lens_shaft:
            return Constraint()
        # One row per (point, boundary): G = grad·J, grad the retina's outward normal n or
        # the lens level's negated gradient -∇ℓ = -M u / ℓ; the Jacobians in one pass.
        grads: list[Vec3] = []
        h: list[float] = []
        if retina:
            rel_l, radius_l = rel.tolist(), radius.tolist()
            for i in retina:
                a, b, c = rel_l[i]
                r = radius_l[i]
                grads.append((a / r, b / r, c / r))
                h.append(depth_l[i] - margin)
        (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = self._lens_M.tolist()
        lens_rows: list[tuple[float, float, float, float]] = []  # (u, ℓ)
        if lens:
            u_l = u.tolist()
            lens_rows = [(*u_l[i], levels_l[i]) for i in lens]
        if lens_shaft:
            lens_rows.append((v0, v1, v2, level_shaft))
        for a, b, c, level in lens_rows:
            k = -level
            a, b, c = a / k, b / k, c / k
            grads.append((
                a * m00 + b * m01 + c * m02,
                a * m10 + b * m11 + c * m12,
                a * m20 + b * m21 + c * m22,
            ))  # fmt: skip
            h.append(level - 1.0)
        index = retina + lens
        J = self._jac_rows[: len(h)]
        self.points.jacobians(data, pts, index, J)
        if lens_shaft:
            mujoco.mj_jac(self.model, data, J[-1], None, np.array(shaft_pt), self.shaft_body)
        return Constraint(G=np.vecmat(np.array(grads), J), h=np.array(h))
