"""Insertion depth: the snake bends only once it is inside the eye, and never in the port."""

from __future__ import annotations

import mink
import numpy as np
from mink.limits.limit import Constraint

from server.ik.ik_config import IkConfig
from server.ik.rcm_task import RcmTask
from server.kernels import qp
from server.model.mjcf import JointMap


class InsertionDepthLimit(mink.Limit):
    r"""Bending envelope :math:`|q_s| \le k\,(dist - d_b)` for s = q6, q7.

    ``dist`` is the depth of "1_2" past the port (the RCM task's third row), :math:`d_b`
    the depth from which the whole snake (its first hinge sits 1.45 mm up the shaft) is
    past the retina surface and k the bend allowed per metre beyond it. Linearised:

    .. math:: \pm \Delta q_s - k\, J_{dist} \Delta q \le k (dist - d_b) \mp q_s.

    The same rows forbid pulling the shaft back through the port while the snake is bent:
    retraction must straighten it first. Shallower than :math:`d_b` the snake may only
    straighten (to within ``straight_tol_rad``), and a bent snake may not retract at all.
    The tolerance matters: with an exact zero, the direction task's pull left a bend of
    1e-8 rad that forbade retraction for good (the tip stopped 0.16 mm short of its goal).
    """

    def __init__(self, rcm: RcmTask, joint_map: JointMap, config: IkConfig):
        self.rcm = rcm
        self.config = config
        self.index = joint_map.qpos_index[5:7]
        self.scale = joint_map.scale[5:7]
        self.last_dist = 0.0

    def compute_qp_inequalities(self, configuration: mink.Configuration, dt: float) -> Constraint:
        del dt
        r, J = self.rcm.offset_and_jacobian(configuration)
        E = np.zeros((2, configuration.model.nv))
        E[0, self.index[0]], E[1, self.index[1]] = self.scale
        q_s = self.scale * configuration.data.qpos[self.index]
        G, h = self.rows(float(r[2]), J[2], q_s, self.signed_rows(E))
        return Constraint(G=G, h=h)

    @staticmethod
    def signed_rows(E: np.ndarray) -> np.ndarray:
        """The rows +q6, -q6, +q7, -q7 from ``E`` (the rows of q6 and q7)."""
        return _SIGNS[:, None] * E[[0, 0, 1, 1]]

    def rows(
        self, dist: float, J_dist: np.ndarray, q_s: np.ndarray, E_signed: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(G, h) in the coordinates of ``J_dist`` (the depth's Jacobian row), with
        ``E_signed`` from ``signed_rows`` in the same coordinates and ``q_s`` = (q6, q7)."""
        G, h = np.zeros((5, E_signed.shape[1])), np.zeros(5)
        m = self.write_rows(dist, J_dist, q_s, E_signed, G, h)
        return G[:m], h[:m]

    def write_rows(
        self,
        dist: float,
        J_dist: np.ndarray,
        q_s: np.ndarray,
        E_signed: np.ndarray,
        G: np.ndarray,
        h: np.ndarray,
    ) -> int:
        """``rows`` into buffers (``kernels.qp.insertion_rows``); how many (4 or 5)."""
        self.last_dist = dist
        cfg = self.config
        return qp.insertion_rows(
            dist, J_dist, float(q_s[0]), float(q_s[1]), E_signed,
            cfg.bend_per_depth_rad_m, cfg.bend_depth_m, cfg.straight_tol_rad, G, h,
        )  # fmt: skip


_SIGNS = np.array([1.0, -1.0, 1.0, -1.0])
