"""Low-pass of the FBG force estimate before display and the safety monitor.

A first-order filter (time constant ``tau_s``) on the force vectors: with the default 4 ms
the white noise drops by about 2.8× for a delay of 4 ms, under 0.03 mN of lag at the
retina-press speed (6 mN/s). A non-finite or faulty estimate passes through unchanged and
restarts the filter, so a fault is never smoothed away.
"""

from __future__ import annotations

import math

import msgspec
import numpy as np

from server.sensing import ForceEstimate


class ForceFilter:
    def __init__(self, tau_s: float, dt_s: float):
        if tau_s < 0.0 or dt_s <= 0.0:
            raise ValueError("tau_s must be >= 0 and dt_s > 0")
        self.alpha = 1.0 if tau_s == 0.0 else 1.0 - math.exp(-dt_s / tau_s)
        self._tip: list[float] | None = None
        self._sclera: list[float] | None = None

    def reset(self) -> None:
        self._tip = self._sclera = None

    def __call__(self, est: ForceEstimate) -> ForceEstimate:
        # Per tick: the update is elementwise, so plain floats give numpy's results bit for
        # bit; the norms stay numpy's dot (BLAS rounds differently from plain floats).
        tip, sclera = est.f_world_tip.tolist(), est.f_world_sclera.tolist()
        if not est.healthy or not _finite(tip + sclera):
            self.reset()
            return est
        a = self.alpha
        if self._tip is not None and self._sclera is not None:
            (t0, t1, t2), (u0, u1, u2) = self._tip, tip
            (s0, s1, s2), (v0, v1, v2) = self._sclera, sclera
            tip = [t0 + a * (u0 - t0), t1 + a * (u1 - t1), t2 + a * (u2 - t2)]
            sclera = [s0 + a * (v0 - s0), s1 + a * (v1 - s1), s2 + a * (v2 - s2)]
        self._tip, self._sclera = tip, sclera
        f_tip, f_sclera = np.array(tip), np.array(sclera)
        tip_mN = 1e3 * math.sqrt(f_tip.dot(f_tip))  # np.linalg.norm's arithmetic
        signed = (
            math.copysign(tip_mN, est.tip_signed_mN)
            if est.tip_model in ("normal_contact", "port_unobservable")
            else tip_mN
        )
        return msgspec.structs.replace(
            est,
            f_world_tip=f_tip,
            f_world_sclera=f_sclera,
            tip_force_mN=tip_mN,
            sclera_force_mN=1e3 * math.sqrt(f_sclera.dot(f_sclera)),
            tip_signed_mN=signed,
        )


def _finite(values: list[float]) -> bool:
    """Whether every value is finite (a sum of finite terms is finite unless it overflows)."""
    return math.isfinite(sum(values)) or all(map(math.isfinite, values))
