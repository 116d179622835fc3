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

Faults (docs/force_model.md): a NaN/inf or out-of-range grating, a grating whose value has not
changed over a window of samples (stuck/dead), and sclera moments at II and III that are not
parallel (the model's one redundancy) all make the dependent outputs NaN and are reported in
`ForceEstimate.faults`; they are never replaced by zeros.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from .calibration import N_GRATINGS, FbgCalibration
from .fbg import SET_NAMES, FbgReading, SetName, ToolGeometry, _cross, _norm

FaultKind = Literal["non_finite", "out_of_range", "stuck", "model_inconsistent"]
TipModel = Literal["normal_contact", "transverse_only"]

_P_COMMON = np.eye(N_GRATINGS) - np.ones((N_GRATINGS, N_GRATINGS)) / N_GRATINGS
_P_COMMON_T = _P_COMMON.T
_MODERATE = 1e150
"""Strains, biases and (P K_j)^+ entries up to this cannot overflow in `_transverse_loads`."""


def _moderate(bias: np.ndarray) -> bool:
    """Whether the bias is finite and its entries sum to at most _MODERATE in magnitude."""
    return sum(map(abs, bias.ravel().tolist())) <= _MODERATE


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


@dataclass(frozen=True)
class ForceEstimate:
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
            "transverse_only" (min-norm: the axial part is missing, a lower bound).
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

    @classmethod
    def _unchecked(cls, **fields: object) -> ForceEstimate:
        """ForceEstimate(**fields) for the per-tick estimate: the frozen dataclass's __init__
        sets each field through object.__setattr__, which costs a few µs. Every field must be
        given, by name; nothing is checked."""
        estimate = object.__new__(cls)
        estimate.__dict__.update(fields)
        return estimate

    def _replace(self, **changes: object) -> ForceEstimate:
        """dataclasses.replace(self, **changes), built as `_unchecked` does: the changes must
        be fields; they are not checked."""
        estimate = object.__new__(type(self))
        estimate.__dict__.update(self.__dict__, **changes)
        return estimate


class ForceEstimator:
    """Bias removal, common-mode rejection and least-squares inversion of the FBG model.

    Call `tare` (or `track_rest` every tick) while the tool is unloaded, then `estimate`
    every tick. The estimator keeps the short reading history the stuck-grating check needs.
    """

    def __init__(self, calibration: FbgCalibration, config: EstimatorConfig | None = None):
        """Precompute (P K_j)^+ for each set.

        Args:
            calibration: Calibrated K_j; its biases are used until `tare`.
            config: Thresholds; defaults when None.
        """
        self.calibration = calibration
        self.config = config or EstimatorConfig()
        self._pinv = np.stack([np.linalg.pinv(_P_COMMON @ K) for K in calibration.K])
        self._pinv_moderate = bool(np.abs(self._pinv).max() <= _MODERATE)
        self._bias = calibration.bias.copy()
        self._bias_moderate = _moderate(self._bias)
        self._history: deque[np.ndarray] = deque(maxlen=self.config.stuck_window)
        self._recent: deque[list[float]] = deque(maxlen=2)
        """The last two history entries as flat float lists, for the quick stuck test."""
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
        self._bias_moderate = _moderate(self._bias)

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
            self._bias_moderate = _moderate(self._bias)
        self._last_rest_t = reading.t

    def estimate(self, reading: FbgReading, geometry: ToolGeometry) -> ForceEstimate:
        """Estimate tip and sclera forces from one reading.

        Args:
            reading: Interrogator sample; repeats of the same t do not refill the history.
            geometry: Sensor poses and contact normal at the reading's time.

        Returns:
            The estimate, with its faults.
        """
        t, strain = reading.t, reading.strain
        new_sample = self._last_t is None or t > self._last_t
        values: list[float] = strain.ravel().tolist()
        if new_sample:
            self._history.append(strain)
            self._recent.append(values)
            self._last_t = t
        faults = self._grating_faults(values)
        # An invalid operation (inf - inf, 0 * inf) needs a non-finite value or an overflow:
        # without a grating fault, and with moderate bounds, there is none, and np.errstate
        # (which costs more than the arithmetic) can be skipped.
        if (
            faults
            or not self._pinv_moderate
            or not self._bias_moderate
            or not self.config.max_abs_strain <= _MODERATE
        ):
            with np.errstate(invalid="ignore"):
                u = self._transverse_loads(strain)
        else:
            u = self._transverse_loads(strain)
        tip = _tip_force(u[0], geometry, self.config.low_observability_deg)
        f_tip, signed, model, eta, low_obs, residual = tip
        f_s: np.ndarray | None = None
        f_s_norm = math.nan
        d_II: float | None = None
        d_III: float | None = None
        p_s: np.ndarray | None = None
        if faults:  # grating faults, each of one set
            if any("I" in f.sets for f in faults):
                f_tip, signed, residual = np.full(3, math.nan), math.nan, math.nan
            self._inconsistent_count = 0
        else:
            f_s, f_s_norm, d_II, d_III, gap_m = self._sclera(u, geometry, f_tip)
            fault = self._consistency_fault(f_s_norm, gap_m, new_sample)
            if fault is not None:
                faults.append(fault)
                f_s, f_s_norm, d_II, d_III = None, math.nan, None, None
            if d_II is not None:
                (p0, p1, p2), (z0, z1, z2) = geometry._plain.positions[1], geometry._plain.z
                p_s = np.array([p0 - d_II * z0, p1 - d_II * z1, p2 - d_II * z2])
        # The transverse-only force's signed magnitude is its norm (NaN with f_tip).
        tip_norm = signed if model == "transverse_only" else _norm(f_tip)
        return ForceEstimate._unchecked(
            t=t,
            f_world_tip=f_tip,
            f_world_sclera=np.full(3, math.nan) if f_s is None else f_s,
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

    def _transverse_loads(self, strain: np.ndarray) -> np.ndarray:
        """u_j = (P K_j)^+ P (ΔS_j - b_j) for the three sets, shape (3, 2)."""
        s = (strain - self._bias) @ _P_COMMON_T
        return np.einsum("jki,ji->jk", self._pinv, s)

    def _grating_faults(self, values: list[float]) -> list[SensorFault]:
        """Faults of each grating; values is the reading's strain flattened (set by set)."""
        cfg = self.config
        faults: list[SensorFault] = []
        full = len(self._history) == cfg.stuck_window
        # The peak-to-peak over the window is at least the change between its last two
        # samples, so a change beyond the tolerance there clears a grating without scanning
        # the window: a live grating is noisy. Windows under two samples are always scanned.
        quick = full and cfg.stuck_window >= 2
        previous, last = self._recent if quick else (values, values)
        window = np.stack(self._history) if full and not quick else None
        for k, value in enumerate(values):
            if (
                math.isfinite(value)
                and abs(value) <= cfg.max_abs_strain
                and (
                    not full or (quick and abs(last[k] - previous[k]) > cfg.stuck_tolerance_strain)
                )
            ):
                continue  # surely healthy
            j, i = divmod(k, N_GRATINGS)
            name = SET_NAMES[j]
            if not math.isfinite(value):
                faults.append(
                    SensorFault("non_finite", (name,), i, f"set {name} grating {i} reads {value}")
                )
            elif abs(value) > cfg.max_abs_strain:
                faults.append(
                    SensorFault(
                        "out_of_range",
                        (name,),
                        i,
                        f"set {name} grating {i} reads {value:.3g} strain, beyond "
                        f"±{cfg.max_abs_strain:.3g}",
                    )
                )
            elif full:
                if window is None:
                    window = np.stack(self._history)
                if np.ptp(window[:, j, i]) <= cfg.stuck_tolerance_strain:
                    faults.append(
                        SensorFault(
                            "stuck",
                            (name,),
                            i,
                            f"set {name} grating {i} stuck at {value:.6g} for "
                            f"{cfg.stuck_window} samples",
                        )
                    )
        return faults

    def _sclera(
        self, u: np.ndarray, geometry: ToolGeometry, f_tip: np.ndarray
    ) -> tuple[np.ndarray, float, float | None, float | None, float]:
        """(F_s, |F_s|, d_II, d_III, Δl - (d_III - d_II)); see the module docstring."""
        g = geometry._plain
        f = f_tip.tolist()
        rotations = (geometry.R_world_II, geometry.R_world_III)
        R = rotations[0]
        # τ_s^j = τ_j - (p_t - p_j) × F_t: the tip force's moment goes into each set's frame,
        # the rest of the set's moment back into the world. With one rotation for both sets,
        # each step is one batched product (see the note at the top of fbg.py). Small arrays
        # are made from flat lists, which numpy converts faster than nested ones.
        (x, y, z), (f0, f1, f2) = g.tip, f
        (p0, p1, p2), (q0, q1, q2) = g.positions[1:]
        r0, r1, r2 = x - p0, y - p1, z - p2  # p_t - p_II
        s0, s1, s2 = x - q0, y - q1, z - q2  # p_t - p_III
        tip_moments = np.array(  # r × F_t and s × F_t, as _cross
            [
                r1 * f2 - r2 * f1,
                r2 * f0 - r0 * f2,
                r0 * f1 - r1 * f0,
                s1 * f2 - s2 * f1,
                s2 * f0 - s0 * f2,
                s0 * f1 - s1 * f0,
            ]
        ).reshape(2, 3)
        if g.same_rotation:
            tau_tip = np.matvec(R.T, tip_moments)[:, :2].tolist()
        else:
            tau_tip = [
                (Rj.T @ m).tolist()[:2] for Rj, m in zip(rotations, tip_moments, strict=True)
            ]
        _, (u0, u1), (v0, v1) = u.tolist()
        (t0, t1), (w0, w1) = tau_tip
        u_rest = np.array([u0 - t0, u1 - t1, v0 - w0, v1 - w1]).reshape(2, 2)
        if g.same_rotation:
            tau_s = np.matvec(R[:, :2], u_rest)
            (a0, a1, a2), (b0, b1, b2) = tau_s.tolist()
        else:
            tau_s = [Rj[:, :2] @ w for Rj, w in zip(rotations, u_rest, strict=True)]
            (a0, a1, a2), (b0, b1, b2) = tau_s[0].tolist(), tau_s[1].tolist()
        dl = geometry.dl_m
        c0, c1, c2 = _cross((a0 - b0, a1 - b1, a2 - b2), g.z)
        f_s = np.array([c0 / dl, c1 / dl, c2 / dl])
        f_norm = _norm(f_s)
        if 1e3 * f_norm < self.config.min_sclera_force_for_location_mN:
            return f_s, f_norm, None, None, 0.0
        sq_II, sq_III = np.vecdot(tau_s, tau_s).tolist()  # _norm(τ_s^j)², in one call
        d_II = math.sqrt(sq_II) / f_norm
        d_III = math.sqrt(sq_III) / f_norm
        return f_s, f_norm, d_II, d_III, dl - (d_III - d_II)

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


def _tip_force(
    u_I: np.ndarray, geometry: ToolGeometry, low_observability_deg: float
) -> tuple[np.ndarray, float, TipModel, float | None, bool, float]:
    """Tip force from set I's transverse force; see the module docstring."""
    A = geometry.R_world_I[:, :2].T
    n = geometry.n_world_contact
    if n is None:
        f = A.T @ u_I
        return f, _norm(f), "transverse_only", None, False, 0.0
    a = A @ n
    eta = _norm(a)
    if eta < math.sin(math.radians(low_observability_deg)):
        f = A.T @ u_I
        return f, _norm(f), "transverse_only", eta, True, 0.0
    signed = float(a.dot(u_I)) / eta**2  # a @ u_I, bit for bit
    (a0, a1), (u0, u1) = a.tolist(), u_I.tolist()
    residual = _norm(np.array([u0 - signed * a0, u1 - signed * a1]))
    return signed * n, signed, "normal_contact", eta, False, residual
