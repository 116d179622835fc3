"""Force feedback for the haptic device.

In the eye frame::

    F_fixture = k * (p_shaped - p_requested)      k in N/mm of eye-frame offset
    F_tip     = g * f_tip                         g = 200: 7.5 mN -> 1.5 N

``F_fixture`` is a spring pulling the hand toward where goal shaping (eye
clamp, orientation cone, ...) moved the requested goal, so virtual fixtures
are felt as walls. ``f_tip`` is the estimated force of the tissue on the tool
tip, so the hand feels what the tip feels. The sum is rotated into the device
frame (``R_eye_device^T``), saturated in magnitude at ``max_force_N`` (Omni:
~3.3 N continuous) and rate-limited: the force vector changes by at most
``max_force_rate_N_s * dt`` per call.

The force is exactly zero when teleoperation is disengaged or the input is
stale (and it then restarts from zero), and the fixture term is dropped while
the clutch is held (the hand is not coupled to the goal then). A non-finite
input yields zero as well: no force is safer than a wrong one.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from .teleop_config import DEFAULT_R_EYE_DEVICE, FeedbackConfig


class ForceFeedback:
    """Computes the device force once per control tick.

    Args:
        config: Gains and limits.
        R_eye_device: The mapping's rotation (device vectors -> eye frame).
    """

    def __init__(
        self,
        config: FeedbackConfig | None = None,
        *,
        R_eye_device: npt.ArrayLike = DEFAULT_R_EYE_DEVICE,
    ) -> None:
        self.config = config or FeedbackConfig()
        self.R_eye_device = np.asarray(R_eye_device, dtype=float)
        self._R_rows = self.R_eye_device.tolist()
        self._f_dev = np.zeros(3)

    @property
    def last_force_N(self) -> np.ndarray:
        """The last force returned, device frame."""
        return self._f_dev.copy()

    def reset(self) -> None:
        """Forget the previous output; the next force ramps up from zero."""
        self._f_dev = np.zeros(3)

    def target_force_eye(
        self,
        requested_p_eye: npt.ArrayLike,
        shaped_p_eye: npt.ArrayLike,
        tip_force_eye_N: npt.ArrayLike,
        *,
        clutched: bool = False,
    ) -> np.ndarray:
        """Unsaturated, unlimited force in the eye frame (N)."""
        return np.array(
            self._target_xyz(
                _xyz(requested_p_eye), _xyz(shaped_p_eye), _xyz(tip_force_eye_N), clutched
            )
        )

    def _target_xyz(self, requested: Vec3, shaped: Vec3, tip: Vec3, clutched: bool) -> Vec3:
        """``target_force_eye`` on plain floats (3-vectors: numpy's per-call cost dominates)."""
        cfg = self.config
        g = cfg.tip_force_gain
        if clutched:
            return g * tip[0], g * tip[1], g * tip[2]
        k = cfg.fixture_stiffness_N_per_mm
        return (
            k * (1e3 * (shaped[0] - requested[0])) + g * tip[0],
            k * (1e3 * (shaped[1] - requested[1])) + g * tip[1],
            k * (1e3 * (shaped[2] - requested[2])) + g * tip[2],
        )

    def compute(
        self,
        *,
        requested_p_eye: npt.ArrayLike,
        shaped_p_eye: npt.ArrayLike,
        tip_force_eye_N: npt.ArrayLike,
        dt_s: float,
        engaged: bool,
        stale: bool,
        clutched: bool = False,
    ) -> np.ndarray:
        """Force to send to the device, device frame, newtons.

        Args:
            requested_p_eye: Goal requested by the operator (mapping output).
            shaped_p_eye: The same goal after goal shaping.
            tip_force_eye_N: Estimated tissue force on the tip, eye frame.
            dt_s: Time since the previous call.
            engaged: Teleoperation is engaged.
            stale: The device input is stale (watchdog not OK).
            clutched: The clutch is held.
        """
        if not engaged or stale:
            self.reset()
            return self._f_dev.copy()
        e0, e1, e2 = self._target_xyz(
            _xyz(requested_p_eye), _xyz(shaped_p_eye), _xyz(tip_force_eye_N), clutched
        )
        if not all(map(math.isfinite, (e0, e1, e2, dt_s))):
            self.reset()
            return self._f_dev.copy()
        # f = R_eye_deviceᵀ f_eye, saturated at max_force_N, then rate limited.
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = self._R_rows
        f0 = r00 * e0 + r10 * e1 + r20 * e2
        f1 = r01 * e0 + r11 * e1 + r21 * e2
        f2 = r02 * e0 + r12 * e1 + r22 * e2
        cfg = self.config
        norm = math.sqrt(f0 * f0 + f1 * f1 + f2 * f2)
        if norm > cfg.max_force_N:
            k = cfg.max_force_N / norm
            f0, f1, f2 = f0 * k, f1 * k, f2 * k
        p0, p1, p2 = self._f_dev.tolist()
        s0, s1, s2 = f0 - p0, f1 - p1, f2 - p2
        max_step = cfg.max_force_rate_N_s * max(dt_s, 0.0)
        step_norm = math.sqrt(s0 * s0 + s1 * s1 + s2 * s2)
        if step_norm > max_step:
            k = max_step / step_norm
            s0, s1, s2 = s0 * k, s1 * k, s2 * k
        self._f_dev = np.array((p0 + s0, p1 + s1, p2 + s2))
        return self._f_dev.copy()


Vec3 = tuple[float, float, float]


def _xyz(v: npt.ArrayLike) -> Vec3:
    x, y, z = np.asarray(v, dtype=float).tolist()
    return x, y, z
