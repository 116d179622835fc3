"""Simulated FBG force-sensing tool: sensor-set geometry, applied loads and the interrogator.

The tool shaft is a straight rigid rod that points along -z of every sensor frame. Set I sits
inside the eye at the snake base; sets II and III sit outside the eye, II nearer the eye, III
a further Δl up the shaft. Each set has three gratings at 120° around the fiber bundle and
reads ΔS_j ∈ R^3 (strain; Bragg shift over λ(1 - p_e)). With the seed's notation:

    set I:          ΔS_I = K_I [F_Ix, F_Iy]^T,    F_I = R_world_I^T F_t
    sets II, III:   ΔS_j = K_j [τ_jx, τ_jy]^T,    τ_j = R_world_j^T ((p_t - p_j) × F_t
                                                              + (p_s - p_j) × F_s)

where F_t is the force the tissue applies on the tip and F_s the force the sclera applies on
the shaft at p_s (world frame, N). A load acts on a set only if it is applied distal to it.
On top of that the simulator adds, per set j and grating i,

    ΔS_ji += b_ji + c_ax F_axial,j + α_T T_j(t) + w_ji,

a constant bias b, the axial strain (common mode), a temperature random walk T_j (common
mode, α_T ≈ 8.3 µε/K at 1550 nm) and white noise w whose force/moment equivalent matches real
tools (docs/force_model.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import Literal, NamedTuple

import numpy as np
import numpy.typing as npt

from .calibration import N_GRATINGS, N_SETS, FbgCalibration

SetName = Literal["I", "II", "III"]
SET_NAMES: tuple[SetName, ...] = ("I", "II", "III")
"""Sensor sets from the tip up the shaft; row order of every (3, ...) array here."""

GratingFault = Literal["stuck", "zero", "nan"]
"""Injectable grating faults: hold the last value, read 0, read NaN."""

_ROTATION_TOL = 1e-6
_AXIS_TOL = 1e-6
_POSITION_TOL_M = 1e-6

# Per-tick arithmetic. Every product that numpy evaluates with BLAS or einsum (dot,
# matrix-vector, matrix-matrix) stays a numpy call on equivalent operands: BLAS may fuse
# multiply-adds, which plain Python floats cannot reproduce. Where every set has the same
# rotation, the sets' matrix-vector products are one np.matvec over a stack of vectors, and
# several dot products one np.vecdot: numpy evaluates both as the same BLAS call per vector
# (gemv, and the dot of ndarray.dot and of `@` on vectors). Elementwise arithmetic and cross
# products (elementwise in numpy too) are plain floats, which is bit-identical and avoids
# numpy's per-call overhead on 3-vectors. Results thus match the plain numpy formulation bit
# for bit.

_FAST_SLACK = 1e-3
"""Share of each tolerance that the plain-float geometry checks keep in reserve.

Their dot products can differ from numpy's in the last bits (about 1e-15 of the coordinates),
far less than this, so geometry they accept is geometry the numpy reference checks accept.
Anything else, within the slack of a limit or invalid, is decided by the reference checks."""
_FAST_MAX_OFFSET_M = 1e3
"""The plain-float checks only take sets II and III within this of set I (|.|_1): rounding is
relative to the offsets."""

Vec3 = tuple[float, float, float]


class _PlainGeometry(NamedTuple):
    """Positions and shaft axis of a ToolGeometry as plain floats, for per-tick arithmetic."""

    positions: tuple[Vec3, Vec3, Vec3]
    """p_world_j for sets I, II, III."""
    tip: Vec3
    z: Vec3
    """Shaft axis, R_world_I[:, 2]."""
    same_rotation: bool
    """R_world_I, II and III are bit-identical C-ordered arrays (sites on one rigid shaft)."""


class _PlainLoads(NamedTuple):
    """ToolLoads as plain floats."""

    f_tip: Vec3
    f_sclera: Vec3
    p_sclera: Vec3 | None


class InvalidToolGeometry(ValueError):
    """Raised when a ToolGeometry is not a straight shaft with valid frames."""


class InvalidToolLoads(ValueError):
    """Raised when ToolLoads are malformed (shape, non-finite, sclera force without point)."""


def _norm(x: np.ndarray) -> float:
    """np.linalg.norm of a 1-D float array: the same sqrt(x · x), without its overhead."""
    return math.sqrt(x.dot(x))


def _cross(a: Vec3, b: Vec3) -> Vec3:
    """a × b with np.cross's arithmetic (np.cross costs ~15 µs on 3-vectors)."""
    a0, a1, a2 = a
    b0, b1, b2 = b
    return (a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0)


def _vector(
    name: str,
    value: npt.ArrayLike,
    shape: tuple[int, ...],
    error: type[ValueError] = InvalidToolGeometry,
) -> np.ndarray:
    array = np.array(value, dtype=float)
    if array.shape != shape:
        raise error(f"{name} must have shape {shape}, got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise error(f"{name} contains non-finite values")
    array.setflags(write=False)
    return array


@dataclass(frozen=True)
class ToolGeometry:
    """Poses of the three sensor sets and the tip in the world, for one tick.

    Every sensor frame has its z along the shaft axis, pointing away from the tip. Arrays are
    copied and made read-only.

    Attributes:
        R_world_I: Rotation of set I's frame, shape (3, 3).
        p_world_I: Position of set I, shape (3,), m.
        R_world_II: Rotation of set II's frame.
        p_world_II: Position of set II.
        R_world_III: Rotation of set III's frame.
        p_world_III: Position of set III.
        p_world_tip: Tip position (after the snake), m.
        n_world_contact: Registered contact normal at the tip when it touches the retina:
            unit vector along the force the tissue applies on the tool (out of the retina,
            into the vitreous). None when the tip is not in registered contact.
    """

    R_world_I: np.ndarray
    p_world_I: np.ndarray
    R_world_II: np.ndarray
    p_world_II: np.ndarray
    R_world_III: np.ndarray
    p_world_III: np.ndarray
    p_world_tip: np.ndarray
    n_world_contact: np.ndarray | None = None

    def __post_init__(self) -> None:
        # Fast path: convert each array once and check it in plain floats. It accepts only
        # geometry that `_validate` accepts too; anything else (every invalid input included)
        # goes through `_validate`, which raises the precise error.
        arrays = _geometry_arrays(self)
        plain = None if arrays is None else _checked_plain_geometry(arrays)
        if arrays is None or plain is None:
            self._validate()
            return
        for name, array in zip(_GEOMETRY_FIELDS, arrays, strict=True):
            if array is not None:
                array.setflags(write=False)
                object.__setattr__(self, name, array)
        object.__setattr__(self, "_plain", plain)
        object.__setattr__(self, "_dl", _norm(self.p_world_III - self.p_world_II))

    @classmethod
    def _trusted(
        cls,
        R_world_I: np.ndarray,
        p_world_I: np.ndarray,
        R_world_II: np.ndarray,
        p_world_II: np.ndarray,
        R_world_III: np.ndarray,
        p_world_III: np.ndarray,
        p_world_tip: np.ndarray,
        n_world_contact: np.ndarray | None = None,
    ) -> ToolGeometry:
        """The constructor for the poses of a rigid-body simulation, every tick: no copies, and
        no checks of what the rigid shaft keeps (proper frames, sets in order on one axis, a
        unit normal); validate its layout once with the constructor.

        Every argument must be a float64 array of its field's shape that the caller no longer
        writes to; the arrays are made read-only in place. Non-finite positions go through
        the constructor, which raises.
        """
        positions = (
            tuple(p_world_I.tolist()),
            tuple(p_world_II.tolist()),
            tuple(p_world_III.tolist()),
        )
        tip = tuple(p_world_tip.tolist())
        # A sum of floats is finite only if every term is.
        if not math.isfinite(sum(positions[0]) + sum(positions[1]) + sum(positions[2]) + sum(tip)):
            return cls(
                R_world_I,
                p_world_I,
                R_world_II,
                p_world_II,
                R_world_III,
                p_world_III,
                p_world_tip,
                n_world_contact,
            )
        plain = _PlainGeometry(
            positions,
            tip,
            tuple(R_world_I[:, 2].tolist()),
            _same_rotation(R_world_I, R_world_II, R_world_III),
        )
        for array in (R_world_I, R_world_II, R_world_III, p_world_I, p_world_II, p_world_III):
            array.setflags(write=False)
        p_world_tip.setflags(write=False)
        if n_world_contact is not None:
            n_world_contact.setflags(write=False)
        geometry = object.__new__(cls)  # frozen: fill the instance dict as __post_init__ does
        geometry.__dict__.update(
            R_world_I=R_world_I,
            p_world_I=p_world_I,
            R_world_II=R_world_II,
            p_world_II=p_world_II,
            R_world_III=R_world_III,
            p_world_III=p_world_III,
            p_world_tip=p_world_tip,
            n_world_contact=n_world_contact,
            _plain=plain,
            _dl=_norm(p_world_III - p_world_II),
        )
        return geometry

    def _validate(self) -> None:
        """Reference checks: store read-only copies of the arrays, or raise InvalidToolGeometry."""
        for name in ("R_world_I", "R_world_II", "R_world_III"):
            R = _vector(name, getattr(self, name), (3, 3))
            if not np.allclose(R.T @ R, np.eye(3), atol=_ROTATION_TOL) or np.linalg.det(R) < 0:
                raise InvalidToolGeometry(f"{name} is not a proper rotation matrix")
            object.__setattr__(self, name, R)
        for name in ("p_world_I", "p_world_II", "p_world_III", "p_world_tip"):
            object.__setattr__(self, name, _vector(name, getattr(self, name), (3,)))
        if self.n_world_contact is not None:
            n = _vector("n_world_contact", self.n_world_contact, (3,))
            if abs(np.linalg.norm(n) - 1.0) > 1e-6:
                raise InvalidToolGeometry("n_world_contact must be a unit vector")
            object.__setattr__(self, "n_world_contact", n)
        z = self.R_world_I[:, 2]
        for name in ("R_world_II", "R_world_III"):
            if float(getattr(self, name)[:, 2] @ z) < 1.0 - _AXIS_TOL:
                raise InvalidToolGeometry(f"{name} z axis is not the shaft axis of set I")
        for name in ("p_world_II", "p_world_III"):
            offset = getattr(self, name) - self.p_world_I
            if np.linalg.norm(offset - (offset @ z) * z) > _POSITION_TOL_M:
                raise InvalidToolGeometry(f"{name} is not on the shaft axis through set I")
        if (
            not 0.0
            < (self.p_world_II - self.p_world_I) @ z
            < (self.p_world_III - self.p_world_I) @ z
        ):
            raise InvalidToolGeometry("sets must be ordered I, II, III going up the shaft (+z)")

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
        """Build the geometry from one shaft frame and the sensor spacings along it.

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
        p_I = np.asarray(p_world_I, dtype=float)
        z = R[:, 2]

        def twisted(angle: float) -> np.ndarray:
            c, s = math.cos(angle), math.sin(angle)
            return R @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

        return cls(
            R_world_I=twisted(twists_rad[0]),
            p_world_I=p_I,
            R_world_II=twisted(twists_rad[1]),
            p_world_II=p_I + l_I_II_m * z,
            R_world_III=twisted(twists_rad[2]),
            p_world_III=p_I + (l_I_II_m + l_II_III_m) * z,
            p_world_tip=np.asarray(p_world_tip, dtype=float),
            n_world_contact=None if n_world_contact is None else np.asarray(n_world_contact),
        )

    @property
    def rotations(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """R_world_j for sets I, II, III."""
        return self.R_world_I, self.R_world_II, self.R_world_III

    @property
    def positions(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """p_world_j for sets I, II, III."""
        return self.p_world_I, self.p_world_II, self.p_world_III

    @property
    def z_world_shaft(self) -> np.ndarray:
        """Unit shaft axis, pointing up the shaft (away from the tip)."""
        return self.R_world_I[:, 2]

    @property
    def dl_m(self) -> float:
        """Δl = |p_III - p_II|."""
        return self._dl

    @cached_property
    def _dl(self) -> float:
        """dl_m (the fast path of __post_init__ sets it)."""
        return _norm(self.p_world_III - self.p_world_II)

    @cached_property
    def _plain(self) -> _PlainGeometry:
        """Positions and shaft axis as plain floats (the fast path of __post_init__ sets it)."""
        p_I, p_II, p_III = (tuple(p.tolist()) for p in self.positions)
        return _PlainGeometry(
            positions=(p_I, p_II, p_III),
            tip=tuple(self.p_world_tip.tolist()),
            z=tuple(self.z_world_shaft.tolist()),
            same_rotation=_same_rotation(self.R_world_I, self.R_world_II, self.R_world_III),
        )


_GEOMETRY_FIELDS = (
    "R_world_I",
    "p_world_I",
    "R_world_II",
    "p_world_II",
    "R_world_III",
    "p_world_III",
    "p_world_tip",
    "n_world_contact",
)
_GeometryArrays = tuple[
    np.ndarray,
    np.ndarray,
    np.ndarray,
    np.ndarray,
    np.ndarray,
    np.ndarray,
    np.ndarray,
    np.ndarray | None,
]


def _geometry_arrays(g: ToolGeometry) -> _GeometryArrays | None:
    """Copies of the geometry's arrays (in _GEOMETRY_FIELDS order), or None unless each is a
    float64 array of the right shape: the reference checks then convert and report."""
    R_I = _float64_copy(g.R_world_I)
    p_I = _float64_copy(g.p_world_I)
    R_II = _float64_copy(g.R_world_II)
    p_II = _float64_copy(g.p_world_II)
    R_III = _float64_copy(g.R_world_III)
    p_III = _float64_copy(g.p_world_III)
    p_t = _float64_copy(g.p_world_tip)
    n = None if g.n_world_contact is None else _float64_copy(g.n_world_contact)
    if R_I is None or R_II is None or R_III is None:
        return None
    if p_I is None or p_II is None or p_III is None or p_t is None:
        return None
    if n is None and g.n_world_contact is not None:
        return None
    if R_I.shape != (3, 3) or R_II.shape != (3, 3) or R_III.shape != (3, 3):
        return None
    if p_I.shape != (3,) or p_II.shape != (3,) or p_III.shape != (3,) or p_t.shape != (3,):
        return None
    if n is not None and n.shape != (3,):
        return None
    return R_I, p_I, R_II, p_II, R_III, p_III, p_t, n


_FLOAT64 = np.dtype(np.float64)


def _float64_copy(value: object) -> np.ndarray | None:
    """np.array(value, dtype=float) when value is a float64 array, which that converts silently
    and never fails on; None for anything else (lists, other dtypes, ...), which the reference
    checks convert themselves, with their warnings and errors in their order."""
    if type(value) is np.ndarray and value.dtype is _FLOAT64:
        return np.array(value, dtype=float)
    return None


def _checked_plain_geometry(arrays: _GeometryArrays) -> _PlainGeometry | None:
    """The plain-float geometry if it passes ToolGeometry's checks with `_FAST_SLACK` to
    spare, else None. Every comparison is written so that NaN fails it."""
    R_I, p_I, R_II, p_II, R_III, p_III, p_t, n = arrays
    rows_I = R_I.tolist()
    if not _clearly_rotation(rows_I):
        return None
    z: Vec3 = (rows_I[0][2], rows_I[1][2], rows_I[2][2])
    same_rotation = _same_rotation(R_I, R_II, R_III)
    if not same_rotation:  # else R_II and R_III pass the same checks as R_I
        for R in (R_II, R_III):
            rows = R.tolist()
            if not (_clearly_rotation(rows) and _clearly_along(rows, z)):
                return None
    positions = (tuple(p_I.tolist()), tuple(p_II.tolist()), tuple(p_III.tolist()))
    tip = tuple(p_t.tolist())
    if not math.isfinite(tip[0] + tip[1] + tip[2]):  # finite terms only give a finite sum
        return None
    if n is not None:
        n0, n1, n2 = n.tolist()
        if not abs(math.sqrt(n0 * n0 + n1 * n1 + n2 * n2) - 1.0) <= (1.0 - _FAST_SLACK) * 1e-6:
            return None
    if not _clearly_on_axis_in_order(positions, z):
        return None
    return _PlainGeometry(positions, tip, z, same_rotation)


def _same_rotation(R_I: np.ndarray, R_II: np.ndarray, R_III: np.ndarray) -> bool:
    """Whether the three rotations are the same C-ordered array, bit for bit."""
    if R_II is R_I and R_III is R_I:  # one array for all three
        return R_I.flags.c_contiguous
    if not (R_I.flags.c_contiguous and R_II.flags.c_contiguous and R_III.flags.c_contiguous):
        return False
    return R_I.tobytes() == R_II.tobytes() == R_III.tobytes()


def _clearly_rotation(rows: list[list[float]]) -> bool:
    """Orthonormal columns within the atol of the reference np.allclose (whose rtol only widens
    the diagonal), and right-handed: det = x · (y × z), about +1 then."""
    tol = (1.0 - _FAST_SLACK) * _ROTATION_TOL
    (x0, y0, z0), (x1, y1, z1), (x2, y2, z2) = rows
    return (
        abs(x0 * x0 + x1 * x1 + x2 * x2 - 1.0) <= tol
        and abs(y0 * y0 + y1 * y1 + y2 * y2 - 1.0) <= tol
        and abs(z0 * z0 + z1 * z1 + z2 * z2 - 1.0) <= tol
        and abs(x0 * y0 + x1 * y1 + x2 * y2) <= tol
        and abs(x0 * z0 + x1 * z1 + x2 * z2) <= tol
        and abs(y0 * z0 + y1 * z1 + y2 * z2) <= tol
        and x0 * (y1 * z2 - y2 * z1) + x1 * (y2 * z0 - y0 * z2) + x2 * (y0 * z1 - y1 * z0) > 0.0
    )


def _clearly_along(rows: list[list[float]], z: Vec3) -> bool:
    """The frame's z column is the shaft axis z."""
    cos = rows[0][2] * z[0] + rows[1][2] * z[1] + rows[2][2] * z[2]
    return cos >= 1.0 - (1.0 - _FAST_SLACK) * _AXIS_TOL


def _clearly_on_axis_in_order(positions: tuple[Vec3, Vec3, Vec3], z: Vec3) -> bool:
    """Sets II and III on the shaft axis through set I, in the order I, II, III up the shaft,
    and within _FAST_MAX_OFFSET_M of it (which also makes all three positions finite)."""
    (p0, p1, p2), *others = positions
    z0, z1, z2 = z
    tol = (1.0 - _FAST_SLACK) * _POSITION_TOL_M
    heights = []
    for q0, q1, q2 in others:
        o0, o1, o2 = q0 - p0, q1 - p1, q2 - p2
        if not abs(o0) + abs(o1) + abs(o2) < _FAST_MAX_OFFSET_M:
            return False
        h = o0 * z0 + o1 * z1 + o2 * z2
        r0, r1, r2 = o0 - h * z0, o1 - h * z1, o2 - h * z2
        if not r0 * r0 + r1 * r1 + r2 * r2 <= tol * tol:
            return False
        heights.append(h)
    margin = _FAST_SLACK * _POSITION_TOL_M
    return heights[0] > margin and heights[1] - heights[0] > margin


@dataclass(frozen=True)
class ToolLoads:
    """External loads on the tool (ground truth for the simulator), world frame, N.

    Attributes:
        f_world_tip: Force the tissue applies on the tip, shape (3,).
        f_world_sclera: Force the sclera applies on the shaft, shape (3,).
        p_world_sclera: Where the sclera force acts; required when it is non-zero.
    """

    f_world_tip: np.ndarray = field(default_factory=lambda: np.zeros(3))
    f_world_sclera: np.ndarray = field(default_factory=lambda: np.zeros(3))
    p_world_sclera: np.ndarray | None = None

    def __post_init__(self) -> None:
        # Fast path for well-formed loads; anything else goes through `_validate`, which
        # raises the precise error.
        arrays = _loads_arrays(self)
        plain = None if arrays is None else _checked_plain_loads(*arrays)
        if arrays is None or plain is None:
            self._validate()
            return
        for name, array in zip(_LOADS_FIELDS, arrays, strict=True):
            if array is not None:
                array.setflags(write=False)
                object.__setattr__(self, name, array)
        object.__setattr__(self, "_plain", plain)

    @classmethod
    def _trusted(
        cls, f_world_tip: np.ndarray, f_world_sclera: np.ndarray, p_world_sclera: np.ndarray | None
    ) -> ToolLoads:
        """The constructor for float64 arrays of shape (3,), such as the simulation's contact
        truth, every tick: the same checks and loads, without the frozen dataclass's per-field
        dispatch. The arrays are copied, so the caller's stay writable. Loads the checks do not
        accept go through the constructor, which raises the precise error."""
        f_t, f_s = f_world_tip.copy(), f_world_sclera.copy()
        p_s = None if p_world_sclera is None else p_world_sclera.copy()
        plain = _checked_plain_loads(f_t, f_s, p_s)
        if plain is None:
            return cls(f_t, f_s, p_s)
        f_t.setflags(write=False)
        f_s.setflags(write=False)
        if p_s is not None:
            p_s.setflags(write=False)
        loads = object.__new__(cls)  # frozen: fill the instance dict as __post_init__ does
        loads.__dict__.update(f_world_tip=f_t, f_world_sclera=f_s, p_world_sclera=p_s, _plain=plain)
        return loads

    def _validate(self) -> None:
        """Reference checks: store read-only copies of the arrays, or raise InvalidToolLoads."""
        f_t = _vector("f_world_tip", self.f_world_tip, (3,), InvalidToolLoads)
        f_s = _vector("f_world_sclera", self.f_world_sclera, (3,), InvalidToolLoads)
        object.__setattr__(self, "f_world_tip", f_t)
        object.__setattr__(self, "f_world_sclera", f_s)
        if self.p_world_sclera is not None:
            p_s = _vector("p_world_sclera", self.p_world_sclera, (3,), InvalidToolLoads)
            object.__setattr__(self, "p_world_sclera", p_s)
        elif np.any(f_s != 0.0):
            raise InvalidToolLoads("a non-zero sclera force needs p_world_sclera")

    @cached_property
    def _plain(self) -> _PlainLoads:
        """The loads as plain floats (the fast path of __post_init__ sets it)."""
        p_s = self.p_world_sclera
        return _PlainLoads(
            tuple(self.f_world_tip.tolist()),
            tuple(self.f_world_sclera.tolist()),
            None if p_s is None else tuple(p_s.tolist()),
        )


_LOADS_FIELDS = ("f_world_tip", "f_world_sclera", "p_world_sclera")


def _loads_arrays(loads: ToolLoads) -> tuple[np.ndarray, np.ndarray, np.ndarray | None] | None:
    """Copies of the loads' arrays, or None unless each is a float64 array of shape (3,)."""
    f_t = _float64_copy(loads.f_world_tip)
    f_s = _float64_copy(loads.f_world_sclera)
    p_s = None if loads.p_world_sclera is None else _float64_copy(loads.p_world_sclera)
    if f_t is None or f_s is None or (p_s is None and loads.p_world_sclera is not None):
        return None
    if f_t.shape != (3,) or f_s.shape != (3,) or (p_s is not None and p_s.shape != (3,)):
        return None
    return f_t, f_s, p_s


def _checked_plain_loads(
    f_t: np.ndarray, f_s: np.ndarray, p_s: np.ndarray | None
) -> _PlainLoads | None:
    """The loads as plain floats if finite and with a sclera point unless the sclera force is
    zero, else None."""
    plain = _PlainLoads(
        tuple(f_t.tolist()), tuple(f_s.tolist()), None if p_s is None else tuple(p_s.tolist())
    )
    # A sum of floats is finite only if every term is.
    if not math.isfinite(sum((*plain.f_tip, *plain.f_sclera, *(plain.p_sclera or ())))):
        return None
    if plain.p_sclera is None and any(plain.f_sclera):
        return None
    return plain


_SET_OF_GRATING = tuple(j for j in range(N_SETS) for _ in range(N_GRATINGS))
"""Set index of each grating in a flattened (set by set) reading."""
_NO_LOADS = ToolLoads()
"""No external loads (the arrays are read-only, so one instance serves every read)."""


def sensed_loads(geometry: ToolGeometry, loads: ToolLoads) -> tuple[np.ndarray, np.ndarray]:
    """What each set is strained by: its transverse load and the axial force through it.

    Args:
        geometry: Sensor poses.
        loads: External loads.

    Returns:
        (transverse, axial): transverse has shape (3, 2) with rows [F_Ix, F_Iy] (N) and
        [τ_jx, τ_jy] (N·m) for j = II, III, each in its own frame; axial has shape (3,), the
        force along the shaft carried by each set (N).
    """
    transverse, axial = _sensed_loads(geometry, loads)
    return transverse, np.array(axial)


def _sensed_loads(geometry: ToolGeometry, loads: ToolLoads) -> tuple[np.ndarray, list[float]]:
    """`sensed_loads`, with the axial forces as a list and transverse an array of its own.

    See the note on bit-identical arithmetic at the top: sums and cross products are plain
    floats, the dot and matrix-vector products numpy calls.
    """
    g, plain_loads = geometry._plain, loads._plain
    z0, z1, z2 = g.z
    # (force, point, bit) flat; the bits mark the forces distal to a set.
    forces = [(*plain_loads.f_tip, *g.tip, 1)]
    if plain_loads.p_sclera is not None:
        forces.append((*plain_loads.f_sclera, *plain_loads.p_sclera, 2))
    # Rows of `vectors`: set I's distal force, the moments of II and III, then each total
    # distal force once for each distinct set of distal loads; flat, to make one array.
    flat: list[float] = []
    totals: list[Vec3] = []
    total_of_set: list[int] = []
    previous = -1  # the distal forces of the set below
    for j, (p0, p1, p2) in enumerate(g.positions):
        # Only loads applied distal to the set (toward the tip, -z) strain it: (q - p) · z < 0.
        distal = 0
        f0 = f1 = f2 = t0 = t1 = t2 = 0.0
        for a0, a1, a2, q0, q1, q2, bit in forces:
            r0, r1, r2 = q0 - p0, q1 - p1, q2 - p2
            height = r0 * z0 + r1 * z1 + r2 * z2
            # numpy's BLAS dot rounds differently in the last bits (< 1e-15 |r|): when the sign
            # of the plain-float sum could differ, numpy's (q - p) @ z decides.
            if height * height <= 1e-24 * (r0 * r0 + r1 * r1 + r2 * r2):
                height = float(np.array([r0, r1, r2]) @ geometry.z_world_shaft)
            if height < 0.0:
                distal |= bit
                f0, f1, f2 = f0 + a0, f1 + a1, f2 + a2
                t0 += r1 * a2 - r2 * a1  # + r × f, as _cross(r, f)
                t1 += r2 * a0 - r0 * a2
                t2 += r0 * a1 - r1 * a0
        if distal != previous:  # else the same loads as the set below: the same force
            totals.append((f0, f1, f2))
            previous = distal
        total_of_set.append(len(totals) - 1)
        flat.extend((f0, f1, f2) if j == 0 else (t0, t1, t2))
    for total in totals:
        flat.extend(total)
    vectors = np.array(flat).reshape(-1, 3)
    z = geometry.z_world_shaft
    axial_of_total = np.vecdot(vectors[N_SETS:], z).tolist()  # total @ z for each
    axial = [axial_of_total[k] for k in total_of_set]
    if g.same_rotation:
        transverse = np.matvec(geometry.R_world_I.T, vectors[:N_SETS])[:, :2].copy()
    else:
        transverse = np.array(
            [(R.T @ load)[:2] for R, load in zip(geometry.rotations, vectors[:N_SETS], strict=True)]
        )
    return transverse, axial


@dataclass(frozen=True)
class FbgReading:
    """One interrogator sample.

    Attributes:
        t: Sample time, s. Repeated readings (held between samples) share t.
        strain: ΔS, shape (3, 3): row j is set I, II, III, column i is grating i.
    """

    t: float
    strain: np.ndarray

    def __post_init__(self) -> None:
        strain = np.array(self.strain, dtype=float)
        if strain.shape != (N_SETS, N_GRATINGS):
            raise ValueError(f"strain must have shape (3, 3), got {strain.shape}")
        strain.setflags(write=False)
        object.__setattr__(self, "strain", strain)

    @classmethod
    def _trusted(cls, t: float, strain: np.ndarray) -> FbgReading:
        """The constructor for a float64 (3, 3) strain array the caller hands over (the
        simulator's own): no copy, the array is made read-only in place."""
        strain.setflags(write=False)
        reading = object.__new__(cls)  # frozen: fill the instance dict as __post_init__ does
        reading.__dict__.update(t=t, strain=strain)
        return reading


@dataclass(frozen=True)
class FbgConfig:
    """Simulated tool and interrogator. Defaults model a He et al.-class FBG tool.

    Attributes:
        rate_hz: Interrogator sample rate; between samples the last reading is held.
        seed: Seed of the numpy Generator; same seed and calls give the same readings.
        gain_tip_strain_per_N: Nominal set I gain (1 µε per mN).
        gain_moment_strain_per_Nm: Nominal set II/III gain (10 µε per N·mm).
        gain_error_std: Relative per-grating gain error, 1σ.
        angle_error_std_deg: Per-grating angle error around the fiber, 1σ.
        noise_tip_mN: Per-grating white noise at set I, as an equivalent force (1σ).
        noise_moment_Nmm: Per-grating white noise at sets II/III, as an equivalent moment.
        bias_std_strain: Constant per-grating bias, 1σ.
        thermal_strain_per_K: Temperature sensitivity (10 pm/K over 1550 nm · 0.78).
        temperature_walk_K_per_sqrt_s: Random-walk intensity of each set's temperature.
        axial_strain_per_N: Axial strain per newton along the shaft (common mode).
        dl_m: Δl, the set II to set III spacing the geometry must match (1 % tolerance).
    """

    rate_hz: float = 1000.0
    seed: int = 0
    gain_tip_strain_per_N: float = 1e-3
    gain_moment_strain_per_Nm: float = 1e-2
    gain_error_std: float = 0.03
    angle_error_std_deg: float = 1.5
    noise_tip_mN: float = 0.25
    noise_moment_Nmm: float = 0.01
    bias_std_strain: float = 20e-6
    thermal_strain_per_K: float = 8.3e-6
    temperature_walk_K_per_sqrt_s: float = 0.02
    axial_strain_per_N: float = 1e-5
    dl_m: float = 0.010


def _gain_matrix(rng: np.random.Generator, gain: float, config: FbgConfig) -> np.ndarray:
    angles = np.deg2rad(np.array([0.0, 120.0, 240.0]))
    angles += np.deg2rad(config.angle_error_std_deg) * rng.standard_normal(N_GRATINGS)
    gains = gain * (1.0 + config.gain_error_std * rng.standard_normal(N_GRATINGS))
    return gains[:, None] * np.stack([np.cos(angles), np.sin(angles)], axis=1)


class FbgSimulator:
    """Turns ground-truth loads into noisy, drifting FBG readings, with fault injection.

    Attributes:
        config: The simulated tool.
        truth: The true gain matrices and biases (what a perfect calibration would find).
    """

    config: FbgConfig
    truth: FbgCalibration

    def __init__(self, config: FbgConfig | None = None) -> None:
        """Draw the tool's gains and biases from config.seed.

        Args:
            config: Tool and interrogator parameters; defaults when None.
        """
        self.config = config or FbgConfig()
        self._rng = np.random.default_rng(self.config.seed)
        gains = (
            self.config.gain_tip_strain_per_N,
            self.config.gain_moment_strain_per_Nm,
            self.config.gain_moment_strain_per_Nm,
        )
        K = np.stack([_gain_matrix(self._rng, g, self.config) for g in gains])
        bias = self.config.bias_std_strain * self._rng.standard_normal((N_SETS, N_GRATINGS))
        self.truth = FbgCalibration(K=K, bias=bias)
        self._noise_strain = [
            self.config.noise_tip_mN * 1e-3 * self.config.gain_tip_strain_per_N,
            self.config.noise_moment_Nmm * 1e-3 * self.config.gain_moment_strain_per_Nm,
            self.config.noise_moment_Nmm * 1e-3 * self.config.gain_moment_strain_per_Nm,
        ]
        self._noise_of_grating = [self._noise_strain[j] for j in _SET_OF_GRATING]
        self._temperature_K = [0.0] * N_SETS
        self._bias_of: tuple[FbgCalibration | None, list[float]] = (None, [])
        """`truth` and its biases, flattened, for `read`."""
        self._last: FbgReading | None = None
        self._faults: dict[tuple[int, int], float] = {}
        """Faulty gratings (set, grating) and the value each reads."""

    @property
    def temperature_K(self) -> np.ndarray:
        """Current temperature offset of each set from the calibration temperature."""
        return np.array(self._temperature_K)

    def inject_fault(
        self, set_name: SetName, grating: int, kind: GratingFault, *, value: float | None = None
    ) -> None:
        """Make one grating fail from the next sample on.

        Args:
            set_name: "I", "II" or "III".
            grating: Grating index 0, 1 or 2.
            kind: "stuck" holds `value` (default: the grating's last reading), "zero" reads
                0.0, "nan" reads NaN.
            value: Stuck value for kind "stuck".
        """
        if not 0 <= grating < N_GRATINGS:
            raise ValueError(f"grating must be 0, 1 or 2, got {grating}")
        j = SET_NAMES.index(set_name)
        if kind == "nan":
            self._faults[(j, grating)] = math.nan
        elif kind == "zero":
            self._faults[(j, grating)] = 0.0
        elif value is not None:
            self._faults[(j, grating)] = value
        else:
            self._faults[(j, grating)] = (
                float(self._last.strain[j, grating]) if self._last is not None else 0.0
            )

    def clear_faults(self) -> None:
        """Repair every injected fault."""
        self._faults.clear()

    def read(self, t: float, geometry: ToolGeometry, loads: ToolLoads | None = None) -> FbgReading:
        """Sample the interrogator at time t.

        Calls faster than config.rate_hz return the held previous sample (same t).

        Args:
            t: Time, s; must not decrease.
            geometry: Sensor poses at t.
            loads: True external loads at t; none when None.

        Returns:
            The reading.
        """
        config = self.config
        if abs(geometry.dl_m - config.dl_m) > 0.01 * config.dl_m:
            raise InvalidToolGeometry(
                f"|p_III - p_II| = {geometry.dl_m:.4g} m but the tool has Δl = {config.dl_m} m"
            )
        temperature = self._temperature_K
        last = self._last
        if last is None:
            noise = self._rng.standard_normal(N_SETS * N_GRATINGS).tolist()
        else:
            if t < last.t:
                raise ValueError(f"time went backwards: {t} < {last.t}")
            if t - last.t < 1.0 / config.rate_hz - 1e-9:
                return last
            # One draw for the temperature steps and the noise: the same numbers as two draws.
            draws = self._rng.standard_normal(N_SETS + N_SETS * N_GRATINGS).tolist()
            step = config.temperature_walk_K_per_sqrt_s * math.sqrt(t - last.t)
            temperature[0] += step * draws[0]
            temperature[1] += step * draws[1]
            temperature[2] += step * draws[2]
            noise = draws[N_SETS:]
        transverse, axial = _sensed_loads(geometry, loads or _NO_LOADS)
        # ΔS = K u + b + (c_ax F_axial + α_T T) + σ w, summed in that order per grating; only
        # K u is a numpy call (see the note at the top), the sums are plain floats.
        truth = self.truth
        if truth is not self._bias_of[0]:  # a flat list of the (read-only) true biases
            self._bias_of = (truth, truth.bias.ravel().tolist())
        bending = np.einsum("jik,jk->ji", truth.K, transverse).ravel().tolist()
        c_ax, c_T = config.axial_strain_per_N, config.thermal_strain_per_K
        c0 = c_ax * axial[0] + c_T * temperature[0]
        c1 = c_ax * axial[1] + c_T * temperature[1]
        c2 = c_ax * axial[2] + c_T * temperature[2]
        strain = np.array(
            [
                e + b + c + s * w
                for e, b, c, s, w in zip(
                    bending,
                    self._bias_of[1],
                    (c0, c0, c0, c1, c1, c1, c2, c2, c2),
                    self._noise_of_grating,
                    noise,
                    strict=True,
                )
            ]
        ).reshape(N_SETS, N_GRATINGS)
        for (j, i), value in self._faults.items():
            strain[j, i] = value
        self._last = FbgReading._trusted(t, strain)
        return self._last
