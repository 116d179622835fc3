"""Snake and four-bar coupling as a constant-Jacobian equality task."""

from __future__ import annotations

import mink
import numpy as np

from server.model import JointMap


class CouplingTask(mink.Task):
    r"""Keep every MuJoCo joint on the commanded-joint manifold ``qpos = C q``.

    With :math:`N` a basis of the left null space of C (:math:`N C = 0`), the error is
    :math:`e = N\, qpos` and the Jacobian is the constant :math:`N` (all joints here are
    hinges or slides, so ``nq == nv``). It replaces one ``EqualityConstraintTask`` row per
    MuJoCo equality with the same rows, without asking MuJoCo for the constraint
    Jacobian every tick.
    """

    def __init__(self, joint_map: JointMap, gain: float = 1.0):
        C = joint_map.C
        super().__init__(cost=np.zeros(C.shape[0] - C.shape[1]), gain=gain)
        u, _, _ = np.linalg.svd(C)
        self.N = u[:, C.shape[1] :].T.copy()
        self.k = self.N.shape[0]

    def compute_error(self, configuration: mink.Configuration) -> np.ndarray:
        return self.N @ configuration.q

    def compute_jacobian(self, configuration: mink.Configuration) -> np.ndarray:
        del configuration
        return self.N
