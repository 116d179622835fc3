"""The eye turning in its socket: its pose as a frame, and the patient's scripted motion.

The globe turns about its centre (``server/model.py``: three hinges on the orbit's
spring-damper, ``OrbitConfig``). Its pose is a rotation ``R`` of the globe away from the
registered pose, about the centre ``c``. The *eye frame* stays the globe's own frame: at the
registered pose it has the world's axes and its origin at the port, and it turns with the
globe. A point fixed in the eye (a retina point, the lens, the port, a vessel) keeps its
eye-frame coordinates::

    p_world = c + R (p_eye + p_port0 - c),      p_eye = Rᵀ (p_world - c) + c - p_port0

Goal shaping works in the eye frame against the registered geometry, so its clamps and
cones move with whatever pose the loop maps its goals through (``EyeFrame``); the IK's hard
constraints need the world geometry at that pose (``EyeFrame.geometry``).

The patient moves the orbit's rest pose (the spring's reference), and the globe follows
through the spring-damper, against the tool's sclera force: ``PatientMotion``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from server.eye import EyeGeometry
from server.protocol.commands import EYE_MOTIONS

MOTIONS = EYE_MOTIONS


def rotation_from_gimbal(angles: npt.ArrayLike) -> np.ndarray:
    """The globe's rotation for its three hinge angles (about world x, then y, then z, each
    turned by the previous: ``Rx(a) Ry(b) Rz(c)``, as MuJoCo composes one body's hinges)."""
    a, b, c = (float(v) for v in np.asarray(angles, dtype=float))
    ca, sa, cb, sb = math.cos(a), math.sin(a), math.cos(b), math.sin(b)
    cc, sc = math.cos(c), math.sin(c)
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, ca, -sa], [0.0, sa, ca]])
    Ry = np.array([[cb, 0.0, sb], [0.0, 1.0, 0.0], [-sb, 0.0, cb]])
    Rz = np.array([[cc, -sc, 0.0], [sc, cc, 0.0], [0.0, 0.0, 1.0]])
    return Rx @ Ry @ Rz


def rotation_angle(R: np.ndarray) -> float:
    """Angle of a rotation matrix, rad."""
    return math.acos(max(-1.0, min(1.0, 0.5 * (float(np.trace(R)) - 1.0))))


def rotation_taking(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """The smallest rotation that turns direction ``u`` onto direction ``v`` (Rodrigues:
    ``I + [w]× + [w]×² / (1 + c)`` with ``w = a × b``, ``c = a · b`` for unit a, b; plain
    floats, as it runs every tick of the adaptive policy)."""
    ax, ay, az = (float(x) for x in u)
    bx, by, bz = (float(x) for x in v)
    na = math.sqrt(ax * ax + ay * ay + az * az)
    nb = math.sqrt(bx * bx + by * by + bz * bz)
    ax, ay, az, bx, by, bz = ax / na, ay / na, az / na, bx / nb, by / nb, bz / nb
    wx, wy, wz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
    c = ax * bx + ay * by + az * bz
    if c <= -1.0 + 1e-12:
        raise ValueError("rotation_taking: opposite directions have no smallest rotation")
    k = 1.0 / (1.0 + c)
    return np.array(
        [
            [1.0 - k * (wy * wy + wz * wz), k * wx * wy - wz, k * wx * wz + wy],
            [k * wx * wy + wz, 1.0 - k * (wx * wx + wz * wz), k * wy * wz - wx],
            [k * wx * wz - wy, k * wy * wz + wx, 1.0 - k * (wx * wx + wy * wy)],
        ]
    )


class EyeFrame:
    """The eye frame at a pose ``R`` of the globe about its centre (see the module text)."""

    def __init__(self, eye: EyeGeometry, R: npt.ArrayLike | None = None):
        self.rest = eye
        self._c = eye.center_world
        self._offset = eye.center_world - eye.port_world  # c - p_port0
        self.set_rotation(np.eye(3) if R is None else R)

    def set_rotation(self, R: npt.ArrayLike) -> None:
        self.R = np.array(R, dtype=float).reshape(3, 3)
        self._geometry: EyeGeometry | None = None

    @property
    def port_world(self) -> np.ndarray:
        return self._c - self.R @ self._offset

    def to_world(self, p_eye: npt.ArrayLike) -> np.ndarray:
        return self._c + self.R @ (np.asarray(p_eye, dtype=float) - self._offset)

    def to_eye(self, p_world: npt.ArrayLike) -> np.ndarray:
        return (np.asarray(p_world, dtype=float) - self._c) @ self.R + self._offset

    def dir_to_world(self, d_eye: npt.ArrayLike) -> np.ndarray:
        return self.R @ np.asarray(d_eye, dtype=float)

    def dir_to_eye(self, d_world: npt.ArrayLike) -> np.ndarray:
        return np.asarray(d_world, dtype=float) @ self.R

    def geometry(self) -> EyeGeometry:
        """The world geometry at this pose: port, lens and anatomical frame turned."""
        if self._geometry is None:
            rest, R, c = self.rest, self.R, self._c
            self._geometry = EyeGeometry(
                rest.config,
                c,
                R @ rest.R_world_anat,
                c + R @ (rest.port_world - c),
                c + R @ (rest.lens_center_world - c),
            )
        return self._geometry


@dataclass(frozen=True)
class PatientMotionConfig:
    """The scripted patient motion: the orbit's rest pose as a function of time.

    Axes are world axes at the registered pose (gimbal angles of the orbit's hinges). About
    y the port (straight above the centre) moves along x; about x, along y. A turn about z
    (the port's own axis) does not move the port and is left out.
    """

    motion: str = "still"
    """One of ``MOTIONS``."""
    drift_deg: float = 3.0
    drift_s: float = 8.0
    """The drift ramps (smoothly) to ``drift_deg`` about ``drift_axis`` over this time."""
    drift_axis: tuple[float, float, float] = (0.0, 1.0, 0.0)
    oscillation_deg: float = 1.0
    oscillation_hz: float = 0.25
    oscillation_axis: tuple[float, float, float] = (1.0, 0.0, 0.0)
    saccade_deg: float = 5.0
    saccade_at_s: float = 9.0
    """When the saccade-like step starts (in ``scripted``; ``saccade`` alone starts at 0.5 s)."""
    saccade_s: float = 0.05
    """Its duration: a minimum-jerk step."""
    saccade_axis: tuple[float, float, float] = (0.0, 1.0, 0.0)


def _ramp(x: float) -> float:
    """Minimum-jerk step 0 → 1 over x in [0, 1]."""
    x = min(max(x, 0.0), 1.0)
    return x * x * x * (10.0 + x * (-15.0 + 6.0 * x))


class PatientMotion:
    """The orbit's rest pose (gimbal angles, rad) at time ``t`` since the motion started."""

    def __init__(self, config: PatientMotionConfig):
        if config.motion not in MOTIONS:
            raise ValueError(f"patient motion must be one of {', '.join(MOTIONS)}")
        self.config = config
        self.motion = config.motion
        self.t0 = 0.0

    def start(self, motion: str, t: float) -> None:
        if motion not in MOTIONS:
            raise ValueError(f"patient motion must be one of {', '.join(MOTIONS)}")
        self.motion, self.t0 = motion, t

    def rest_angles(self, t: float) -> np.ndarray:
        c, m = self.config, self.motion
        s = t - self.t0
        out = np.zeros(3)
        if m == "still":
            return out
        deg = math.pi / 180.0
        if m in ("drift", "scripted"):
            out += c.drift_deg * deg * _ramp(s / c.drift_s) * np.asarray(c.drift_axis)
        if m in ("oscillation", "scripted"):
            w = 2.0 * math.pi * c.oscillation_hz
            out += c.oscillation_deg * deg * math.sin(w * s) * np.asarray(c.oscillation_axis)
        if m in ("saccade", "scripted"):
            at = c.saccade_at_s if m == "scripted" else 0.5
            out += c.saccade_deg * deg * _ramp((s - at) / c.saccade_s) * np.asarray(c.saccade_axis)
        return out


__all__ = [
    "MOTIONS",
    "EyeFrame",
    "PatientMotion",
    "PatientMotionConfig",
    "rotation_angle",
    "rotation_from_gimbal",
    "rotation_taking",
]
