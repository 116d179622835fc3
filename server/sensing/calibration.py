"""Lab calibration of the FBG sensor sets: fit K_j and the grating biases from known loads.

Each set j maps a known transverse load u (a force [F_x, F_y] in N for set I, a bending
moment [τ_x, τ_y] in N·m for sets II and III, in the set's own frame) to a reading
ΔS_j ∈ R^3 (strain):

    ΔS_j = K_j u + b_j + e,        K_j ∈ R^{3×2}, b_j ∈ R^3,

so stacking N samples, [u^T 1] [K_j^T; b_j^T] = ΔS_j^T is an ordinary least-squares problem
in the 3×3 unknowns [K_j^T; b_j^T]. Common-mode temperature drift during the session lands in
the residual and, through the constant column, in b_j; the estimator removes the common mode
of K_j and of the reading anyway (see estimator.py).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

N_SETS = 3
"""Sensor sets I, II and III."""

N_GRATINGS = 3
"""Gratings per set, 120° apart around the fiber bundle."""


class CalibrationError(ValueError):
    """Raised when calibration data cannot determine a gain matrix."""


@dataclass(frozen=True)
class SetFit:
    """Least-squares fit of one sensor set.

    Attributes:
        K: Gain matrix, shape (3, 2): strain per N (set I) or per N·m (sets II, III).
        bias: Reading at zero load, shape (3,), strain.
        residual_rms: RMS fit residual per grating, shape (3,), strain.
        n_samples: Number of (load, reading) pairs used.
    """

    K: np.ndarray
    bias: np.ndarray
    residual_rms: np.ndarray
    n_samples: int


@dataclass(frozen=True)
class FbgCalibration:
    """Gain matrices and biases of the three sets (rows in the order I, II, III).

    Attributes:
        K: Gain matrices, shape (3, 3, 2): K[j] maps set j's transverse load to its reading.
        bias: Per-grating readings at zero load, shape (3, 3), strain.
    """

    K: np.ndarray
    bias: np.ndarray

    def __post_init__(self) -> None:
        K = np.array(self.K, dtype=float)
        bias = np.array(self.bias, dtype=float)
        if K.shape != (N_SETS, N_GRATINGS, 2):
            raise CalibrationError(f"K must have shape (3, 3, 2), got {K.shape}")
        if bias.shape != (N_SETS, N_GRATINGS):
            raise CalibrationError(f"bias must have shape (3, 3), got {bias.shape}")
        if not (np.all(np.isfinite(K)) and np.all(np.isfinite(bias))):
            raise CalibrationError("calibration contains non-finite values")
        K.setflags(write=False)
        bias.setflags(write=False)
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "bias", bias)

    @classmethod
    def from_fits(cls, fits: Sequence[SetFit]) -> FbgCalibration:
        """Assemble a calibration from the fits of sets I, II and III, in that order."""
        if len(fits) != N_SETS:
            raise CalibrationError(f"need one fit per set (3), got {len(fits)}")
        return cls(K=np.stack([f.K for f in fits]), bias=np.stack([f.bias for f in fits]))


def fit_set(pairs: Sequence[tuple[npt.ArrayLike, npt.ArrayLike]]) -> SetFit:
    """Fit one set's gain matrix and bias from (known load, reading) pairs.

    Args:
        pairs: Each item is (u, ΔS): the known transverse load in the set's frame, shape (2,)
            (N for set I, N·m for sets II and III), and the reading, shape (3,) strain.

    Returns:
        The fit. K and bias are the least-squares solution of ΔS = K u + b.

    Raises:
        CalibrationError: Fewer than 4 pairs, non-finite data, or loads that do not span
            both transverse directions.
    """
    if len(pairs) < 4:
        raise CalibrationError(f"need at least 4 (load, reading) pairs, got {len(pairs)}")
    loads = np.array([np.asarray(u, dtype=float) for u, _ in pairs])
    readings = np.array([np.asarray(s, dtype=float) for _, s in pairs])
    if loads.shape != (len(pairs), 2) or readings.shape != (len(pairs), N_GRATINGS):
        raise CalibrationError(
            f"loads must be (N, 2) and readings (N, 3), got {loads.shape} and {readings.shape}"
        )
    if not (np.all(np.isfinite(loads)) and np.all(np.isfinite(readings))):
        raise CalibrationError("calibration data contains non-finite values")
    A = np.hstack([loads, np.ones((len(pairs), 1))])
    # Loads must excite both axes independently of the constant (bias) column.
    scale = np.linalg.norm(A, axis=0)
    singular = np.linalg.svd(A / np.where(scale > 0.0, scale, 1.0), compute_uv=False)
    if np.any(scale == 0.0) or singular[-1] < 1e-6 * singular[0]:
        raise CalibrationError("loads do not span both transverse directions")
    X, *_ = np.linalg.lstsq(A, readings, rcond=None)
    residual = readings - A @ X
    return SetFit(
        K=X[:2].T.copy(),
        bias=X[2].copy(),
        residual_rms=np.sqrt(np.mean(residual**2, axis=0)),
        n_samples=len(pairs),
    )


def calibrate(
    pairs_I: Sequence[tuple[npt.ArrayLike, npt.ArrayLike]],
    pairs_II: Sequence[tuple[npt.ArrayLike, npt.ArrayLike]],
    pairs_III: Sequence[tuple[npt.ArrayLike, npt.ArrayLike]],
) -> FbgCalibration:
    """Fit all three sets (see `fit_set`) and return the combined calibration."""
    return FbgCalibration.from_fits([fit_set(pairs_I), fit_set(pairs_II), fit_set(pairs_III)])
