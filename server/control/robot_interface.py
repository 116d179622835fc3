"""The seam between the controller and the plant: what a robot measures and takes.

The controller sees a robot only through :class:`Robot`: once a tick it sends the joint
command and then reads what the robot measured after it,

    command(q_cmd, q̇_cmd)  →  measure() = (t, q, q̇, q_arm, FBG sample, eye pose)

A simulated plant (``server/plant/robot.py``, ``SimRobot``), a recorded one
(``server/plant/replay_robot.py``, ``ReplayRobot``) or a real SHER implement it. What only a
simulation knows, the true tissue forces and the globe's true pose, is the plant's
``truth()``: it goes to records, evaluations and the page, never into a control decision.
This module imports neither MuJoCo nor the plant.
"""

from __future__ import annotations

from typing import Protocol

import msgspec
import numpy as np

from server.sensing.tool import FbgReading


class Measurements(msgspec.Struct, frozen=True):
    """What the robot measured at the end of one tick (read-only arrays).

    Attributes:
        t: The robot's clock, s.
        q: The seven commanded-joint coordinates (q6, q7 as total bends), shape (7,).
        qd: Their velocities, shape (7,).
        q_arm: Every arm joint's position, the actuated and the coupled ones (the four-bar,
            each snake pair), in the model's ``qpos`` order without the eye's hinges; the
            controller's forward kinematics reads it.
        fbg: The interrogator's sample delivered in this tick; None when none was.
        R_eye_tracked: The eye tracker's reading: the globe's rotation away from its
            registered pose (world, about its centre), shape (3, 3). The ``tracked`` RCM
            policy follows it.
    """

    t: float
    q: np.ndarray
    qd: np.ndarray
    q_arm: np.ndarray
    fbg: FbgReading | None
    R_eye_tracked: np.ndarray


class Robot(Protocol):
    """A robot the controller drives: one command and one measurement a tick."""

    def measure(self) -> Measurements:
        """The newest measurements (after the last :meth:`command`)."""
        ...

    def command(self, q_cmd: np.ndarray, qd_cmd: np.ndarray) -> None:
        """Move to joint positions ``q_cmd`` (reached at the tick's end) at ``qd_cmd``.

        Args:
            q_cmd: Commanded-joint positions, shape (7,).
            qd_cmd: Their velocities over the tick, shape (7,).
        """
        ...


__all__ = ["Measurements", "Robot"]
