"""Joint ranges and speeds of the commanded joints, as simple bounds on the reduced step."""

from __future__ import annotations

import numpy as np

from server.kernels import qp
from server.model.robot_config import RobotConfig


class CommandedJointLimit:
    r"""Bounds on the commanded-joint step :math:`\Delta q` (7,):

    .. math::

        \max(q_{min} - q, -\dot q_{max} dt) \le \Delta q \le \min(q_{max} - q, \dot q_{max} dt)

    These are exactly the independent rows of mink's ``ConfigurationLimit`` and
    ``VelocityLimit`` on the full model once the coupling ``qpos = C q`` is substituted
    (the coupled joints' rows are copies scaled by 1/12); a test checks the equality.
    Given to the solver as simple bounds, which daqp handles natively.

    With a keep-out ``margin`` (a fraction of each joint's range), the range ends move in by
    ``margin · (q_max - q_min)``: the safety monitor alarms when a stage joint comes within
    its alarm band of a limit, so the planner must stop short of it (margin > band). A joint
    already inside its keep-out (a reset there, the eye's motion) may stay or leave, never go
    deeper; one past its hard limit is still pushed back.

    Args:
        config: The joints' ranges and speeds.
        margin: Keep-out per joint, a fraction of its range (7,), or one for all; 0: none.
    """

    def __init__(self, config: RobotConfig, *, margin: float | np.ndarray = 0.0):
        self.lower = np.array(config.lower())
        self.upper = np.array(config.upper())
        self.vmax = np.array(config.max_velocity())
        keep = np.broadcast_to(np.asarray(margin, dtype=float), (7,)) * (self.upper - self.lower)
        self._keep = bool(np.any(keep > 0.0))
        self.lower_keep = self.lower + keep
        """The lowest each joint is planned to (the keep-out's edge)."""
        self.upper_keep = self.upper - keep
        self._dt = 0.0
        self._v = np.zeros(7)

    def bounds(self, q: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        lb, ub = np.zeros(7), np.zeros(7)
        self.write_bounds(np.array(q, dtype=float), dt, lb, ub)
        return lb, ub

    def write_bounds(self, q: np.ndarray, dt: float, lb: np.ndarray, ub: np.ndarray) -> None:
        """``bounds`` into ``lb``/``ub`` (``kernels.qp.joint_bounds``)."""
        if dt != self._dt:  # The loop's dt is fixed: the speed bounds once.
            self._dt, self._v = dt, self.vmax * dt
        qp.joint_bounds(
            q, self.lower_keep, self.upper_keep, self.lower, self.upper, self._v, self._keep,
            lb, ub,
        )  # fmt: skip
