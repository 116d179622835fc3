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

The per-tick records (ToolGeometry, ToolLoads, FbgReading) are frozen msgspec Structs: they
cost a fraction of a microsecond to build, where a frozen dataclass sets each field through
object.__setattr__.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import msgspec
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


class InvalidToolGeometry(ValueError):
    """Raised when a ToolGeometry is not a straight shaft with valid frames."""


class InvalidToolLoads(ValueError):
    """Raised when ToolLoads have a sclera force but no point to apply it at."""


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
    """

    R_world_sets: np.ndarray
    p_world_sets: np.ndarray
    p_world_tip: np.ndarray
    n_world_contact: np.ndarray | None = None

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
        return ToolGeometry(R, p, tip, n)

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


class ToolLoads(msgspec.Struct, frozen=True):
    """External loads on the tool (ground truth for the simulator), world frame, N.

    Attributes:
        f_world_tip: Force the tissue applies on the tip, shape (3,).
        f_world_sclera: Force the sclera applies on the shaft, shape (3,).
        p_world_sclera: Where the sclera force acts; required when it is non-zero.
    """

    f_world_tip: np.ndarray = msgspec.field(default_factory=lambda: np.zeros(3))
    f_world_sclera: np.ndarray = msgspec.field(default_factory=lambda: np.zeros(3))
    p_world_sclera: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.p_world_sclera is None and np.asarray(self.f_world_sclera).any():
            raise InvalidToolLoads("a non-zero sclera force needs p_world_sclera")


_NO_LOADS = ToolLoads()


def sensed_loads(geometry: ToolGeometry, loads: ToolLoads) -> tuple[np.ndarray, np.ndarray]:
    """What each set is strained by: its transverse load and the axial force through it.

    Only loads applied distal to a set (toward the tip, (q - p_j) · z < 0) strain it; set I
    carries their force F_j, sets II and III their moment M_j = Σ (q - p_j) × F about the set.
    The 3-vector sums are plain floats (numpy's per-call cost is far above their arithmetic);
    the rotation into the sets' frames is one batched product.

    Args:
        geometry: Sensor poses.
        loads: External loads.

    Returns:
        (transverse, axial): transverse has shape (3, 2) with rows [F_Ix, F_Iy] (N) and
        [τ_jx, τ_jy] (N·m) for j = II, III, each in its own frame; axial has shape (3,), the
        force along the shaft carried by each set (N).
    """
    z0, z1, z2 = geometry.z_world_shaft.tolist()
    applied = [(loads.f_world_tip.tolist(), geometry.p_world_tip.tolist())]
    if loads.p_world_sclera is not None:
        applied.append((loads.f_world_sclera.tolist(), loads.p_world_sclera.tolist()))
    world: list[float] = []  # F_I, M_II, M_III, flat
    axial: list[float] = []
    for j, (p0, p1, p2) in enumerate(geometry.p_world_sets.tolist()):
        f0 = f1 = f2 = m0 = m1 = m2 = 0.0
        for (a0, a1, a2), (q0, q1, q2) in applied:
            r0, r1, r2 = q0 - p0, q1 - p1, q2 - p2
            if r0 * z0 + r1 * z1 + r2 * z2 < 0.0:
                f0, f1, f2 = f0 + a0, f1 + a1, f2 + a2
                m0, m1, m2 = m0 + r1 * a2 - r2 * a1, m1 + r2 * a0 - r0 * a2, m2 + r0 * a1 - r1 * a0
        world.extend((f0, f1, f2) if j == 0 else (m0, m1, m2))
        axial.append(f0 * z0 + f1 * z1 + f2 * z2)
    local = np.matvec(geometry.R_world_sets.mT, np.array(world).reshape(N_SETS, 3))
    return local[:, :2], np.array(axial)


class FbgReading(msgspec.Struct, frozen=True):
    """One interrogator sample.

    Attributes:
        t: Sample time, s. Repeated readings (held between samples) share t.
        strain: ΔS, shape (3, 3): row j is set I, II, III, column i is grating i.
    """

    t: float
    strain: np.ndarray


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

    def __post_init__(self) -> None:
        if not (self.rate_hz > 0.0 and self.dl_m > 0.0):
            raise ValueError("fbg.rate_hz and fbg.dl_m must be positive")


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
        self.config = config = config or FbgConfig()
        self._rng = np.random.default_rng(config.seed)
        gains = (
            config.gain_tip_strain_per_N,
            config.gain_moment_strain_per_Nm,
            config.gain_moment_strain_per_Nm,
        )
        K = np.stack([_gain_matrix(self._rng, g, config) for g in gains])
        bias = config.bias_std_strain * self._rng.standard_normal((N_SETS, N_GRATINGS))
        self.truth = FbgCalibration(K=K, bias=bias)
        moment_noise = config.noise_moment_Nmm * 1e-3 * config.gain_moment_strain_per_Nm
        self._noise_strain = np.array(
            [config.noise_tip_mN * 1e-3 * config.gain_tip_strain_per_N, moment_noise, moment_noise]
        )[:, None]
        self._temperature_K = np.zeros(N_SETS)
        self._last: FbgReading | None = None
        self._faults: dict[tuple[int, int], float] = {}
        """Faulty gratings (set, grating) and the value each reads."""

    @property
    def temperature_K(self) -> np.ndarray:
        """Current temperature offset of each set from the calibration temperature."""
        return self._temperature_K.copy()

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
            value = math.nan
        elif kind == "zero":
            value = 0.0
        elif value is None:
            value = 0.0 if self._last is None else float(self._last.strain[j, grating])
        self._faults[(j, grating)] = value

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
            The reading; its strain array is read-only.

        Raises:
            InvalidToolGeometry: The geometry's Δl is not the tool's (config.dl_m, ±1 %).
        """
        config = self.config
        dl = geometry.dl_m
        if abs(dl - config.dl_m) > 0.01 * config.dl_m:
            raise InvalidToolGeometry(
                f"|p_III - p_II| = {dl:.4g} m but the tool has Δl = {config.dl_m} m"
            )
        last = self._last
        if last is not None:
            if t < last.t:
                raise ValueError(f"time went backwards: {t} < {last.t}")
            if t - last.t < 1.0 / config.rate_hz - 1e-9:
                return last
            step = config.temperature_walk_K_per_sqrt_s * math.sqrt(t - last.t)
            self._temperature_K += step * self._rng.standard_normal(N_SETS)
        noise = self._rng.standard_normal((N_SETS, N_GRATINGS))
        transverse, axial = sensed_loads(geometry, loads or _NO_LOADS)
        common = (
            config.axial_strain_per_N * axial + config.thermal_strain_per_K * self._temperature_K
        )
        # ΔS = K u + b + (c_ax F_axial + α_T T) + σ w
        strain = np.matvec(self.truth.K, transverse) + self.truth.bias
        strain += common[:, None] + self._noise_strain * noise
        for (j, i), value in self._faults.items():
            strain[j, i] = value
        strain.setflags(write=False)
        self._last = FbgReading(t, strain)
        return self._last
