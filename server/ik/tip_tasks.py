"""The tool tip's position and pointing tasks, from one site Jacobian each.

World position error (mink's ``FrameTask`` works in the frame's log map) and the maths of
mink's ``AxisAlignTask``. ``TipIK`` reads their targets, costs and gains and assembles
both in one compiled kernel (``server.kernels.qp.tip_objective``); the mink ``Task``
methods here serve ``mink.solve_ik`` on the full model (``bench/ik_speed.py``, variant (c))
and the test that holds the kernel to mink's ``compute_qp_objective``.
"""

from __future__ import annotations

import mink
import mujoco
import numpy as np
import numpy.typing as npt

from server.ik.rcm_task import skew
from server.model.kinematics import check_vector


class TipPositionTask(mink.Task):
    r"""Tip position: :math:`e = p - p^*`, :math:`J = J_v` (world)."""

    k: int = 3

    def __init__(self, site_name: str, cost: float = 1.0, gain: float = 1.0):
        super().__init__(cost=np.full(3, float(cost)), gain=gain)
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


class TipDirectionTask(mink.Task):
    r"""Point the tool axis a (local) along t (world), roll free, as ``AxisAlignTask``:

    .. math:: e = a - R^T t, \qquad J = -[R^T t]_\times R^T J_\omega.
    """

    k: int = 3

    def __init__(self, site_name: str, axis: npt.ArrayLike, cost: float = 1.0, gain: float = 1.0):
        super().__init__(cost=np.full(3, float(cost)), gain=gain)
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
