"""Where the RCM is, and where the loop believes the eye is: three policies.

- ``registered``: the RCM at the registered port and every eye constraint at the
  registered pose (the seed's "perfect registration"; the eye's motion is not seen).
- ``adaptive``: adaptive sclera force control (after Esfandiari et al. 2023, 2024, on
  SHER 2.1 with an FBG tool). The RCM target moves along the FBG *estimate* of the sclera
  force (never the ground truth) so that the force goes toward zero, with a deadband, a
  bounded rate and a bounded total offset; the eye pose is estimated from where that puts
  the port, and the eye constraints follow the estimate. The law is in docs/force_model.md.
- ``tracked``: the eye pose is measured (an eye tracker in the microscope: the robot's
  ``Measurements.R_eye_tracked``, exact in simulation), the upper
  bound to compare with.

Every policy only moves targets: the RCM stays a hard row of the QP, the eye boundary and
the goal shaping stay on, and the safety monitor sees every tick.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from server.model.eye import EyeGeometry, rotation_angle, rotation_taking
from server.protocol.commands import RCM_POLICIES

POLICIES = RCM_POLICIES


@dataclass(frozen=True)
class AdaptiveRcmConfig:
    """The adaptive law's parameters (docs/force_model.md, "Adaptive sclera force control").

    Esfandiari et al. move the RCM with a velocity proportional to the measured sclera force
    once it leaves a small band. Our gain puts the loop's time constant at
    1 / (gain · k_s) = 13 ms against the sclera's 300 N/m, well above the FBG filter's 4 ms;
    at 4 mm/s of port motion (a saccade-like step of the globe) it leaves 16 mN beyond the
    deadband.
    """

    gain_mm_s_per_mN: float = 0.25
    """RCM speed per mN of sclera force past the deadband (0.25 m/s per N)."""
    deadband_mN: float = 5.0
    """Below this the RCM stays (the filtered estimate's noise is about 0.6 mN RMS)."""
    max_rate_mm_s: float = 10.0
    """Bound on the RCM's speed (also for any policy change: targets never jump)."""
    max_offset_mm: float = 3.0
    """Bound on the RCM's total offset from the registered port (the globe turning 15°)."""
    sclera_stiffness_N_m: float = 300.0
    """The sclera's lateral stiffness assumed by the eye-pose estimate (the sim's, here)."""


@dataclass(frozen=True)
class RcmPolicyConfig:
    policy: str = "registered"
    """One of ``POLICIES``; switchable live (``rcm/policy``)."""
    adaptive: AdaptiveRcmConfig = field(default_factory=AdaptiveRcmConfig)


@dataclass(frozen=True)
class AdaptiveStep:
    """One tick of the adaptive law (the pure function, for tests)."""

    offset_m: np.ndarray
    """The RCM's offset from the registered port after the step (world, m)."""
    velocity_m_s: np.ndarray
    clipped: str | None
    """``rate`` or ``offset`` when a bound acted."""


def adaptive_step(
    offset_m: np.ndarray,
    f_world_sclera_N: np.ndarray,
    shaft_axis: np.ndarray,
    dt: float,
    config: AdaptiveRcmConfig,
) -> AdaptiveStep:
    r"""The adaptive law, one tick.

    With :math:`\hat F_\perp` the estimate's part across the shaft (the force of the sclera
    on the tool: it points from the shaft toward the port),

    .. math::
        e = \max(0, |\hat F_\perp| - F_{db}) \hat F_\perp / |\hat F_\perp|, \quad
        v = k_a e \text{ with } |v| \le v_{max}, \quad
        o \leftarrow \Pi_{|o| \le o_{max}}(o + v\,dt).

    A non-finite estimate (a faulted sensor) leaves the offset where it is.
    """
    f = np.asarray(f_world_sclera_N, dtype=float)
    if not np.isfinite(f).all():
        return AdaptiveStep(offset_m.copy(), np.zeros(3), None)
    z = shaft_axis / math.sqrt(float(shaft_axis @ shaft_axis))
    f_perp = f - (f @ z) * z
    mag = math.sqrt(float(f_perp @ f_perp))
    excess = mag - config.deadband_mN * 1e-3
    if excess <= 0.0:
        return AdaptiveStep(offset_m.copy(), np.zeros(3), None)
    v = config.gain_mm_s_per_mN * excess * (f_perp / mag)  # mm/s per mN is m/s per N.
    clipped = None
    v_max = config.max_rate_mm_s * 1e-3
    speed = math.sqrt(float(v @ v))
    if speed > v_max:
        v, clipped = v * (v_max / speed), "rate"
    o = offset_m + v * dt
    o_max = config.max_offset_mm * 1e-3
    n = math.sqrt(float(o @ o))
    if n > o_max:
        o, clipped = o * (o_max / n), "offset"
    return AdaptiveStep(o, v, clipped)


class RcmPolicy:
    """The RCM target and the estimated eye rotation, one update per tick."""

    def __init__(self, eye: EyeGeometry, config: RcmPolicyConfig):
        if config.policy not in POLICIES:
            raise ValueError(f"RCM policy must be one of {', '.join(POLICIES)}")
        self.eye = eye
        self.config = config
        self.policy = config.policy
        self._c = eye.center_world
        self._port0 = eye.port_world
        self.reset()

    def reset(self) -> None:
        self.offset_m = np.zeros(3)
        """The applied RCM target's offset from the registered port (world, m)."""
        self._adaptive_offset = np.zeros(3)
        self.R_est = np.eye(3)
        self._R_is_identity = True
        self.clipped: str | None = None

    def set_policy(self, policy: str) -> None:
        """Switch live; the targets move to the new policy's at the bounded rate."""
        if policy not in POLICIES:
            raise ValueError(f"RCM policy must be one of {', '.join(POLICIES)}")
        if policy == "adaptive" and self.policy != "adaptive":
            self._adaptive_offset = self.offset_m.copy()  # Start from where the RCM is.
        self.policy = policy

    @property
    def at_rest(self) -> bool:
        """The targets are the registered ones (nothing to update for ``registered``)."""
        return not self.offset_m.any() and self._R_is_identity

    @property
    def rcm_target_world(self) -> np.ndarray:
        return self._port0 + self.offset_m

    def update(
        self,
        dt: float,
        *,
        f_world_sclera_N: np.ndarray,
        shaft_axis: np.ndarray,
        R_tracked: np.ndarray,
    ) -> None:
        """One tick: the policy's RCM offset and eye rotation, approached at bounded rates.

        ``R_tracked``, the eye tracker's reading of the globe's rotation, is read by
        ``tracked`` only.
        """
        cfg = self.config.adaptive
        rel0 = self._port0 - self._c
        if self.policy == "registered":
            want_offset, want_R = np.zeros(3), np.eye(3)
        elif self.policy == "tracked":
            want_R = R_tracked
            want_offset = want_R @ rel0 - rel0
        else:
            step = adaptive_step(self._adaptive_offset, f_world_sclera_N, shaft_axis, dt, cfg)
            self._adaptive_offset = step.offset_m
            self.clipped = step.clipped
            want_offset = step.offset_m
            # The port is where the shaft (at the RCM target) would be pulled to: F / k_s on.
            f = np.asarray(f_world_sclera_N, dtype=float)
            if np.isfinite(f).all():
                z = shaft_axis / math.sqrt(float(shaft_axis @ shaft_axis))
                f_perp = f - (f @ z) * z
                p_port = self._port0 + self.offset_m + f_perp / cfg.sclera_stiffness_N_m
                want_R = rotation_taking(rel0, p_port - self._c)
            else:
                want_R = self.R_est
        self.offset_m = self._toward(self.offset_m, want_offset, cfg.max_rate_mm_s * 1e-3 * dt)
        self.R_est = self._turn_toward(self.R_est, want_R, cfg.max_rate_mm_s * 1e-3 * dt)
        self._R_is_identity = bool(np.array_equal(self.R_est, np.eye(3)))

    @staticmethod
    def _toward(x: np.ndarray, target: np.ndarray, max_step: float) -> np.ndarray:
        d = target - x
        n = math.sqrt(float(d @ d))
        return target.copy() if n <= max_step else x + d * (max_step / n)

    def _turn_toward(self, R: np.ndarray, target: np.ndarray, max_step_m: float) -> np.ndarray:
        """Toward ``target`` by at most ``max_step_m`` of port travel (an angle of
        ``max_step_m`` over the port radius)."""
        dR = target @ R.T
        angle = rotation_angle(dR)
        max_angle = max_step_m / self.eye.config.port_radius_m
        if angle <= max_angle:
            return np.array(target, dtype=float)
        # Part of the way about the same axis (Rodrigues with the scaled angle).
        w = np.array([dR[2, 1] - dR[1, 2], dR[0, 2] - dR[2, 0], dR[1, 0] - dR[0, 1]])
        k = w / (2.0 * math.sin(angle))
        K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
        a = max_angle
        step = np.eye(3) + math.sin(a) * K + (1.0 - math.cos(a)) * (K @ K)
        return step @ R


__all__ = [
    "POLICIES",
    "AdaptiveRcmConfig",
    "AdaptiveStep",
    "RcmPolicy",
    "RcmPolicyConfig",
    "adaptive_step",
]
