"""The controller's forward kinematics of the measured arm.

The controller knows where its tool is from the joints it measured, as on a real robot:
``update(m)`` writes ``m.q_arm`` (every arm joint, the coupled ones included) into the
controller's own ``MjData`` of the robot's model and runs ``mj_kinematics``. Site and body
poses are then those of the measured configuration,

    T_world_site = FK(q_arm),

the same floats the plant's simulation holds for the same joints (one model, one
``mj_kinematics``). The eye's hinges stay at the registered pose: the controller's eye is
its estimate (``EyeFrame``), never the plant's.
"""

from __future__ import annotations

import mujoco
import numpy as np

from server.control.robot_interface import Measurements
from server.model.kinematics import site_pose, tip_site_pose
from server.model.mjcf import EYE_JOINTS


def arm_qpos_index(model: mujoco.MjModel) -> np.ndarray:
    """The ``qpos`` addresses of the arm's joints: every joint but the eye's hinges."""
    eye = {int(model.jnt_qposadr[model.joint(j).id]) for j in EYE_JOINTS}
    return np.array([i for i in range(model.nq) if i not in eye])


class ArmKinematics:
    """Site and body poses of the robot at its measured joints (world frame)."""

    def __init__(self, model: mujoco.MjModel, measured: Measurements):
        """``model``: the robot's model (the IK's; only ``mj_kinematics`` runs on it);
        ``measured``: the robot's measurements now."""
        self.model = model
        self.data = mujoco.MjData(model)
        self._arm = arm_qpos_index(model)
        self.tip_site = model.site("tip").id
        self.shaft_body = model.body("1_2").id
        self._site_ids: dict[str, int] = {}
        self.measured = measured
        self.update(measured)

    def update(self, m: Measurements) -> None:
        """Forward kinematics at the measured joints ``m.q_arm``."""
        self.data.qpos[self._arm] = m.q_arm
        mujoco.mj_kinematics(self.model, self.data)
        self.measured = m

    def site_pose(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        return site_pose(self.model, self.data, self._site_ids, name)

    def tip(self) -> tuple[np.ndarray, np.ndarray]:
        """Tip position and pointing direction (world)."""
        return tip_site_pose(self.data, self.tip_site)


__all__ = ["ArmKinematics", "arm_qpos_index"]
