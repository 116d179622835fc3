"""Tip and sclera force estimation from the three FBG sensor sets (seed, "Force Model").

Per set j, with the calibrated K_j and bias b_j:

    s_j = P (ΔS_j - b_j),              P = I - 1 1^T / 3   (common-mode rejection)
    u_j = (P K_j)^+ s_j                least squares: [F_Ix, F_Iy] at I, [τ_jx, τ_jy] at II/III

P removes the component along [1, 1, 1]: temperature and axial strain load every grating of
a set equally, while bending loads the three 120°-spaced gratings with zero sum.

Tip (set I). With A = R_world_I[:, :2]^T, the seed's equations are A F_t = u_I: two equations,
three unknowns, the axial component is unobservable. With a registered contact normal n, the
tissue force is taken along n (frictionless normal contact) and its signed magnitude solved
by least squares, f = (a · u_I) / |a|^2 with a = A n; observability η = |a| = |P_xy R_I^T n|
is the sine of the angle between n and the shaft. Without n, or with η < sin(10°), the
min-norm (transverse-only) force A^T u_I is returned: a lower bound of |F_t|.

Sclera (sets II, III). The sclera moment τ_s^j = τ_j - (p_t - p_j) × F_t. For a shaft load
(p_s - p_j) ∥ z, so τ_s^II - τ_s^III = Δl z × F_s and

    F_s = ((τ_s^II - τ_s^III) × z) / Δl,     d_j = |τ_s^j| / |F_s|,     p_s = p_II - d_II z.

In components (frame II) this is the seed's F_sx = (τ_s,y^II - τ_s,y^III) / Δl and
F_sy = (τ_s,x^III - τ_s,x^II) / Δl; the seed prints F_sy with the opposite sign, which does not
hold for a tool pointing along -z.

Port below set I. While the tool is only just through the sclerotomy, the port (given as
``ToolGeometry.p_world_port``, the RCM target) is below set I, and set I carries the sclera's
force too: u_I = A^T (F_t + F_s). Reading u_I as the tip's alone put the sclera's force on the
tip and left none at the sclera (a moving eye under a shallow tool: 244 mN on a tip that
touched nothing, 2 mN of the sclera's 238, which the adaptive RCM policy then did not see).
So, with p_s the port's point on the shaft:

- No contact normal (``tip_model`` "port_only"): the tip is free in the vitreous, nothing
  to press on within a few mm of the port (the shaping keeps it out of the lens), and all of
  A u_I is the sclera's; the tip's force is 0.
- A contact normal ("port_unobservable", ``low_observability``): the two cannot be told
  apart. Sets II and III are some 25 mm up the shaft; the two loads, 1-3.5 mm apart along it,
  differ in their moments by that lever only, and a least-squares split of all six readings
  had 9 mN RMS of error on the tip (82 mN at worst) under the tools' noise. Each is given
  the whole of it: the tip's as the normal model reads u_I (as if the port were above set
  I), the sclera's A u_I. Neither is a bound where the two loads oppose; the flag says so.

Faults (docs/force_model.md): a NaN/inf or out-of-range grating, a grating whose value has not
changed over a window of samples (stuck/dead), and sclera moments at II and III that are not
parallel (the model's one redundancy) all make the dependent outputs NaN and are reported in
`ForceEstimate.faults`; they are never replaced by zeros.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import msgspec
import numpy as np

from .calibration import N_GRATINGS, N_SETS, FbgCalibration
from .tool import SET_NAMES, FbgReading, SetName, ToolGeometry

FaultKind = Literal["non_finite", "out_of_range", "stuck", "model_inconsistent"]
TipModel = Literal["normal_contact", "transverse_only", "port_only", "port_unobservable"]

_P_COMMON = np.eye(N_GRATINGS) - np.ones((N_GRATINGS, N_GRATINGS)) / N_GRATINGS


class TareError(ValueError):
    """Raised when tare readings cannot give a bias (empty or non-finite)."""


@dataclass(frozen=True)
class EstimatorConfig:
    """Estimator thresholds.

    Attributes:
        low_observability_deg: A contact normal closer than this to the shaft axis makes the
            tip force's magnitude unobservable; the transverse-only force is returned.
        stuck_window: Number of consecutive new samples over which an unchanged grating is
            declared stuck (dead). 25 samples is 25 ms at 1 kHz; a live grating is noisy.
        stuck_tolerance_strain: Peak-to-peak change at or below which a grating is unchanged.
        max_abs_strain: Readings beyond this are out of the grating's range (lost peak).
        min_sclera_force_for_location_mN: Below this the sclera distances are not computed.
        consistency_min_force_mN: The II/III parallelism check runs above this sclera force.
        consistency_tol_m: Allowed gap Δl - (d_III - d_II); zero for parallel moments.
        consistency_persistence: Consecutive violating samples before the fault is raised.
        rest_time_constant_s: Time constant of `track_rest`'s running-average bias.
    """

    low_observability_deg: float = 10.0
    stuck_window: int = 25
    stuck_tolerance_strain: float = 0.0
    max_abs_strain: float = 3e-3
    min_sclera_force_for_location_mN: float = 10.0
    consistency_min_force_mN: float = 20.0
    consistency_tol_m: float = 3e-3
    consistency_persistence: int = 5
    rest_time_constant_s: float = 0.5

    def __post_init__(self) -> None:
        if self.stuck_window < 2:
            raise ValueError("estimator.stuck_window must be at least 2 samples")
        if self.consistency_persistence < 1:
            raise ValueError("estimator.consistency_persistence must be at least 1")


@dataclass(frozen=True)
class SensorFault:
    """A reason not to trust part of the estimate.

    Attributes:
        kind: "non_finite", "out_of_range", "stuck" or "model_inconsistent".
        sets: Sets involved ("I", "II", "III").
        grating: Grating index 0-2, or None when the fault is not one grating's.
        detail: Human-readable explanation with the offending values.
    """

    kind: FaultKind
    sets: tuple[SetName, ...]
    grating: int | None
    detail: str


class ForceEstimate(msgspec.Struct, frozen=True):
    """Estimated loads on the tool at one sample. World frame, SI unless the name says so.

    Outputs that depend on a faulty set are NaN (vectors) or None (locations).

    Attributes:
        t: Sample time of the reading, s.
        f_world_tip: Force the tissue applies on the tip, N, shape (3,).
        f_world_sclera: Force the sclera applies on the shaft, N, shape (3,); transverse.
        tip_force_mN: |f_world_tip| in mN.
        sclera_force_mN: |f_world_sclera| in mN.
        tip_signed_mN: Signed magnitude along the contact normal (negative: the tissue pulls,
            as in peeling) for tip_model "normal_contact"; equal to tip_force_mN otherwise.
        tip_model: "normal_contact" (force along the registered normal) or
            "transverse_only" (min-norm: the axial part is missing, a lower bound);
            with the port below set I, "port_only" (the tip free: all of set I's force the
            sclera's, the tip's 0) or "port_unobservable" (a contact normal: each given
            all of it).
        observability: η = |P_xy R_I^T n| in [0, 1]; None without a contact normal.
        low_observability: A normal was given but η < sin(low_observability_deg).
        tip_residual_mN: Transverse force not explained by the normal model (friction or a
            wrong normal); 0 for "transverse_only".
        sclera_distance_II_m: d_II, sclera contact to set II along the shaft; None when the
            sclera force is too small to locate.
        sclera_distance_III_m: d_III.
        p_world_sclera: Implied contact point p_II - d_II z, or None.
        faults: Every fault detected in this sample; empty when healthy.
    """

    t: float
    f_world_tip: np.ndarray
    f_world_sclera: np.ndarray
    tip_force_mN: float
    sclera_force_mN: float
    tip_signed_mN: float
    tip_model: TipModel
    observability: float | None
    low_observability: bool
    tip_residual_mN: float
    sclera_distance_II_m: float | None
    sclera_distance_III_m: float | None
    p_world_sclera: np.ndarray | None
    faults: tuple[SensorFault, ...]

    @property
    def healthy(self) -> bool:
        """True when no fault was detected."""
        return not self.faults

    @property
    def fault_reason(self) -> str:
        """All fault details joined, for the safety monitor; empty when healthy."""
        return "; ".join(f.detail for f in self.faults)


class ForceEstimator:
    """Bias removal, common-mode rejection and least-squares inversion of the FBG model.

    Call `tare` (or `track_rest` every tick) while the tool is unloaded, then `estimate`
    every tick. The estimator keeps the window of new samples the stuck-grating check needs.
    """

    def __init__(self, calibration: FbgCalibration, config: EstimatorConfig | None = None):
        """Precompute (P K_j)^+ for each set.

        (P K_j)^+ P = (P K_j)^+ (its rows lie in the range of P K_j, which P leaves as it is),
        so the estimate applies (P K_j)^+ to ΔS_j - b_j directly.

        Args:
            calibration: Calibrated K_j; its biases are used until `tare`.
            config: Thresholds; defaults when None.
        """
        self.calibration = calibration
        self.config = config or EstimatorConfig()
        self._pinv = np.stack([np.linalg.pinv(_P_COMMON @ K) for K in calibration.K])
        self._bias = calibration.bias.copy()
        self._window = np.zeros((self.config.stuck_window, N_SETS, N_GRATINGS))
        """The last stuck_window new samples, a ring indexed by _n_samples."""
        self._n_samples = 0
        self._last_t: float | None = None
        self._last_rest_t: float | None = None
        self._inconsistent_count = 0

    @property
    def bias(self) -> np.ndarray:
        """Current per-grating bias b_j, shape (3, 3), strain."""
        return self._bias.copy()

    def tare(self, readings: Sequence[FbgReading]) -> None:
        """Set the bias to the mean of readings taken with the tool unloaded.

        Raises:
            TareError: No readings, or a non-finite one (a faulty grating cannot be tared).
        """
        if not readings:
            raise TareError("tare needs at least one reading")
        strain = np.stack([r.strain for r in readings])
        if not np.all(np.isfinite(strain)):
            raise TareError("tare readings contain NaN/inf; check the sensor faults first")
        self._bias = strain.mean(axis=0)

    def track_rest(self, reading: FbgReading) -> None:
        """Update the bias with a running average while the tool is known to be unloaded.

        Non-finite readings are skipped here (`estimate` reports them as faults).
        """
        if not np.all(np.isfinite(reading.strain)):
            return
        if self._last_rest_t is not None and reading.t > self._last_rest_t:
            dt = reading.t - self._last_rest_t
            alpha = 1.0 - math.exp(-dt / self.config.rest_time_constant_s)
            self._bias += alpha * (reading.strain - self._bias)
        self._last_rest_t = reading.t

    def estimate(self, reading: FbgReading, geometry: ToolGeometry) -> ForceEstimate:
        """Estimate tip and sclera forces from one reading.

        Args:
            reading: Interrogator sample; repeats of the same t do not refill the window.
            geometry: Sensor poses and contact normal at the reading's time.

        Returns:
            The estimate, with its faults.
        """
        t, strain = reading.t, reading.strain
        new_sample = self._last_t is None or t > self._last_t
        if new_sample:
            self._window[self._n_samples % self.config.stuck_window] = strain
            self._n_samples += 1
            self._last_t = t
        faults = self._grating_faults(strain)
        with np.errstate(invalid="ignore"):  # a non-finite grating: NaN outputs, faulted
            u = np.matvec(self._pinv, strain - self._bias)
        f_tip, signed, model, eta, low_obs, residual = _tip_force(
            u[0], geometry, self.config.low_observability_deg
        )
        port = _port_below_I(geometry)
        if port is not None:  # Set I carries the sclera's force too.
            if geometry.n_world_contact is None:
                f_tip, signed, model, residual = _ZERO3, 0.0, "port_only", 0.0
            else:
                model, low_obs = "port_unobservable", True
        f_s = _NAN3
        f_s_norm = math.nan
        d_II: float | None = None
        d_III: float | None = None
        p_s: np.ndarray | None = None
        if faults:  # grating faults, each of one set
            if any("I" in f.sets for f in faults):
                f_tip, signed, residual = _NAN3, math.nan, math.nan
            self._inconsistent_count = 0
        else:
            if port is None:
                f_s, f_s_norm, d_II, d_III, gap_m = self._sclera(u, geometry, f_tip)
            else:
                f_s, f_s_norm, d_II, d_III, gap_m = self._sclera_at_port(u, port, geometry)
            fault = self._consistency_fault(f_s_norm, gap_m, new_sample)
            if fault is not None:
                faults.append(fault)
                f_s, f_s_norm, d_II, d_III = _NAN3, math.nan, None, None
            if d_II is not None:
                p_s = geometry.p_world_sets[1] - d_II * geometry.z_world_shaft
        tip_norm = signed if model == "transverse_only" else math.sqrt(f_tip @ f_tip)
        return ForceEstimate(
            t=t,
            f_world_tip=f_tip,
            f_world_sclera=f_s,
            tip_force_mN=1e3 * tip_norm,
            sclera_force_mN=1e3 * f_s_norm,
            tip_signed_mN=1e3 * signed,
            tip_model=model,
            observability=eta,
            low_observability=low_obs,
            tip_residual_mN=1e3 * residual,
            sclera_distance_II_m=d_II,
            sclera_distance_III_m=d_III,
            p_world_sclera=p_s,
            faults=tuple(faults),
        )

    def _grating_faults(self, strain: np.ndarray) -> list[SensorFault]:
        """Non-finite, out-of-range and stuck gratings, in set and grating order.

        A grating is stuck when its peak-to-peak over the last stuck_window new samples is
        within the tolerance; that peak-to-peak is at least the change from the sample
        before, so only gratings whose last change is within the tolerance are scanned.
        """
        cfg = self.config
        n, window = self._n_samples, self._window
        suspect = ~(np.abs(strain) <= cfg.max_abs_strain)  # NaN compares False: suspect
        if n >= cfg.stuck_window:
            previous = window[(n - 2) % cfg.stuck_window]
            unchanged = np.abs(strain - previous) <= cfg.stuck_tolerance_strain
            if unchanged.any():
                suspect |= unchanged & (np.ptp(window, axis=0) <= cfg.stuck_tolerance_strain)
        faults: list[SensorFault] = []
        if not suspect.any():
            return faults
        for j, i in np.argwhere(suspect).tolist():
            name, value = SET_NAMES[j], float(strain[j, i])
            if not math.isfinite(value):
                kind, detail = "non_finite", f"reads {value}"
            elif abs(value) > cfg.max_abs_strain:
                kind = "out_of_range"
                detail = f"reads {value:.3g} strain, beyond ±{cfg.max_abs_strain:.3g}"
            else:
                kind, detail = "stuck", f"stuck at {value:.6g} for {cfg.stuck_window} samples"
            faults.append(SensorFault(kind, (name,), i, f"set {name} grating {i} {detail}"))
        return faults

    def _sclera(
        self, u: np.ndarray, geometry: ToolGeometry, f_tip: np.ndarray
    ) -> tuple[np.ndarray, float, float | None, float | None, float]:
        """(F_s, |F_s|, d_II, d_III, Δl - (d_III - d_II)); see the module docstring.

        In the world, τ_s^j = R_j[:, :2] u_j - m_j + (m_j · z) z with m_j = (p_t - p_j) × F_t:
        the set's measured moment, rotated back, less the transverse part of the tip force's
        moment about it. The 3-vector arithmetic is plain floats.
        """
        tau = np.matvec(geometry.R_world_sets[1:, :, :2], u[1:]).tolist()
        z0, z1, z2 = geometry.z_world_shaft.tolist()
        x, y, w = geometry.p_world_tip.tolist()
        f0, f1, f2 = f_tip.tolist()
        tau_s = []
        for (t0, t1, t2), (p0, p1, p2) in zip(tau, geometry.p_world_sets[1:].tolist(), strict=True):
            r0, r1, r2 = x - p0, y - p1, w - p2
            m0, m1, m2 = r1 * f2 - r2 * f1, r2 * f0 - r0 * f2, r0 * f1 - r1 * f0
            h = m0 * z0 + m1 * z1 + m2 * z2
            tau_s.append((t0 - m0 + h * z0, t1 - m1 + h * z1, t2 - m2 + h * z2))
        (a0, a1, a2), (b0, b1, b2) = tau_s
        d0, d1, d2 = a0 - b0, a1 - b1, a2 - b2  # τ_s^II - τ_s^III
        dl = geometry.dl_m
        f_s = ((d1 * z2 - d2 * z1) / dl, (d2 * z0 - d0 * z2) / dl, (d0 * z1 - d1 * z0) / dl)
        f_norm = math.hypot(*f_s)
        if 1e3 * f_norm < self.config.min_sclera_force_for_location_mN:
            return np.array(f_s), f_norm, None, None, 0.0
        d_II, d_III = math.hypot(a0, a1, a2) / f_norm, math.hypot(b0, b1, b2) / f_norm
        return np.array(f_s), f_norm, d_II, d_III, dl - (d_III - d_II)

    def _sclera_at_port(
        self, u: np.ndarray, port: np.ndarray, geometry: ToolGeometry
    ) -> tuple[np.ndarray, float, float | None, float | None, float]:
        """``_sclera``'s figures with the port below set I: the force is set I's across the
        shaft, at the port, whose distances from II and III are the geometry's. Sets II and
        III are not read, so there is no gap to check (their stuck-grating check stays)."""
        f_s = geometry.R_world_sets[0, :, :2] @ u[0]
        f_norm = math.sqrt(f_s @ f_s)
        if 1e3 * f_norm < self.config.min_sclera_force_for_location_mN:
            return f_s, f_norm, None, None, 0.0
        d = (geometry.p_world_sets[1:] - port) @ geometry.z_world_shaft
        return f_s, f_norm, float(d[0]), float(d[1]), 0.0

    def _consistency_fault(
        self, f_s_norm: float, gap_m: float, new_sample: bool
    ) -> SensorFault | None:
        cfg = self.config
        force_mN = 1e3 * f_s_norm
        if force_mN < cfg.consistency_min_force_mN or gap_m <= cfg.consistency_tol_m:
            self._inconsistent_count = 0
        elif new_sample:
            self._inconsistent_count += 1
        if self._inconsistent_count < cfg.consistency_persistence:
            return None
        return SensorFault(
            "model_inconsistent",
            ("II", "III"),
            None,
            f"sclera moments at II and III disagree: Δl - (d_III - d_II) = {1e3 * gap_m:.2f} mm "
            f"at {force_mN:.0f} mN for {self._inconsistent_count} samples",
        )


_NAN3 = np.full(3, math.nan)
_NAN3.setflags(write=False)
_ZERO3 = np.zeros(3)
_ZERO3.setflags(write=False)


def _port_below_I(geometry: ToolGeometry) -> np.ndarray | None:
    """The port's point on the shaft axis when it is below set I, else None."""
    port = geometry.p_world_port
    if port is None:
        return None
    z, p_I = geometry.z_world_shaft, geometry.p_world_sets[0]
    h = float((port - p_I) @ z)
    return p_I + h * z if h < 0.0 else None


def _tip_force(
    u_I: np.ndarray, geometry: ToolGeometry, low_observability_deg: float
) -> tuple[np.ndarray, float, TipModel, float | None, bool, float]:
    """Tip force from set I's transverse force; see the module docstring."""
    A = geometry.R_world_sets[0, :, :2]  # world x and y of set I: F_t ↦ u_I is A^T F_t
    n = geometry.n_world_contact
    eta = None
    if n is not None:
        a = n @ A
        eta = math.sqrt(a @ a)
        if eta >= math.sin(math.radians(low_observability_deg)):
            signed = float(a @ u_I) / eta**2
            e = u_I - signed * a
            return signed * n, signed, "normal_contact", eta, False, math.sqrt(e @ e)
    f = A @ u_I
    return f, math.sqrt(f @ f), "transverse_only", eta, eta is not None, 0.0
