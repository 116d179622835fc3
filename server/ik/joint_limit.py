"""Joint ranges and speeds of the commanded joints, as simple bounds on the reduced step."""

from __future__ import annotations

import numpy as np

from server.robot_config import RobotConfig


class CommandedJointLimit:
    r"""Bounds on the commanded-joint step :math:`\Delta q` (7,):

    .. math::

        \max(q_{min} - q, -\dot q_{max} dt) \le \Delta q \le \min(q_{max} - q, \dot q_{max} dt)

    These are exactly the independent rows of mink's ``ConfigurationLimit`` and
    ``VelocityLimit`` on the full model once the coupling ``qpos = C q`` is substituted
    (the coupled joints' rows are copies scaled by 1/12); a test checks the equality.
    Given to the solver as simple bounds, which daqp handles natively.
    """

    def __init__(self, config: RobotConfig):
        self.lower = np.array(config.lower())
        self.upper = np.array(config.upper())
        self.vmax = np.array(config.max_velocity())
        self._dt = 0.0
        self._v = np.zeros(7)
        self._neg_v = np.zeros(7)

    def bounds(self, q: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        if dt != self._dt:  # The loop's dt is fixed: the speed bounds once.
            self._dt, self._v = dt, self.vmax * dt
            self._neg_v = -self._v
        return np.maximum(self.lower - q, self._neg_v), np.minimum(self.upper - q, self._v)
