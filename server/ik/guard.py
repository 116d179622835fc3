"""Output guard: a step that is not finite, leaves a limit or the port is never applied."""

from __future__ import annotations

import math

import numpy as np

from server.model.robot_config import RobotConfig


class OutputGuard:
    """Checks a proposed joint step; the caller holds its last safe q when it fails.

    mink issues #103/#104 report runaway joint values even with a ConfigurationLimit,
    so the solver's output is checked, not trusted.
    """

    def __init__(self, config: RobotConfig, rcm_tol_m: float):
        self.lower = np.array(config.lower())
        self.upper = np.array(config.upper())
        self.vmax = np.array(config.max_velocity())
        self.rcm_tol_m = rcm_tol_m
        self._vmax = self.vmax.tolist()
        tol = 1e-7  # Range tolerance (the solver's bounds hold to ~1e-10).
        self._lo = [x - tol for x in self.lower.tolist()]
        self._hi = [x + tol for x in self.upper.tolist()]
        self._dt = math.nan
        self._fast: list[float] = []
        """Per-joint step limits at ``_dt``: v dt (1 + 1e-6) + 1e-12."""

    def fit_speed(self, dq: np.ndarray, dt: float, slack: float = 0.02) -> np.ndarray:
        """Scale a step whose speed overshoots by solver tolerance (≤ ``slack``) back inside.

        Scaling toward zero keeps every other row satisfied: the current q is feasible and
        the RCM and boundary rows are linear with a feasible zero step.
        """
        ratio = max(abs(d) / (v * dt) for d, v in zip(dq.tolist(), self._vmax, strict=True))
        if 1.0 < ratio <= 1.0 + slack:
            return dq / ratio
        return dq

    def check(self, q: np.ndarray, dq: np.ndarray | None, dt: float) -> str | None:
        """Reason the step q -> q + dq is unsafe, or None.

        Seven joints: plain floats, the same element-wise arithmetic as numpy's.
        """
        if dq is None:
            return "no solution"
        if dq.shape != q.shape:
            return "non-finite step"
        steps = dq.tolist()
        if not all(map(math.isfinite, steps)):
            return "non-finite step"
        bounds = zip(q.tolist(), steps, self._lo, self._hi, strict=True)
        out = [i for i, (x, d, lo, hi) in enumerate(bounds) if not lo <= x + d <= hi]
        if out:
            return f"joint range: {', '.join(f'q{i + 1}' for i in out)}"
        if dt != self._dt:  # The loop's dt is fixed: the limits once.
            self._dt, self._fast = dt, [v * dt * (1 + 1e-6) + 1e-12 for v in self._vmax]
        fast = [i for i, (d, v) in enumerate(zip(steps, self._fast, strict=True)) if abs(d) > v]
        if fast:
            return f"joint velocity: {', '.join(f'q{i + 1}' for i in fast)}"
        return None

    def check_rcm(self, rcm_err_m: float, rcm_before_m: float = 0.0) -> str | None:
        """A step may not leave the port: its RCM error must stay within the tolerance or
        (recovering from a larger one, e.g. a re-registered port) must not grow."""
        limit = max(self.rcm_tol_m, rcm_before_m * (1.0 + 1e-6))
        if not math.isfinite(rcm_err_m) or rcm_err_m > limit:
            return f"RCM error {rcm_err_m * 1e3:.4f} mm"
        return None
