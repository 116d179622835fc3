"""How far a point of the tool can move in one IK step: a rigorous bound."""

from __future__ import annotations

import mujoco
import numpy as np
import numpy.typing as npt

from server.kernels import qp

STEP_SLACK = 1e-3
"""Relative room over the joint speed box: the output guard lets through a step of at
most ``v dt (1 + 1e-6) + 1e-12`` per joint, which this covers for any ``v dt ≥ 1e-9``."""


class StepReach:
    r"""Upper bound on :math:`|J(p)\, C\, \Delta q|` over every step the IK may take, for
    the points p of a set S on a body B and the bodies below it: B's origin x, the origins
    of some of those bodies (``point_bodies``) and any others, all within :math:`\rho` of x.

    A step obeys :math:`|\Delta q_j| \le w_j = \dot q_{max,j}\, dt` (the joint speed box;
    the joint ranges only shrink it). The dofs above B move B and everything below it
    rigidly: their share of p's velocity is :math:`v_x + \omega \times (p - x)`, with the
    twist :math:`(v_x, \omega)` of B's Jacobian at x (reduced: :math:`J_B C`, column j per
    commanded joint). A hinge below B, of unit axis through its anchor :math:`x_k`, adds
    at most :math:`|p - x_k|` per unit of its own angle, a slide 1. The anchor is within
    a constant :math:`\delta_k` of the origin of the nearest body at or above its own whose
    origin is in S (the path down the kinematic tree: each body's offset, plus twice each
    joint's offset from it, which its rotation can swing), so
    :math:`|p - x_k| \le 2\rho + \delta_k`. Summing over :math:`\Delta qpos = C\Delta q`,

    .. math::

        |J C \Delta q| \le dt \Big(\sum_j \dot q_{max,j} \big(|J_{v,j}| + \rho\, |J_{\omega,j}|\big)
            + \sum_{k \text{ below } B} \kappa_k \lambda_k\Big), \qquad
        \kappa_k = \sum_j |C_{kj}|\, \dot q_{max,j},

    with :math:`\lambda_k = 2\rho + \delta_k` for a hinge and 1 for a slide. The bound
    holds at the current configuration, where the IK's rows are linearised. Taking B's
    twist whole matters: the SHER's pitch is a parallelogram of three hinges whose
    columns, each a lever of 0.1-0.3 m, cancel to one rotation.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        C: np.ndarray,
        max_velocity: npt.ArrayLike,
        body: int,
        point_bodies: list[int],
    ):
        self.model = model
        self.body = body
        v = np.asarray(max_velocity, dtype=float) * (1.0 + STEP_SLACK)
        kappa = np.abs(C) @ v  # Per qpos address.
        carried = {body, *point_bodies}
        rho_coeff, const = 0.0, 0.0
        for j in range(model.njnt):
            k = float(kappa[model.jnt_qposadr[j]])
            b = int(model.jnt_bodyid[j])
            if k == 0.0 or not _is_below(model, b, body):
                continue
            kind = model.jnt_type[j]
            if kind == mujoco.mjtJoint.mjJNT_SLIDE:
                const += k
            elif kind == mujoco.mjtJoint.mjJNT_HINGE:
                rho_coeff += 2.0 * k
                const += k * (float(np.linalg.norm(model.jnt_pos[j])) + _offset(model, b, carried))
            else:
                raise ValueError(f"StepReach handles slides and hinges, not joint {j} ({kind})")
        self._rho_coeff = rho_coeff
        self._const = const
        # B's twist: only the commanded joints that drive a dof at or above B move it.
        above = [
            model.jnt_qposadr[j]
            for j in range(model.njnt)
            if not _is_below(model, int(model.jnt_bodyid[j]), body)
        ]
        cols = np.flatnonzero(np.abs(C[above]).sum(axis=0))
        self._C = np.ascontiguousarray(C[:, cols])
        self._v = v[cols]
        self._jac = np.zeros((6, model.nv))
        self._scratch = np.zeros((6, len(cols)))

    def bound(self, data: mujoco.MjData, rho: float, dt: float) -> float:
        """The bound (m) for a step of ``dt`` (kinematics and ``mj_comPos`` up to date);
        B's twist columns (five: the snake's do not move B) in ``kernels.qp.reach_bound``."""
        jac = self._jac
        mujoco.mj_jacBody(self.model, data, jac[:3], jac[3:], self.body)
        return qp.reach_bound(
            jac, self._C, self._v, rho, self._rho_coeff, self._const, dt, self._scratch
        )


def _offset(model: mujoco.MjModel, b: int, carried: set[int]) -> float:
    """Bound on the distance of body ``b``'s origin from the nearest ``carried`` origin at or
    above it: each body's offset from its parent, plus twice its joints' offsets."""
    total = 0.0
    while b not in carried:
        total += float(np.linalg.norm(model.body_pos[b]))
        adr, num = model.body_jntadr[b], model.body_jntnum[b]
        total += 2.0 * sum(float(np.linalg.norm(model.jnt_pos[j])) for j in range(adr, adr + num))
        b = int(model.body_parentid[b])
        if b == 0:
            raise ValueError("StepReach: a body below B has no carried origin above it")
    return total


def _is_below(model: mujoco.MjModel, b: int, body: int) -> bool:
    """``b`` is a strict descendant of ``body``."""
    while b != 0:
        b = int(model.body_parentid[b])
        if b == body:
            return True
    return False
