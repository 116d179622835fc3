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

_FAST_SLACK = 1e-3
"""Share of each tolerance the plain-float fast checks keep in reserve.

The fast checks redo numpy's dot products in plain float math, which can differ from numpy's
(BLAS, fused multiply-add) in the last bits: about 1e-15 relative, far below this slack. A
value within the slack of its limit is decided by the reference numpy check instead, so every
accept/reject decision is the reference one."""
_FAST_MAX_COORDINATE_M = 1e3
"""Geometry whose |coordinates| sum beyond this goes to the reference checks (rounding grows
with magnitude)."""

Vec2 = tuple[float, float]
Vec3 = tuple[float, float, float]


class _PlainFrame(NamedTuple):
    """One sensor set's pose in plain floats: the columns of R_world_j, and p_world_j."""

    x: Vec3
    y: Vec3
    z: Vec3
    p: Vec3


class _PlainGeometry(NamedTuple):
    """A ToolGeometry in plain floats, for the per-tick math (tiny numpy arrays are slow)."""

    frames: tuple[_PlainFrame, _PlainFrame, _PlainFrame]
    z: Vec3
    """Shaft axis, the z column of R_world_I."""
    tip: Vec3
    normal: Vec3 | None


class _PlainLoads(NamedTuple):
    """ToolLoads in plain floats."""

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
    """a × b, with the same arithmetic as np.cross (which costs ~15 µs on 3-vectors)."""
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
        # geometry that `_validate` accepts too; everything else, every invalid input
        # included, goes through `_validate`, which raises the precise error.
        arrays = _geometry_arrays(self)
        plain = None if arrays is None else _plain_geometry(arrays)
        if arrays is not None and plain is not None and _clearly_valid(plain):
            for name, array in zip(_GEOMETRY_FIELDS, arrays, strict=True):
                if array is not None:
                    array.setflags(write=False)
                    object.__setattr__(self, name, array)
            object.__setattr__(self, "_plain", plain)
        else:
            self._validate()

    def _validate(self) -> None:
        """Reference checks: copy the arrays read-only, or raise InvalidToolGeometry."""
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

    def _arrays(self) -> _GeometryArrays:
        return (
            self.R_world_I,
            self.p_world_I,
            self.R_world_II,
            self.p_world_II,
            self.R_world_III,
            self.p_world_III,
            self.p_world_tip,
            self.n_world_contact,
        )

    @cached_property
    def _plain(self) -> _PlainGeometry:
        """The geometry in plain floats (the fast path of __post_init__ sets it)."""
        return _plain_geometry(self._arrays())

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
        return _norm(self.p_world_III - self.p_world_II)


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


def _geometry_arrays(geometry: ToolGeometry) -> _GeometryArrays | None:
    """Float copies of the geometry's arrays, or None if one does not convert or has the wrong
    shape (the reference checks then report it)."""
    try:
        R_I, p_I, R_II, p_II, R_III, p_III, p_t = (
            np.array(getattr(geometry, name), dtype=float) for name in _GEOMETRY_FIELDS[:7]
        )
        n = geometry.n_world_contact
        n = None if n is None else np.array(n, dtype=float)
    except (TypeError, ValueError):
        return None
    if R_I.shape != (3, 3) or R_II.shape != (3, 3) or R_III.shape != (3, 3):
        return None
    if p_I.shape != (3,) or p_II.shape != (3,) or p_III.shape != (3,) or p_t.shape != (3,):
        return None
    if n is not None and n.shape != (3,):
        return None
    return R_I, p_I, R_II, p_II, R_III, p_III, p_t, n


def _plain_geometry(arrays: _GeometryArrays) -> _PlainGeometry:
    """Plain-float copy of geometry arrays of the right shapes (order of ToolGeometry._arrays)."""
    R_I, p_I, R_II, p_II, R_III, p_III, p_t, n = arrays
    frames = []
    for R, p in ((R_I, p_I), (R_II, p_II), (R_III, p_III)):
        (x0, y0, z0), (x1, y1, z1), (x2, y2, z2) = R.tolist()
        frames.append(_PlainFrame((x0, x1, x2), (y0, y1, y2), (z0, z1, z2), tuple(p.tolist())))
    return _PlainGeometry(
        frames=(frames[0], frames[1], frames[2]),
        z=frames[0].z,
        tip=tuple(p_t.tolist()),
        normal=None if n is None else tuple(n.tolist()),
    )


def _clearly_valid(g: _PlainGeometry) -> bool:
    """Whether the geometry passes ToolGeometry's checks with `_FAST_SLACK` to spare.

    Every comparison is written so that NaN fails it. False sends the geometry to the
    reference checks, which accept it or raise the precise error.
    """
    rotation_tol = (1.0 - _FAST_SLACK) * _ROTATION_TOL
    for (x0, x1, x2), (y0, y1, y2), (z0, z1, z2), _ in g.frames:
        # Orthonormal columns, within the atol of the reference np.allclose (its rtol only
        # widens the diagonal), and right-handed: det = x · (y × z) is then about +1.
        if not (
            abs(x0 * x0 + x1 * x1 + x2 * x2 - 1.0) <= rotation_tol
            and abs(y0 * y0 + y1 * y1 + y2 * y2 - 1.0) <= rotation_tol
            and abs(z0 * z0 + z1 * z1 + z2 * z2 - 1.0) <= rotation_tol
            and abs(x0 * y0 + x1 * y1 + x2 * y2) <= rotation_tol
            and abs(x0 * z0 + x1 * z1 + x2 * z2) <= rotation_tol
            and abs(y0 * z0 + y1 * z1 + y2 * z2) <= rotation_tol
            and x0 * (y1 * z2 - y2 * z1) + x1 * (y2 * z0 - y0 * z2) + x2 * (y0 * z1 - y1 * z0) > 0.0
        ):
            return False
    # Bounded (hence finite) positions keep the rounding far below the slack.
    coordinates = [*g.tip, *g.frames[0].p, *g.frames[1].p, *g.frames[2].p]
    if not sum(map(abs, coordinates)) < _FAST_MAX_COORDINATE_M:
        return False
    if g.normal is not None:
        n0, n1, n2 = g.normal
        if not abs(math.sqrt(n0 * n0 + n1 * n1 + n2 * n2) - 1.0) <= (1.0 - _FAST_SLACK) * 1e-6:
            return False
    z0, z1, z2 = g.z
    for frame in g.frames[1:]:
        c0, c1, c2 = frame.z
        if not c0 * z0 + c1 * z1 + c2 * z2 >= 1.0 - (1.0 - _FAST_SLACK) * _AXIS_TOL:
            return False
    p0, p1, p2 = g.frames[0].p
    heights = []
    for frame in g.frames[1:]:
        o0, o1, o2 = frame.p[0] - p0, frame.p[1] - p1, frame.p[2] - p2
        h = o0 * z0 + o1 * z1 + o2 * z2
        r0, r1, r2 = o0 - h * z0, o1 - h * z1, o2 - h * z2
        if not r0 * r0 + r1 * r1 + r2 * r2 <= ((1.0 - _FAST_SLACK) * _POSITION_TOL_M) ** 2:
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
        plain = None if arrays is None else _plain_loads(*arrays)
        if arrays is not None and plain is not None and _clearly_valid_loads(plain):
            for name, array in zip(_LOADS_FIELDS, arrays, strict=True):
                if array is not None:
                    array.setflags(write=False)
                    object.__setattr__(self, name, array)
            object.__setattr__(self, "_plain", plain)
        else:
            self._validate()

    def _validate(self) -> None:
        """Reference checks: copy the arrays read-only, or raise InvalidToolLoads."""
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
        """The loads in plain floats (the fast path of __post_init__ sets it)."""
        return _plain_loads(self.f_world_tip, self.f_world_sclera, self.p_world_sclera)


_LOADS_FIELDS = ("f_world_tip", "f_world_sclera", "p_world_sclera")


def _loads_arrays(loads: ToolLoads) -> tuple[np.ndarray, np.ndarray, np.ndarray | None] | None:
    """Float copies of the loads' arrays, or None if one does not convert or is not (3,)."""
    try:
        f_t = np.array(loads.f_world_tip, dtype=float)
        f_s = np.array(loads.f_world_sclera, dtype=float)
        p_s = None if loads.p_world_sclera is None else np.array(loads.p_world_sclera, dtype=float)
    except (TypeError, ValueError):
        return None
    if f_t.shape != (3,) or f_s.shape != (3,) or (p_s is not None and p_s.shape != (3,)):
        return None
    return f_t, f_s, p_s


def _plain_loads(f_t: np.ndarray, f_s: np.ndarray, p_s: np.ndarray | None) -> _PlainLoads:
    return _PlainLoads(
        tuple(f_t.tolist()), tuple(f_s.tolist()), None if p_s is None else tuple(p_s.tolist())
    )


def _clearly_valid_loads(loads: _PlainLoads) -> bool:
    """Finite, and a sclera point given unless the sclera force is zero."""
    values = [*loads.f_tip, *loads.f_sclera, *(loads.p_sclera or ())]
    return math.isfinite(sum(values)) and (loads.p_sclera is not None or not any(loads.f_sclera))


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
    return np.array(transverse), np.array(axial)


def _sensed_loads(geometry: ToolGeometry, loads: ToolLoads) -> tuple[list[Vec2], list[float]]:
    """`sensed_loads` as lists: (transverse per set, axial per set).

    Sums, differences and cross products are plain floats (the same arithmetic as numpy's);
    the dot and matrix-vector products stay numpy calls on the same operands, because numpy
    hands those to BLAS, whose fused multiply-adds plain floats cannot reproduce bit for bit.
    """
    g, ld = geometry._plain, loads._plain
    z = geometry.z_world_shaft
    forces = [(ld.f_tip, g.tip)]
    if ld.p_sclera is not None:
        forces.append((ld.f_sclera, ld.p_sclera))
    transverse: list[Vec2] = []
    axial: list[float] = []
    for j, (R, frame) in enumerate(zip(geometry.rotations, g.frames, strict=True)):
        p0, p1, p2 = frame.p
        # Sum the loads applied distal to the set (toward the tip, -z): force and moment.
        f0 = f1 = f2 = 0.0
        t0 = t1 = t2 = 0.0
        for f, (q0, q1, q2) in forces:
            r = (q0 - p0, q1 - p1, q2 - p2)
            if _height(r, g.z, z) < 0.0:
                f0, f1, f2 = f0 + f[0], f1 + f[1], f2 + f[2]
                if j > 0:
                    c0, c1, c2 = _cross(r, f)
                    t0, t1, t2 = t0 + c0, t1 + c1, t2 + c2
        f_total = np.array([f0, f1, f2])
        axial.append(float(f_total @ z))
        # Set I reads the force, sets II and III the moment, each in its own frame.
        load = f_total if j == 0 else np.array([t0, t1, t2])
        x, y, _ = (R.T @ load).tolist()
        transverse.append((x, y))
    return transverse, axial


def _height(r: Vec3, z: Vec3, z_array: np.ndarray) -> float:
    """r · z, the height of offset r along the shaft, as numpy's r @ z would give it.

    Plain floats unless the result is too close to zero for their sign to be trusted (numpy's
    BLAS dot rounds differently in the last bits); then numpy's own dot product decides.
    """
    r0, r1, r2 = r
    h = r0 * z[0] + r1 * z[1] + r2 * z[2]
    if abs(h) <= 1e-12 * (abs(r0) + abs(r1) + abs(r2)):
        h = float(np.array(r) @ z_array)
    return h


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
        self._noise_strain = np.array(
            [
                self.config.noise_tip_mN * 1e-3 * self.config.gain_tip_strain_per_N,
                self.config.noise_moment_Nmm * 1e-3 * self.config.gain_moment_strain_per_Nm,
                self.config.noise_moment_Nmm * 1e-3 * self.config.gain_moment_strain_per_Nm,
            ]
        )
        self._noise_rows: list[float] = self._noise_strain.tolist()
        self._truth_rows: tuple[FbgCalibration, list[list[list[float]]], list[list[float]]] = (
            self.truth,
            self.truth.K.tolist(),
            self.truth.bias.tolist(),
        )
        """`truth` as nested float lists, for the per-sample math; renewed if truth is replaced."""
        self._temperature_K = [0.0] * N_SETS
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
        cfg = self.config
        if abs(geometry.dl_m - cfg.dl_m) > 0.01 * cfg.dl_m:
            raise InvalidToolGeometry(
                f"|p_III - p_II| = {geometry.dl_m:.4g} m but the tool has Δl = {cfg.dl_m} m"
            )
        n_noise = N_SETS * N_GRATINGS
        temperature = self._temperature_K
        if self._last is not None:
            if t < self._last.t:
                raise ValueError(f"time went backwards: {t} < {self._last.t}")
            if t - self._last.t < 1.0 / cfg.rate_hz - 1e-9:
                return self._last
            dt = t - self._last.t
            # One draw for the temperature steps and the grating noise, in that order: the
            # same stream as drawing them one after the other.
            normal = self._rng.standard_normal(N_SETS + n_noise).tolist()
            step = cfg.temperature_walk_K_per_sqrt_s * math.sqrt(dt)
            for j in range(N_SETS):
                temperature[j] += step * normal[j]
            normal = normal[N_SETS:]
        else:
            normal = self._rng.standard_normal(n_noise).tolist()
        transverse, axial = _sensed_loads(geometry, loads or ToolLoads())
        if self._truth_rows[0] is not self.truth:
            self._truth_rows = (self.truth, self.truth.K.tolist(), self.truth.bias.tolist())
        _, K, bias = self._truth_rows
        strain: list[list[float]] = []
        for j in range(N_SETS):
            u0, u1 = transverse[j]
            common = cfg.axial_strain_per_N * axial[j] + cfg.thermal_strain_per_K * temperature[j]
            noise = self._noise_rows[j]
            strain.append(
                [
                    K[j][i][0] * u0
                    + K[j][i][1] * u1
                    + bias[j][i]
                    + common
                    + noise * normal[N_GRATINGS * j + i]
                    for i in range(N_GRATINGS)
                ]
            )
        for (j, i), value in self._faults.items():
            strain[j][i] = value
        self._last = FbgReading(t=t, strain=np.array(strain))
        return self._last
