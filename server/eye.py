"""The eye phantom registered in the world: globe, retina, sclerotomy port and lens keep-out."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from server.kinematics import check_vector, rot_y, tip_pose
from server.robot_config import EyeConfig, RobotConfig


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
