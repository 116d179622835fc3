"""Insertion depth: the snake bends only once it is inside the eye, and never in the port."""

from __future__ import annotations

import mink
import numpy as np
from mink.limits.limit import Constraint

from server.ik.config import IkConfig
from server.ik.rcm_task import RcmTask
from server.model import JointMap


class InsertionDepthLimit(mink.Limit):
    r"""Bending envelope :math:`|q_s| \le k\,(dist - d_b)` for s = q6, q7.

    ``dist`` is the depth of "1_2" past the port (the RCM task's third row), :math:`d_b`
    the depth from which the whole snake (its first hinge sits 1.45 mm up the shaft) is
    past the retina surface and k the bend allowed per metre beyond it. Linearised:

    .. math:: \pm \Delta q_s - k\, J_{dist} \Delta q \le k (dist - d_b) \mp q_s.

    The same rows forbid pulling the shaft back through the port while the snake is bent:
    retraction must straighten it first. Shallower than :math:`d_b` the snake may only
    straighten, and a bent snake may not retract at all.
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
        nv = configuration.model.nv
        E = np.zeros((2, nv))
        E[0, self.index[0]], E[1, self.index[1]] = self.scale
        q_s = self.scale * configuration.data.qpos[self.index]
        G, h = self.rows(float(r[2]), J[2], q_s, E)
        return Constraint(G=G, h=h)

    def rows(
        self, dist: float, J_dist: np.ndarray, q_s: np.ndarray, E: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(G, h) in the coordinates of ``J_dist`` (the depth's Jacobian row), with ``E``
        the rows of q6, q7 in the same coordinates and ``q_s`` their values."""
        self.last_dist = dist
        k, d_b = self.config.bend_per_depth_rad_m, self.config.bend_depth_m
        G = np.repeat(E, 2, axis=0)
        G[1::2] *= -1.0
        q_pm = np.repeat(q_s, 2)
        q_pm[1::2] *= -1.0  # Rows: +q6, -q6, +q7, -q7.
        if dist >= d_b:
            G -= k * J_dist
            return G, k * (dist - d_b) - q_pm
        h = np.abs(np.repeat(q_s, 2)) - q_pm
        if np.any(np.abs(q_s) > 1e-9):
            return np.vstack([G, -J_dist]), np.append(h, 0.0)
        return G, h
