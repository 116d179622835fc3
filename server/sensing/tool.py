"""The FBG tool as the controller knows it: the sensor sets' poses and one interrogator sample.

Both sides of the plant/controller seam use these: the simulated tool (``server/plant/fbg.py``)
produces ``FbgReading`` from a ``ToolGeometry`` and the true loads, the estimator turns a
reading and the geometry back into forces. Three sensor sets (I at the snake base, II and III
up the shaft), each with three gratings; frames have z up the shaft, away from the tip.

The per-tick records are frozen msgspec Structs: they cost a fraction of a microsecond to
build, where a frozen dataclass sets each field through object.__setattr__.
"""

from __future__ import annotations

import math
from typing import Literal

import msgspec
import numpy as np
import numpy.typing as npt

from .calibration import N_SETS

SetName = Literal["I", "II", "III"]
SET_NAMES: tuple[SetName, ...] = ("I", "II", "III")
"""Sensor sets from the tip up the shaft; row order of every (3, ...) array here."""

_ROTATION_TOL = 1e-6
_AXIS_TOL = 1e-6
_POSITION_TOL_M = 1e-6


class InvalidToolGeometry(ValueError):
    """Raised when a ToolGeometry is not a straight shaft with valid frames."""


def _checked_array(name: str, value: npt.ArrayLike, shape: tuple[int, ...]) -> np.ndarray:
    """A read-only float64 copy of value, or InvalidToolGeometry if its shape or values are bad."""
    array = np.array(value, dtype=float)
    if array.shape != shape:
        raise InvalidToolGeometry(f"{name} must have shape {shape}, got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise InvalidToolGeometry(f"{name} contains non-finite values")
    array.setflags(write=False)
    return array


class ToolGeometry(msgspec.Struct, frozen=True):
    """Poses of the three sensor sets and the tip in the world, for one tick.

    Every sensor frame has its z along the shaft axis, pointing away from the tip. The
    constructor takes the arrays as given, unchecked: the simulation builds one every tick
    from the sites of one rigid shaft, whose layout its set-up jig checked. Geometry from
    outside (a jig, a test) goes through `checked` or `on_straight_shaft`.

    Attributes:
        R_world_sets: Rotations of the sets' frames, shape (3, 3, 3), sets I, II, III.
        p_world_sets: Positions of the sets, shape (3, 3), m.
        p_world_tip: Tip position (after the snake), shape (3,), m.
        n_world_contact: Registered contact normal at the tip when it touches the retina:
            unit vector along the force the tissue applies on the tool (out of the retina,
            into the vitreous). None when the tip is not in registered contact.
        p_world_port: Where the controller believes the sclerotomy is (the RCM target the
            IK holds): the sclera's force acts on the shaft there. It matters only while
            the port is below set I (the tool just through it), where set I carries the
            sclera's force too. None: the port is taken to be above set I.
    """

    R_world_sets: np.ndarray
    p_world_sets: np.ndarray
    p_world_tip: np.ndarray
    n_world_contact: np.ndarray | None = None
    p_world_port: np.ndarray | None = None

    def checked(self) -> ToolGeometry:
        """This geometry as read-only float64 copies, after checking it is a straight shaft.

        Raises:
            InvalidToolGeometry: A shape or value is wrong, a frame is not a proper rotation,
                the sets' z axes are not the shaft axis of set I, sets II and III are off that
                axis or not in the order I, II, III up it, or the contact normal is not unit.
        """
        R = _checked_array("R_world_sets", self.R_world_sets, (N_SETS, 3, 3))
        p = _checked_array("p_world_sets", self.p_world_sets, (N_SETS, 3))
        tip = _checked_array("p_world_tip", self.p_world_tip, (3,))
        n = self.n_world_contact
        if n is not None:
            n = _checked_array("n_world_contact", n, (3,))
            if abs(np.linalg.norm(n) - 1.0) > 1e-6:
                raise InvalidToolGeometry("n_world_contact must be a unit vector")
        port = self.p_world_port
        if port is not None:
            port = _checked_array("p_world_port", port, (3,))
        for R_j, name in zip(R, SET_NAMES, strict=True):
            if (
                not np.allclose(R_j.T @ R_j, np.eye(3), atol=_ROTATION_TOL)
                or np.linalg.det(R_j) < 0
            ):
                raise InvalidToolGeometry(f"R_world_{name} is not a proper rotation matrix")
        z = R[0, :, 2]
        for R_j, name in zip(R[1:], SET_NAMES[1:], strict=True):
            if R_j[:, 2] @ z < 1.0 - _AXIS_TOL:
                raise InvalidToolGeometry(f"R_world_{name} z axis is not the shaft axis of set I")
        offsets = p[1:] - p[0]
        heights = offsets @ z
        for offset, h, name in zip(offsets, heights, SET_NAMES[1:], strict=True):
            if np.linalg.norm(offset - h * z) > _POSITION_TOL_M:
                raise InvalidToolGeometry(f"p_world_{name} is not on the shaft axis through set I")
        if not 0.0 < heights[0] < heights[1]:
            raise InvalidToolGeometry("sets must be ordered I, II, III going up the shaft (+z)")
        return ToolGeometry(R, p, tip, n, port)

    @classmethod
    def on_straight_shaft(
        cls,
        R_world_shaft: npt.ArrayLike,
        p_world_I: npt.ArrayLike,
        p_world_tip: npt.ArrayLike,
        *,
        l_I_II_m: float,
        l_II_III_m: float = 0.010,
        twists_rad: tuple[float, float, float] = (0.0, 0.0, 0.0),
        n_world_contact: npt.ArrayLike | None = None,
    ) -> ToolGeometry:
        """Build and check the geometry from one shaft frame and the sensor spacings along it.

        Args:
            R_world_shaft: Shaft frame (z up the shaft, away from the tip), shape (3, 3).
            p_world_I: Position of set I, shape (3,).
            p_world_tip: Tip position, shape (3,).
            l_I_II_m: Distance from set I up to set II.
            l_II_III_m: Δl, distance from set II up to set III.
            twists_rad: Rotation of each set's frame about the shaft axis (the angle of its
                first grating), sets I, II, III.
            n_world_contact: See the class attribute.
        """
        R = np.asarray(R_world_shaft, dtype=float)
        c, s = np.cos(twists_rad), np.sin(twists_rad)
        zero, one = np.zeros(N_SETS), np.ones(N_SETS)
        R_z = np.stack([c, -s, zero, s, c, zero, zero, zero, one], axis=1).reshape(N_SETS, 3, 3)
        heights = np.array([0.0, l_I_II_m, l_I_II_m + l_II_III_m])
        return cls(
            R_world_sets=R @ R_z,
            p_world_sets=np.asarray(p_world_I, dtype=float) + heights[:, None] * R[:, 2],
            p_world_tip=np.asarray(p_world_tip),
            n_world_contact=None if n_world_contact is None else np.asarray(n_world_contact),
        ).checked()

    @property
    def z_world_shaft(self) -> np.ndarray:
        """Unit shaft axis, pointing up the shaft (away from the tip)."""
        return self.R_world_sets[0, :, 2]

    @property
    def dl_m(self) -> float:
        """Δl = |p_III - p_II|."""
        _, p_II, p_III = self.p_world_sets.tolist()
        return math.dist(p_II, p_III)


class FbgReading(msgspec.Struct, frozen=True):
    """One interrogator sample.

    Attributes:
        t: Sample time, s. Repeated readings (held between samples) share t.
        strain: ΔS, shape (3, 3): row j is set I, II, III, column i is grating i.
    """

    t: float
    strain: np.ndarray
