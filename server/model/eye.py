"""The eye phantom registered in the world: globe, retina, sclerotomy port and lens keep-out.

The globe turns about its centre (``server/model/mjcf.py``: three hinges on the orbit's
spring-damper, ``OrbitConfig``). Its pose is a rotation ``R`` of the globe away from the
registered pose, about the centre ``c``. The *eye frame* stays the globe's own frame: at the
registered pose it has the world's axes and its origin at the port, and it turns with the
globe. A point fixed in the eye (a retina point, the lens, the port, a vessel) keeps its
eye-frame coordinates::

    p_world = c + R (p_eye + p_port0 - c),      p_eye = Rᵀ (p_world - c) + c - p_port0

Goal shaping works in the eye frame against the registered geometry, so its clamps and
cones move with whatever pose the loop maps its goals through (``EyeFrame``); the IK's hard
constraints need the world geometry at that pose (``EyeFrame.geometry``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from server.model.kinematics import check_vector, rot_y, tip_pose
from server.model.robot_config import EyeConfig, RobotConfig


@dataclass(frozen=True)
class EyeGeometry:
    """World-frame eye geometry. The eye frame has world axes and its origin at the port."""

    config: EyeConfig
    center_world: np.ndarray
    R_world_anat: np.ndarray
    """Anatomical frame: +z is the optical axis, out of the cornea."""
    port_world: np.ndarray
    lens_center_world: np.ndarray

    @property
    def retina_radius(self) -> float:
        return self.config.retina_radius_m

    @property
    def center_eye(self) -> np.ndarray:
        return self.center_world - self.port_world

    def world_to_eye(self, p_world: npt.ArrayLike) -> np.ndarray:
        return check_vector("p_world", p_world, 3) - self.port_world

    def eye_to_world(self, p_eye: npt.ArrayLike) -> np.ndarray:
        return check_vector("p_eye", p_eye, 3) + self.port_world

    def retina_depth(self, p_world: npt.ArrayLike) -> float:
        """Distance of a point inside the retina surface (> 0 inside, < 0 past it)."""
        p = check_vector("p_world", p_world, 3)
        v = p - self.center_world
        return self.retina_radius - math.sqrt(float(v @ v))

    def inward_normal(self, p_world: npt.ArrayLike) -> np.ndarray:
        """Unit normal of the retina nearest to ``p_world``, pointing into the eye."""
        p = check_vector("p_world", p_world, 3)
        v = self.center_world - p
        n = math.sqrt(float(v @ v))
        if n < 1e-12:
            raise ValueError("p_world is at the globe centre: the retina normal is undefined")
        return v / n

    def lens_metric(self, margin: float | None = None) -> np.ndarray:
        """M with ``lens_level(p) = |(p - c_L) @ M|``: ``R_world_anat`` over the lens
        semi-axes grown by ``margin`` (default ``lens_margin_m``), column by column."""
        m = self.config.lens_margin_m if margin is None else margin
        return self.R_world_anat / (np.asarray(self.config.lens_semi_axes_m) + m)

    def lens_level(self, p_world: npt.ArrayLike, margin: float | None = None) -> float:
        """Keep-out level of the lens ellipsoid grown by its margin: < 1 inside, ≥ 1 outside.

        The level is ``|D⁻¹ Rᵀ (p - c)|`` with D the grown semi-axes.
        """
        p = check_vector("p_world", p_world, 3)
        u = (p - self.lens_center_world) @ self.lens_metric(margin)
        return math.sqrt(float(u @ u))


def register_eye(config: RobotConfig) -> EyeGeometry:
    """Place the eye in the world (perfect registration, the seed's assumption).

    The anatomical frame is turned about y so that the port lies straight above the globe
    centre (its inward normal is -z, the home shaft direction). With ``center_world_m``
    unset, the globe is moved so the home shaft passes through the port and the home tip
    is ``home_tip_depth_m`` inside the retina surface.
    """
    eye = config.eye
    alpha = eye.port_polar_angle_rad
    # Port direction in the anatomical frame, turned onto world +z.
    R = rot_y(-alpha) @ _rot_z(-eye.port_azimuth_rad)
    if eye.center_world_m is None:
        p_tip = tip_pose(np.zeros(7))[:3, 3]
        center = p_tip - (eye.retina_radius_m - eye.home_tip_depth_m) * np.array([0, 0, 1.0])
    else:
        center = check_vector("eye.center_world_m", eye.center_world_m, 3)
    port = center + eye.port_radius_m * np.array([0.0, 0.0, 1.0])
    lens = center + R @ np.array([0.0, 0.0, eye.lens_center_m])
    return EyeGeometry(eye, center, R, port, lens)


def _rot_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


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
