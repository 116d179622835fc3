"""The seed's kinematics in plain numpy, independent of MuJoCo.

Joint vector ``q = [q1..q7]`` (m, rad): q1..q5 enter the seed's matrices F1..F12 exactly
as printed (q1 the translation in F2, q2 in F4, q3 in F6, q4 the roll in F7, q5 the pitch
in F8-F10); q6 and q7 are the snake's total bending angles about y and x.

The eye frame has the world's axes and its origin at the sclerotomy (the seed's "robot
frame"); ``q_eye = [roll, pitch, dist, s_yaw, s_pitch]`` with the seed's
``F_rod = Rot(y, roll) Rot(x, pitch) Trans(0, 0, -dist)`` from the sclerotomy to frame
"1_2". See docs/kinematics.md for the reconciliation with the robot chain.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from server.model.robot_config import (
    SNAKE_PAIR_OFFSETS_M,
    SNAKE_PAIRS,
    SNAKE_TIP_OFFSET_M,
    RobotConfig,
)

TOOL_AXIS = np.array([0.0, 0.0, -1.0])
"""The tool points along -z of its frames (seed: the unit vector [0 0 -1])."""

SHER_FRAMES: tuple[str, ...] = (
    "base_plate",
    "linear_1",
    "spacer",
    "linear_2",
    "z_stage",
    "linear_3",
    "rotary_stage",
    "SHER_base",
    "SHER_horizontal1",
    "SHER_vertical1",
    "IRIS",
    "Snake_1",
    "1_2",
)
"""Frame names of the seed, F_k going from SHER_FRAMES[k-1] to SHER_FRAMES[k]."""


def check_vector(name: str, value: npt.ArrayLike, length: int) -> np.ndarray:
    """Return ``value`` as a float vector of ``length`` or raise ValueError naming it."""
    arr = np.asarray(value, dtype=float)
    if arr.shape != (length,):
        raise ValueError(f"{name} must have shape ({length},), got {arr.shape}")
    # Over floats: np.isfinite(arr).all() costs ~3x more on a short vector.
    if not all(map(math.isfinite, arr.tolist())):
        raise ValueError(f"{name} must be finite, got {arr}")
    return arr


def rot_x(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def transform(rotation: np.ndarray | None, translation: npt.ArrayLike) -> np.ndarray:
    """The seed's F = [R, p] as a 4x4 homogeneous matrix."""
    T = np.eye(4)
    if rotation is not None:
        T[:3, :3] = rotation
    T[:3, 3] = translation
    return T


def sher_frames(q: npt.ArrayLike) -> list[np.ndarray]:
    """Transforms from base_plate to each of SHER_FRAMES (the partial products F1..Fk)."""
    q = np.asarray(q, dtype=float)
    if q.shape not in ((5,), (7,)) or not np.all(np.isfinite(q)):
        raise ValueError(f"q must be a finite vector of length 5 or 7, got {q!r}")
    q1, q2, q3, q4, q5 = q[:5]
    F = [
        transform(None, (0.0, 0.0, 0.0127)),
        transform(None, (0.0, q1, 0.04725)),
        transform(None, (0.0, 0.0, 0.0127)),
        transform(None, (q2, 0.0075, 0.04725)),
        transform(None, (0.0, 0.058, 0.15858)),
        transform(None, (0.0, 0.04725, q3)),
        transform(rot_y(q4), (0.0, 0.063, 0.0)),
        transform(rot_x(q5), (0.0, 0.304, 0.015)),
        transform(rot_x(-q5), (0.0, -0.023, 0.048)),
        transform(rot_x(q5), (0.0, 0.120, -0.015)),
        transform(None, (0.0, 0.02177, -0.07628)),
        transform(None, (0.0, 0.02177, -0.07628)),
    ]
    frames = [np.eye(4)]
    for Fk in F:
        frames.append(frames[-1] @ Fk)
    return frames


def sher_fk(q: npt.ArrayLike) -> np.ndarray:
    """Base_plate to snake base "1_2": exactly F1·F2·…·F12 (first five entries of q)."""
    return sher_frames(q)[-1]


def snake_axes() -> list[str]:
    """Rotation axis of each snake pair: alternating, starting with y (R6, the seed)."""
    return ["y" if k % 2 == 0 else "x" for k in range(SNAKE_PAIRS)]


def snake_hinge_angles(q6: float, q7: float) -> list[float]:
    """Angle of every half-transform: each total bend is shared equally by its 12 hinges."""
    per_axis_hinges = SNAKE_PAIRS  # Six pairs per axis, two hinges per pair.
    return [
        (q6 if axis == "y" else q7) / per_axis_hinges for axis in snake_axes() for _ in range(2)
    ]


def snake_frames(q6: float, q7: float) -> list[np.ndarray]:
    """Transforms from "1_2" to each snake hinge frame (24) and, last, the tool tip."""
    frames: list[np.ndarray] = []
    T = np.eye(4)
    angles = snake_hinge_angles(q6, q7)
    for k, axis in enumerate(snake_axes()):
        rot = rot_y if axis == "y" else rot_x
        for half in range(2):
            T = T @ transform(rot(angles[2 * k + half]), (0.0, 0.0, SNAKE_PAIR_OFFSETS_M[half]))
            frames.append(T)
    frames.append(T @ transform(None, (0.0, 0.0, SNAKE_TIP_OFFSET_M)))
    return frames


def snake_fk(q6: float, q7: float) -> np.ndarray:
    """Transform from "1_2" to the tool tip."""
    return snake_frames(q6, q7)[-1]


def tip_pose(q: npt.ArrayLike) -> np.ndarray:
    """Base_plate to tool tip (4x4): the SHER chain, then the snake chain."""
    q = check_vector("q", q, 7)
    return sher_fk(q) @ snake_fk(q[5], q[6])


def tip_direction(T_world_tip: np.ndarray) -> np.ndarray:
    """Unit pointing direction of the tool (its -z axis)."""
    return T_world_tip[:3, :3] @ TOOL_AXIS


@dataclass(frozen=True)
class JointAxis:
    """One elementary motion of the chain: a slide or a hinge, with its world axis."""

    kind: str
    """'slide' or 'hinge'."""
    axis_world: np.ndarray
    origin_world: np.ndarray
    joint: int
    """Index of the commanded joint (0..6 for q, 0..4 for q_eye) that drives it."""
    gain: float
    """d(elementary angle or displacement) / d(commanded joint)."""


def _tip_jacobian(axes: list[JointAxis], T_tip: np.ndarray, n: int) -> np.ndarray:
    p = T_tip[:3, 3]
    d = tip_direction(T_tip)
    J = np.zeros((6, n))
    for ax in axes:
        if ax.kind == "slide":
            J[:3, ax.joint] += ax.gain * ax.axis_world
        else:
            J[:3, ax.joint] += ax.gain * np.cross(ax.axis_world, p - ax.origin_world)
            J[3:, ax.joint] += ax.gain * np.cross(ax.axis_world, d)
    return J


def _snake_axes_world(T_base: np.ndarray, q6: float, q7: float, j6: int) -> list[JointAxis]:
    axes: list[JointAxis] = []
    frames = snake_frames(q6, q7)
    for k, axis in enumerate(snake_axes()):
        local = np.array([0.0, 1.0, 0.0]) if axis == "y" else np.array([1.0, 0.0, 0.0])
        for half in range(2):
            T = T_base @ frames[2 * k + half]
            axes.append(
                JointAxis(
                    "hinge", T[:3, :3] @ local, T[:3, 3], j6 if axis == "y" else j6 + 1, 1 / 12
                )
            )
    return axes


def tip_jacobian(q: npt.ArrayLike) -> np.ndarray:
    """Analytic 6x7 Jacobian of [tip position; tip direction] (world) with respect to q."""
    q = check_vector("q", q, 7)
    frames = sher_frames(q)
    x, y = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    z = np.array([0.0, 0.0, 1.0])

    def hinge(k: int, local: np.ndarray, joint: int, gain: float) -> JointAxis:
        return JointAxis("hinge", frames[k][:3, :3] @ local, frames[k][:3, 3], joint, gain)

    axes = [
        JointAxis("slide", y, np.zeros(3), 0, 1.0),
        JointAxis("slide", x, np.zeros(3), 1, 1.0),
        JointAxis("slide", z, np.zeros(3), 2, 1.0),
        hinge(7, y, 3, 1.0),
        hinge(8, x, 4, 1.0),
        hinge(9, x, 4, -1.0),
        hinge(10, x, 4, 1.0),
    ]
    axes += _snake_axes_world(frames[-1], q[5], q[6], 5)
    return _tip_jacobian(axes, frames[-1] @ snake_fk(q[5], q[6]), 7)


# --- The eye frame ------------------------------------------------------------------------


def rod_rotation(roll: float, pitch: float) -> np.ndarray:
    """Rotation of the shaft: Rot(y, roll)·Rot(x, pitch), equal to the chain's F7..F10."""
    return rot_y(roll) @ rot_x(pitch)


def eye_fk(q_eye: npt.ArrayLike) -> np.ndarray:
    """Sclerotomy to tool tip in the eye frame: F_rod·F_snake (seed, Fig. 12)."""
    q_eye = check_vector("q_eye", q_eye, 5)
    roll, pitch, dist, s_yaw, s_pitch = q_eye
    F_rod = transform(rod_rotation(roll, pitch), rod_rotation(roll, pitch) @ [0, 0, -dist])
    return F_rod @ snake_fk(s_yaw, s_pitch)


def eye_jacobian(q_eye: npt.ArrayLike) -> np.ndarray:
    """Analytic 6x5 Jacobian of [tip position; tip direction] (eye frame) w.r.t. q_eye."""
    q_eye = check_vector("q_eye", q_eye, 5)
    roll, pitch, dist, s_yaw, s_pitch = q_eye
    R = rod_rotation(roll, pitch)
    origin = np.zeros(3)
    axes = [
        JointAxis("hinge", np.array([0.0, 1.0, 0.0]), origin, 0, 1.0),
        JointAxis("hinge", rot_y(roll) @ [1.0, 0.0, 0.0], origin, 1, 1.0),
        JointAxis("slide", R @ TOOL_AXIS, origin, 2, 1.0),
    ]
    T_base = transform(R, R @ [0, 0, -dist])
    axes += _snake_axes_world(T_base, s_yaw, s_pitch, 3)
    return _tip_jacobian(axes, T_base @ snake_fk(s_yaw, s_pitch), 5)


def robot_to_eye_q(q: npt.ArrayLike, p_world_port: npt.ArrayLike) -> tuple[np.ndarray, float]:
    """The seed's Robot_Eye_q: joints to q_eye, and the shaft's distance from the port (m).

    ``dist`` is the depth of frame "1_2" past the sclerotomy along the tool direction; the
    second value is the lateral offset of the port from the shaft line (the RCM error).
    """
    q = check_vector("q", q, 7)
    p_port = check_vector("p_world_port", p_world_port, 3)
    T = sher_fk(q)
    offset = T[:3, :3].T @ (T[:3, 3] - p_port)
    q_eye = np.array([q[3], q[4], -offset[2], q[5], q[6]])
    return q_eye, float(np.hypot(offset[0], offset[1]))


def eye_to_robot_q(q_eye: npt.ArrayLike, p_world_port: npt.ArrayLike) -> np.ndarray:
    """The seed's Eye_Robot_q: q_eye to joints, the shaft passing through the port.

    The three stages are pure translations along world axes before F7, so the stage values
    follow linearly from where F_rod puts frame "1_2".
    """
    q_eye = check_vector("q_eye", q_eye, 5)
    p_port = check_vector("p_world_port", p_world_port, 3)
    roll, pitch, dist, s_yaw, s_pitch = q_eye
    want = p_port + rod_rotation(roll, pitch) @ [0.0, 0.0, -dist]
    have = sher_fk([0.0, 0.0, 0.0, roll, pitch])[:3, 3]
    dy, dx, dz = (want - have)[1], (want - have)[0], (want - have)[2]
    return np.array([dy, dx, dz, roll, pitch, s_yaw, s_pitch])


def check_joint_range(q: npt.ArrayLike, config: RobotConfig, tol: float = 1e-9) -> list[str]:
    """Names of joints outside their range (reported, never clipped)."""
    q = check_vector("q", q, 7)
    lo, hi = np.array(config.lower()), np.array(config.upper())
    names = list(config.limits)
    return [names[i] for i in range(7) if q[i] < lo[i] - tol or q[i] > hi[i] + tol]


def site_pose(
    model: Any, data: Any, ids: dict[str, int], name: str
) -> tuple[np.ndarray, np.ndarray]:
    """Site ``name``'s world position and rotation in MuJoCo ``data`` (copies); ``ids``
    caches the lookups (a named lookup costs several µs)."""
    site = ids.get(name)
    if site is None:
        site = ids[name] = model.site(name).id
    return data.site_xpos[site].copy(), data.site_xmat[site].reshape(3, 3).copy()


def tip_site_pose(data: Any, tip_site: int) -> tuple[np.ndarray, np.ndarray]:
    """The tip site's world position and pointing direction (``TOOL_AXIS`` turned)."""
    return data.site_xpos[tip_site].copy(), data.site_xmat[tip_site].reshape(3, 3) @ TOOL_AXIS
