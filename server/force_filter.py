"""Low-pass of the FBG force estimate before display and the safety monitor.

A first-order filter (time constant ``tau_s``) on the force vectors: with the default 4 ms
the white noise drops by about 2.8× for a delay of 4 ms, under 0.03 mN of lag at the
retina-press speed (6 mN/s). A non-finite or faulty estimate passes through unchanged and
restarts the filter, so a fault is never smoothed away.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from server.sensing import ForceEstimate


class ForceFilter:
    def __init__(self, tau_s: float, dt_s: float):
        if tau_s < 0.0 or dt_s <= 0.0:
            raise ValueError("tau_s must be >= 0 and dt_s > 0")
        self.alpha = 1.0 if tau_s == 0.0 else 1.0 - math.exp(-dt_s / tau_s)
        self._tip: np.ndarray | None = None
        self._sclera: np.ndarray | None = None

    def reset(self) -> None:
        self._tip = self._sclera = None

    def __call__(self, est: ForceEstimate) -> ForceEstimate:
        if not est.healthy or not (
            np.all(np.isfinite(est.f_world_tip)) and np.all(np.isfinite(est.f_world_sclera))
        ):
            self.reset()
            return est
        a = self.alpha
        self._tip = (
            est.f_world_tip if self._tip is None else self._tip + a * (est.f_world_tip - self._tip)
        )
        self._sclera = (
            est.f_world_sclera
            if self._sclera is None
            else self._sclera + a * (est.f_world_sclera - self._sclera)
        )
        tip_mN = 1e3 * float(np.linalg.norm(self._tip))
        signed = (
            math.copysign(tip_mN, est.tip_signed_mN)
            if est.tip_model == "normal_contact"
            else tip_mN
        )
        return dataclasses.replace(
            est,
            f_world_tip=self._tip.copy(),
            f_world_sclera=self._sclera.copy(),
            tip_force_mN=tip_mN,
            sclera_force_mN=1e3 * float(np.linalg.norm(self._sclera)),
            tip_signed_mN=signed,
        )
