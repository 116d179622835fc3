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

import numpy as np
import numpy.typing as npt

from .config import DEFAULT_R_EYE_DEVICE, FeedbackConfig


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
        cfg = self.config
        offset_mm = 1e3 * (np.asarray(shaped_p_eye, float) - np.asarray(requested_p_eye, float))
        fixture = np.zeros(3) if clutched else cfg.fixture_stiffness_N_per_mm * offset_mm
        return fixture + cfg.tip_force_gain * np.asarray(tip_force_eye_N, dtype=float)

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
        f_eye = self.target_force_eye(
            requested_p_eye, shaped_p_eye, tip_force_eye_N, clutched=clutched
        )
        if not (np.isfinite(f_eye).all() and np.isfinite(dt_s)):
            self.reset()
            return self._f_dev.copy()
        f = self.R_eye_device.T @ f_eye
        norm = float(np.linalg.norm(f))
        if norm > self.config.max_force_N:
            f *= self.config.max_force_N / norm
        step = f - self._f_dev
        max_step = self.config.max_force_rate_N_s * max(dt_s, 0.0)
        step_norm = float(np.linalg.norm(step))
        if step_norm > max_step:
            step *= max_step / step_norm
        self._f_dev = self._f_dev + step
        return self._f_dev.copy()
