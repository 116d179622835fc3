"""Scene coordinates: the eye frame in millimetres, and the quaternion helpers the scene needs.

The page draws everything in the eye frame (world axes, origin at the sclerotomy port) scaled
to millimetres: the globe is 24 mm across, so cameras, gizmos, arrow radii and near planes get
human-sized numbers, and a gizmo pose read in the scene is one step away from the
``set_goal(p_eye_mm)`` argument. Quaternions are ``wxyz`` (MuJoCo and viser).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import viser.transforms as vtf

MM_PER_M = 1000.0

TOOL_AXIS_LOCAL = np.array([0.0, 0.0, -1.0])
"""A goal frame's pointing direction in its own axes: the home tool points down (-z)."""


@dataclass(frozen=True)
class SceneFrame:
    """Maps world metres to scene units and back.

    Attributes:
        origin_world: The world point drawn at the scene origin, m.
        port_world: The sclerotomy port (the eye frame's origin), m.
        scale: Scene units per metre.
    """

    origin_world: np.ndarray
    port_world: np.ndarray
    scale: float = MM_PER_M

    @classmethod
    def eye_mm(cls, port_world: npt.ArrayLike) -> SceneFrame:
        """The page's frame: origin at the port, millimetres."""
        port = np.asarray(port_world, dtype=float).copy()
        return cls(origin_world=port, port_world=port)

    def from_world(self, p_world: npt.ArrayLike) -> np.ndarray:
        """World point(s) (..., 3) in m → scene units."""
        return (np.asarray(p_world, dtype=float) - self.origin_world) * self.scale

    def from_eye(self, p_eye: npt.ArrayLike) -> np.ndarray:
        """Eye-frame point(s) (..., 3) in m → scene units."""
        return self.from_world(np.asarray(p_eye, dtype=float) + self.port_world)

    def length(self, metres: float) -> float:
        """A length in m → scene units."""
        return metres * self.scale

    def to_eye_mm(self, p_scene: npt.ArrayLike) -> np.ndarray:
        """Scene point(s) → eye frame in mm, the unit of ``CommandApi.set_goal``."""
        p_world = np.asarray(p_scene, dtype=float) / self.scale + self.origin_world
        return (p_world - self.port_world) * MM_PER_M


def quat_multiply(a: npt.ArrayLike, b: npt.ArrayLike) -> np.ndarray:
    """Hamilton product a ⊗ b of (..., 4) wxyz quaternions (broadcasting)."""
    return (vtf.SO3(np.asarray(a, dtype=float)) @ vtf.SO3(np.asarray(b, dtype=float))).wxyz


def quat_rotate(q: npt.ArrayLike, v: npt.ArrayLike) -> np.ndarray:
    """Rotate vector(s) v (..., 3) by unit quaternion(s) q (..., 4)."""
    return vtf.SO3(np.asarray(q, dtype=float)).apply(np.asarray(v, dtype=float))


def quat_from_dir(direction: npt.ArrayLike) -> np.ndarray:
    """The smallest rotation taking ``TOOL_AXIS_LOCAL`` onto ``direction`` (wxyz)."""
    d = np.asarray(direction, dtype=float)
    n = float(np.linalg.norm(d))
    if not np.isfinite(n) or n < 1e-12:
        return np.array([1.0, 0.0, 0.0, 0.0])
    d = d / n
    a = TOOL_AXIS_LOCAL
    c = float(a @ d)
    if c < -1.0 + 1e-9:  # Opposite: turn half a revolution about x.
        return np.array([0.0, 1.0, 0.0, 0.0])
    axis = np.cross(a, d)
    q = np.array([1.0 + c, *axis])
    return q / np.linalg.norm(q)


def dir_from_quat(q: npt.ArrayLike) -> np.ndarray:
    """The pointing direction of a goal frame with orientation q (inverse of quat_from_dir)."""
    return quat_rotate(q, TOOL_AXIS_LOCAL)


def quat_from_matrix(R: npt.ArrayLike) -> np.ndarray:
    """Rotation matrix → unit wxyz quaternion (w ≥ 0)."""
    q = vtf.SO3.from_matrix(np.asarray(R, dtype=float)).wxyz
    return q if q[0] >= 0.0 else -q
