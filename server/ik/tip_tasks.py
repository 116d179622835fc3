"""The tool tip's position and pointing tasks, from one site Jacobian each.

Same maths as mink's ``FrameTask`` (position part) and ``AxisAlignTask``, without building
SE3 objects every tick (a third of the IK's time went there). ``TipIK`` calls
``weighted_residual`` with reduced Jacobians; the mink ``Task`` methods serve
``mink.solve_ik`` on the full model (``bench/ik_speed.py``, variant (c)).
"""

from __future__ import annotations

import mink
import mujoco
import numpy as np
import numpy.typing as npt

from server.ik.rcm_task import skew
from server.kinematics import check_vector


class TipPositionTask(mink.Task):
    r"""Tip position: :math:`e = p - p^*`, :math:`J = J_v` (world)."""

    k: int = 3

    def __init__(self, site_name: str, cost: float = 1.0, gain: float = 1.0):
        super().__init__(cost=np.full(3, cost), gain=gain)
        self.site_name = site_name
        self.target: np.ndarray | None = None

    def set_target(self, p_world: npt.ArrayLike) -> None:
        self.target = check_vector("p_world", p_world, 3)

    def compute_error(self, configuration: mink.Configuration) -> np.ndarray:
        if self.target is None:
            raise mink.TargetNotSet(self.__class__.__name__)
        return configuration.data.site(self.site_name).xpos - self.target

    def compute_jacobian(self, configuration: mink.Configuration) -> np.ndarray:
        model, data = configuration.model, configuration.data
        jac = np.zeros((3, model.nv))
        mujoco.mj_jacSite(model, data, jac, None, model.site(self.site_name).id)
        return jac

    def weighted_residual(
        self, xpos: np.ndarray, jac_v: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Weighted (Jacobian, error) as mink's ``compute_qp_residual``, from the site's
        position and linear Jacobian in any coordinates (the IK passes reduced ones)."""
        if self.target is None:
            raise mink.TargetNotSet(self.__class__.__name__)
        return self.cost[:, None] * jac_v, self.cost * (-self.gain * (xpos - self.target))


class TipDirectionTask(mink.Task):
    r"""Point the tool axis a (local) along t (world), roll free, as ``AxisAlignTask``:

    .. math:: e = a - R^T t, \qquad J = -[R^T t]_\times R^T J_\omega.
    """

    k: int = 3

    def __init__(self, site_name: str, axis: npt.ArrayLike, cost: float = 1.0, gain: float = 1.0):
        super().__init__(cost=np.full(3, cost), gain=gain)
        self.site_name = site_name
        self.axis = check_vector("axis", axis, 3) / float(np.linalg.norm(axis))
        self.target: np.ndarray | None = None

    def set_target(self, dir_world: npt.ArrayLike) -> None:
        d = check_vector("dir_world", dir_world, 3)
        self.target = d / float(np.linalg.norm(d))

    def compute_error(self, configuration: mink.Configuration) -> np.ndarray:
        if self.target is None:
            raise mink.TargetNotSet(self.__class__.__name__)
        R = configuration.data.site(self.site_name).xmat.reshape(3, 3)
        return self.axis - R.T @ self.target

    def compute_jacobian(self, configuration: mink.Configuration) -> np.ndarray:
        if self.target is None:
            raise mink.TargetNotSet(self.__class__.__name__)
        model, data = configuration.model, configuration.data
        site = data.site(self.site_name)
        R = site.xmat.reshape(3, 3)
        jac_w = np.zeros((3, model.nv))
        mujoco.mj_jacSite(model, data, None, jac_w, site.id)
        return -skew(R.T @ self.target) @ (R.T @ jac_w)

    def weighted_residual(self, R: np.ndarray, jac_w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Weighted (Jacobian, error) as mink's ``compute_qp_residual``, from the site's
        rotation and angular Jacobian in any coordinates (the IK passes reduced ones).

        t = Rᵀt* and the weighted 3×3 factor ``-[t]ₓ Rᵀ`` on plain floats, then one product
        with ``jac_w``.
        """
        if self.target is None:
            raise mink.TargetNotSet(self.__class__.__name__)
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R.tolist()
        g0, g1, g2 = self.target.tolist()
        # t = Rᵀ t*: column k of R dotted with t*.
        a = r00 * g0 + r10 * g1 + r20 * g2
        b = r01 * g0 + r11 * g1 + r21 * g2
        c = r02 * g0 + r12 * g1 + r22 * g2
        w0, w1, w2 = self.cost.tolist()
        # -[t]ₓ = [[0, c, -b], [-c, 0, a], [b, -a, 0]]; the rows of Rᵀ are R's columns.
        factor = np.array(
            (
                (w0 * (c * r01 - b * r02), w0 * (c * r11 - b * r12), w0 * (c * r21 - b * r22)),
                (w1 * (a * r02 - c * r00), w1 * (a * r12 - c * r10), w1 * (a * r22 - c * r20)),
                (w2 * (b * r00 - a * r01), w2 * (b * r10 - a * r11), w2 * (b * r20 - a * r21)),
            )
        )
        k = -self.gain
        x0, x1, x2 = self.axis.tolist()
        e = np.array((w0 * (k * (x0 - a)), w1 * (k * (x1 - b)), w2 * (k * (x2 - c))))
        return factor @ jac_w, e
