"""``python -m server``: print the model's joints, limits and home tip pose."""

from __future__ import annotations

import numpy as np

from server import kinematics as K
from server.eye import register_eye
from server.model import load_model
from server.robot_config import JOINT_NAMES, RobotConfig


def main() -> None:
    config = RobotConfig()
    model = load_model(config)
    eye = register_eye(config)
    print(f"MuJoCo model: nq={model.nq}, {model.neq} coupling equalities, {model.nbody} bodies")
    for name in JOINT_NAMES:
        lim = config.limits[name]
        print(f"  {name}: [{lim.lower:+.4f}, {lim.upper:+.4f}]  |v| <= {lim.max_velocity}")
    T = K.tip_pose(np.zeros(7))
    p_eye_mm = eye.world_to_eye(T[:3, 3]) * 1e3
    print(f"home tip (world, m): {np.round(T[:3, 3], 6)}  direction {K.tip_direction(T)}")
    print(f"home tip (eye frame, mm): {np.round(p_eye_mm, 3)}")
    print(f"sclerotomy (world, m): {np.round(eye.port_world, 6)}")


if __name__ == "__main__":
    main()
