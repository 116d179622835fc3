"""Simulated FBG force-sensing tool (the plant's): applied loads and the interrogator.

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

The sensor-set geometry and the reading (``ToolGeometry``, ``FbgReading``) are the
controller's types too (``server/sensing/tool.py``); ``ToolLoads``, the true loads, is the
plant's alone. All are frozen msgspec Structs: a fraction of a microsecond to build.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import msgspec
import numpy as np

from server.sensing.calibration import N_GRATINGS, N_SETS, FbgCalibration
from server.sensing.tool import SET_NAMES, FbgReading, InvalidToolGeometry, SetName, ToolGeometry

GratingFault = Literal["stuck", "zero", "nan"]
"""Injectable grating faults: hold the last value, read 0, read NaN."""


class InvalidToolLoads(ValueError):
    """Raised when ToolLoads have a sclera force but no point to apply it at."""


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
