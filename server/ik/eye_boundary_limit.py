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
from server.kernels import geometry, qp
from server.model.eye import EyeGeometry
from server.model.mjcf import SNAKE_BODIES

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
        n = len(self.points)
        self._jac_rows = np.zeros((2 * n + 1, 3, model.nv))
        """Row Jacobians: at most a retina and a lens row per point, and the shaft's."""
        self._pts = np.zeros((n, 3))
        self._rel = np.zeros((n, 3))
        self._radius = np.zeros(n)
        self._depth = np.zeros(n)
        self._levels = np.zeros(n + 1)
        """The points' lens levels, then the shaft point's (so are ``_u``'s rows)."""
        self._u = np.zeros((n + 1, 3))
        self._shaft = np.zeros(3)
        self._grads = np.zeros((2 * n + 1, 3))
        self._index = np.zeros(2 * n + 1, dtype=np.int64)
        self._scratch = np.zeros((1, model.nv))

    def set_eye(self, eye: EyeGeometry) -> None:
        """Put the boundary at another pose of the eye (the RCM policy's estimate)."""
        self.eye = eye
        # Lens coordinates u = (p - c_L) @ M (EyeGeometry.lens_metric); level = |u|.
        self._lens_M = eye.lens_metric()
        self._lens_Q = self._lens_M @ self._lens_M.T
        self._lens_norm = math.sqrt(sum(x * x for x in self._lens_M.ravel().tolist()))
        """‖M‖_F ≥ ‖M‖₂ ≥ |∇ℓ|."""

    def shaft_point_nearest_lens(self, data: mujoco.MjData) -> np.ndarray:
        """The point of the shaft (port to "1_2") nearest the lens, in the lens metric."""
        self._scan(data)
        return self._shaft.copy()

    def _scan(self, data: mujoco.MjData) -> tuple[float, float, float]:
        """Depths and levels of the points into the buffers
        (``kernels.geometry.boundary_scan``): the least depth, the least level, ρ."""
        eye = self.eye
        points = self.points
        geometry.gather_points(
            data.xpos, data.site_xpos, points.body_ids, points.site_index, self._pts
        )
        return geometry.boundary_scan(
            self._pts,
            data.xpos[self.shaft_body],
            data.xmat[self.shaft_body],
            eye.center_world,
            eye.retina_radius,
            eye.port_world,
            self.config.port_exempt_m,
            eye.lens_center_world,
            self._lens_M,
            self._lens_Q,
            self._rel,
            self._radius,
            self._depth,
            self._levels,
            self._u,
            self._shaft,
        )

    def write_rows(
        self, data: mujoco.MjData, dt: float, C: np.ndarray, rows: np.ndarray, h: np.ndarray
    ) -> int:
        """The rows some allowed step could violate, ``G C`` into ``rows`` and their bounds
        into ``h`` (kinematics and ``mj_comPos`` up to date); how many."""
        self.last_min_depth, self.last_min_lens_level, rho = self._scan(data)
        reach = self.last_reach_m = self.reach.bound(data, rho, dt)
        margin = self.config.eye_margin_m
        k, k_points, lens_shaft = geometry.boundary_select(
            self._rel,
            self._radius,
            self._depth,
            self._levels,
            self._u,
            self._lens_M,
            margin,
            margin + reach,
            1.0 + self._lens_norm * reach,
            self._grads,
            h,
            self._index,
        )
        if k == 0:
            return 0
        J, pts, body = self._jac_rows, self._pts, self.points.point_body
        for r, i in enumerate(self._index[:k_points].tolist()):
            mujoco.mj_jac(self.model, data, J[r], None, pts[i], body[i])
        if lens_shaft:
            mujoco.mj_jac(self.model, data, J[k - 1], None, self._shaft, self.shaft_body)
        qp.gradient_rows(self._grads[:k], J[:k], C, self._scratch, rows[:k])
        return k

    def compute_qp_inequalities(self, configuration: mink.Configuration, dt: float) -> Constraint:
        nv = self.model.nv
        rows, h = np.zeros((len(self._grads), nv)), np.zeros(len(self._grads))
        k = self.write_rows(configuration.data, dt, np.eye(nv), rows, h)
        if k == 0:
            return Constraint()
        return Constraint(G=rows[:k], h=h[:k])
