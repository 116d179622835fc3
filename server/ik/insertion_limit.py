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
        dist, J_dist = float(r[2]), J[2]
        self.last_dist = dist
        k, d_b = self.config.bend_per_depth_rad_m, self.config.bend_depth_m
        nv = configuration.model.nv
        q_s = self.scale * configuration.q[self.index]
        G = np.zeros((4, nv))
        h = np.zeros(4)
        for i in range(2):
            e = np.zeros(nv)
            e[self.index[i]] = self.scale[i]
            for row, sign in ((2 * i, 1.0), (2 * i + 1, -1.0)):
                if dist >= d_b:
                    G[row] = sign * e - k * J_dist
                    h[row] = k * (dist - d_b) - sign * q_s[i]
                else:
                    G[row] = sign * e
                    h[row] = abs(q_s[i]) - sign * q_s[i]
        if dist < d_b and np.any(np.abs(q_s) > 1e-9):
            G = np.vstack([G, -J_dist])
            h = np.append(h, 0.0)
        return Constraint(G=G, h=h)
