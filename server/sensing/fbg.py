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
from typing import Literal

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
    """Raised when ToolLoads are malformed (shape, non-finite, sclera force without point)."""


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
        return float(np.linalg.norm(self.p_world_III - self.p_world_II))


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
        f_t = _vector("f_world_tip", self.f_world_tip, (3,), InvalidToolLoads)
        f_s = _vector("f_world_sclera", self.f_world_sclera, (3,), InvalidToolLoads)
        object.__setattr__(self, "f_world_tip", f_t)
        object.__setattr__(self, "f_world_sclera", f_s)
        if self.p_world_sclera is not None:
            p_s = _vector("p_world_sclera", self.p_world_sclera, (3,), InvalidToolLoads)
            object.__setattr__(self, "p_world_sclera", p_s)
        elif np.any(f_s != 0.0):
            raise InvalidToolLoads("a non-zero sclera force needs p_world_sclera")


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
    z = geometry.z_world_shaft
    forces: list[tuple[np.ndarray, np.ndarray]] = [(loads.f_world_tip, geometry.p_world_tip)]
    if loads.p_world_sclera is not None:
        forces.append((loads.f_world_sclera, loads.p_world_sclera))
    transverse = np.zeros((N_SETS, 2))
    axial = np.zeros(N_SETS)
    for j, (R, p) in enumerate(zip(geometry.rotations, geometry.positions, strict=True)):
        # Only loads applied distal to the set (toward the tip, -z) strain it.
        distal = [(f, q) for f, q in forces if (q - p) @ z < 0.0]
        f_total = sum((f for f, _ in distal), np.zeros(3))
        axial[j] = f_total @ z
        if j == 0:
            transverse[j] = (R.T @ f_total)[:2]
        else:
            tau = sum((np.cross(q - p, f) for f, q in distal), np.zeros(3))
            transverse[j] = (R.T @ tau)[:2]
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
        if abs(geometry.dl_m - self.config.dl_m) > 0.01 * self.config.dl_m:
            raise InvalidToolGeometry(
                f"|p_III - p_II| = {geometry.dl_m:.4g} m but the tool has Δl = {self.config.dl_m} m"
            )
        if self._last is not None:
            if t < self._last.t:
                raise ValueError(f"time went backwards: {t} < {self._last.t}")
            if t - self._last.t < 1.0 / self.config.rate_hz - 1e-9:
                return self._last
            dt = t - self._last.t
            self._temperature_K += (
                self.config.temperature_walk_K_per_sqrt_s
                * math.sqrt(dt)
                * self._rng.standard_normal(N_SETS)
            )
        transverse, axial = sensed_loads(geometry, loads or ToolLoads())
        common = (
            self.config.axial_strain_per_N * axial
            + self.config.thermal_strain_per_K * self._temperature_K
        )
        strain = (
            np.einsum("jik,jk->ji", self.truth.K, transverse)
            + self.truth.bias
            + common[:, None]
            + self._noise_strain[:, None] * self._rng.standard_normal((N_SETS, N_GRATINGS))
        )
        for (j, i), value in self._faults.items():
            strain[j, i] = value
        self._last = FbgReading(t=t, strain=strain)
        return self._last
