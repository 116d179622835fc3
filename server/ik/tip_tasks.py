"""The tool tip's position and pointing tasks, from one site Jacobian each.

Same maths as mink's ``FrameTask`` (position part) and ``AxisAlignTask``, without building
SE3 objects every tick (a third of the IK's time went there). ``TipIK`` calls
``weighted_factor``: each task's weighted rows as a factor F on the site's stacked Jacobian
``[J_v; J_ω]`` (so both tasks take one product with it, in any coordinates) and its
weighted error, on plain floats; the mink ``Task`` methods serve ``mink.solve_ik`` on the
full model (``bench/ik_speed.py``, variant (c)).
"""

from __future__ import annotations

import mink
import mujoco
import numpy as np
import numpy.typing as npt

from server.ik.rcm_task import skew
from server.model.kinematics import check_vector

Row6 = tuple[float, float, float, float, float, float]
"""A row of a factor on a site's stacked Jacobian [J_v; J_ω]."""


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

    def weighted_factor(self, xpos: np.ndarray) -> tuple[list[Row6], list[float]]:
        """Weighted (factor, error) as mink's ``compute_qp_residual`` (Jacobian = factor ·
        ``[J_v; J_ω]``), from the site's position: the factor is ``[diag(w), 0]``."""
        if self.target is None:
            raise mink.TargetNotSet(self.__class__.__name__)
        w0, w1, w2 = self.cost.tolist()
        x0, x1, x2 = xpos.tolist()
        t0, t1, t2 = self.target.tolist()
        k = -self.gain
        factor = [
            (w0, 0.0, 0.0, 0.0, 0.0, 0.0),
            (0.0, w1, 0.0, 0.0, 0.0, 0.0),
            (0.0, 0.0, w2, 0.0, 0.0, 0.0),
        ]
        return factor, [w0 * (k * (x0 - t0)), w1 * (k * (x1 - t1)), w2 * (k * (x2 - t2))]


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

    def weighted_factor(self, R: np.ndarray) -> tuple[list[Row6], list[float]]:
        """Weighted (factor, error) as mink's ``compute_qp_residual`` (Jacobian = factor ·
        ``[J_v; J_ω]``), from the site's rotation: the factor is ``[0, -W [t]ₓ Rᵀ]`` with
        t = Rᵀt*, on plain floats."""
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
        factor = [
            (0.0, 0.0, 0.0,
             w0 * (c * r01 - b * r02), w0 * (c * r11 - b * r12), w0 * (c * r21 - b * r22)),
            (0.0, 0.0, 0.0,
             w1 * (a * r02 - c * r00), w1 * (a * r12 - c * r10), w1 * (a * r22 - c * r20)),
            (0.0, 0.0, 0.0,
             w2 * (b * r00 - a * r01), w2 * (b * r10 - a * r11), w2 * (b * r20 - a * r21)),
        ]  # fmt: skip
        k = -self.gain
        x0, x1, x2 = self.axis.tolist()
        return factor, [w0 * (k * (x0 - a)), w1 * (k * (x1 - b)), w2 * (k * (x2 - c))]
