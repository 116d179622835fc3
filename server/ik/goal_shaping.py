"""Goal shaping: the seed's getConstrainedGoal (clamp, direction cone) and getNewGoalOmni
(a P step toward the requested goal, capped at a maximum speed, slower near the retina)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from server.ik.ik_config import GoalShapingConfig
from server.kernels import shaping as ks
from server.model.eye import EyeGeometry
from server.model.kinematics import check_vector, snake_fk


class InvalidGoal(ValueError):
    """A requested goal that is not a finite 3-vector and a non-zero finite direction."""


@dataclass(frozen=True)
class ShapedGoal:
    """One tick's goal, in the eye frame (m), with what shaping did to it."""

    p_eye: np.ndarray
    """The active goal the IK tracks (after the rate limit)."""
    dir: np.ndarray
    target_p_eye: np.ndarray
    """The requested goal after clamping and the cones (before the rate limit)."""
    target_dir: np.ndarray
    requested_p_eye: np.ndarray
    requested_dir: np.ndarray
    modifications: tuple[str, ...]
    """Any of: retina_margin, lens, cone, reach, rate_limited, slow_zone, lens_path."""
    speed_cap_mm_s: float
    retina_distance_m: float


Vec3 = tuple[float, float, float]
"""Per-tick geometry runs on float triples (``server.kernels.shaping``)."""


def _vec3(v: np.ndarray) -> Vec3:
    x, y, z = v.tolist()
    return (x, y, z)


def unit(v: np.ndarray) -> np.ndarray:
    return v / math.sqrt(float(v @ v))


def _planar_snake_offsets(n: int = 91) -> tuple[np.ndarray, np.ndarray]:
    """Tip offset of a single-axis bend θ in [0, 90°] from "1_2": (axial, lateral) in m."""
    angles = np.linspace(0.0, math.pi / 2, n)
    offsets = np.array([snake_fk(a, 0.0)[[2, 0], 3] for a in angles])
    return angles, offsets


class GoalShaper:
    """Turns requested goals into safe, rate-limited active goals (eye frame)."""

    def __init__(self, eye: EyeGeometry, config: GoalShapingConfig):
        self.eye = eye
        self.config = config
        self._bend_angles, self._bend_offsets = _planar_snake_offsets()
        self._bend_step = float(self._bend_angles[1] - self._bend_angles[0])
        self._center = _vec3(eye.center_eye)
        self._lens_center = _vec3(eye.lens_center_world - eye.port_world)
        # Lens keep-out grown by the goal margin: level = |(p - c_L) @ M| (EyeGeometry).
        self._lens_M = eye.lens_metric(eye.config.lens_margin_m + config.goal_margin_m)
        self._table = np.ascontiguousarray(self._bend_offsets)
        self._params = np.zeros(ks.N_PARAMS)
        params = {
            ks.P_GOAL_MARGIN: config.goal_margin_m,
            ks.P_CONE_NEAR: config.cone_near_deg,
            ks.P_CONE_FAR: config.cone_far_deg,
            ks.P_CONE_FAR_M: config.cone_far_m,
            ks.P_REACH_HALF: math.radians(config.reach_cone_deg),
            ks.P_GAIN: config.gain_per_s,
            ks.P_NEAR_SPEED: config.near_speed_mm_s,
            ks.P_SLOW_ZONE: config.slow_zone_m,
            ks.P_SLOW_RAMP: config.slow_ramp_m,
            ks.P_MAX_TURN: config.max_turn_deg_s,
            ks.P_SLIDE_SPEED: config.lens_slide_speed_mm_s,
            ks.P_RETINA_RADIUS: eye.retina_radius,
        }
        for i, value in params.items():
            self._params[i] = value
        self._mods = np.zeros(8, dtype=np.int64)
        self._memo: (
            tuple[tuple[bytes, bytes], tuple[np.ndarray, np.ndarray, tuple[str, ...]]] | None
        ) = None
        self.max_speed_mm_s = config.max_speed_mm_s
        self._p: np.ndarray | None = None
        self._d: np.ndarray | None = None

    def reset(self, p_eye: npt.ArrayLike, direction: npt.ArrayLike) -> None:
        """Start the active goal at a pose (normally the current tip)."""
        self._p = check_vector("p_eye", p_eye, 3).copy()
        self._d = unit(check_vector("direction", direction, 3))

    def set_max_speed(self, max_speed_mm_s: float) -> None:
        if not math.isfinite(max_speed_mm_s) or not 0.0 < max_speed_mm_s <= 100.0:
            raise ValueError(f"max_speed_mm_s must be in (0, 100], got {max_speed_mm_s}")
        self.max_speed_mm_s = float(max_speed_mm_s)

    def cone_half_angle(self, retina_distance_m: float) -> float:
        """Allowed deviation of the tool from the retina normal (seed Fig. 14).

        Linear in the distance to the retina: ``cone_near_deg`` at the goal margin,
        widening to ``cone_far_deg`` at ``cone_far_m`` (and beyond, or when no retina is in
        front of the tool).
        """
        return ks.cone_half_angle(retina_distance_m, self._params)

    def speed_cap_mm_s(self, retina_distance_m: float) -> float:
        return ks.speed_cap(retina_distance_m, self.max_speed_mm_s, self._params)

    def retina_distance(self, p_eye: np.ndarray) -> float:
        """Distance to the retina surface in front of the tool, inf if the nearest wall is
        behind it (near the port the nearest wall is the one the tool came through)."""
        return self._retina_distance(_vec3(p_eye))

    def _retina_distance(self, p: Vec3) -> float:
        return ks.retina_distance(p, self._center, self.eye.retina_radius)

    def _lens_level(self, p: Vec3) -> float:
        return ks.lens_level(p, self._lens_center, self._lens_M)

    def constrain(
        self, p_eye: np.ndarray, direction: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, list[str]]:
        """Clamp a goal into the safe region and its direction into the cones.

        Memoised on the last request: a held or slowly fed goal costs nothing.
        """
        key = (p_eye.tobytes(), direction.tobytes())
        if self._memo is not None and self._memo[0] == key:
            p, d, mods = self._memo[1]
            return p.copy(), d.copy(), list(mods)
        p, d, n = ks.constrain(
            _vec3(p_eye), _vec3(direction), self._center, self._lens_center, self._lens_M,
            self._table, self._bend_step, self._params, self._mods, 0,
        )  # fmt: skip
        mods = [ks.MODS[i] for i in self._mods[:n].tolist()]
        result = np.array(p), np.array(d), mods
        self._memo = (key, (result[0].copy(), result[1].copy(), tuple(mods)))
        return result

    def shaft_axis(self, p_eye: np.ndarray, direction: np.ndarray) -> np.ndarray:
        """Shaft direction (port → "1_2") that puts a tip pointing ``direction`` at ``p_eye``.

        A fixed point: the snake's bend is the angle between shaft and tip, and its tip
        offset (a planar bend, tabulated from the seed's snake chain) moves the shaft.
        """
        return np.array(ks.shaft_axis(_vec3(p_eye), _vec3(direction), self._table, self._bend_step))

    def shape(
        self, requested_p_eye: npt.ArrayLike, requested_dir: npt.ArrayLike, dt: float
    ) -> ShapedGoal:
        """One tick: constrain the request, then move the active goal toward it."""
        try:
            p_req = check_vector("requested_p_eye", requested_p_eye, 3)
            d_req = check_vector("requested_dir", requested_dir, 3)
        except ValueError as e:
            raise InvalidGoal(str(e)) from None
        dd = float(d_req @ d_req)
        if dd < 1e-18:
            raise InvalidGoal("requested_dir must be non-zero")
        if self._p is None or self._d is None:
            raise RuntimeError("GoalShaper.reset() must be called before shape()")
        d_unit = d_req / math.sqrt(dd)
        target_p, target_d, mods = self.constrain(p_req, d_unit)
        buf = self._mods
        p_new, d_new, cap, n = ks.step(
            _vec3(self._p), _vec3(self._d), _vec3(target_p), _vec3(target_d), self._center,
            self._lens_center, self._lens_M, self.max_speed_mm_s, dt, self._params, buf, 0,
        )  # fmt: skip
        mods.extend(ks.MODS[i] for i in buf[:n].tolist())
        self._p = np.array(p_new)
        self._d = np.array(d_new)
        return ShapedGoal(
            p_eye=self._p.copy(),
            dir=self._d.copy(),
            target_p_eye=target_p,
            target_dir=target_d,
            requested_p_eye=p_req,
            requested_dir=d_unit,
            modifications=tuple(mods),
            speed_cap_mm_s=cap,
            retina_distance_m=self._retina_distance(p_new),
        )
