"""Goal shaping: the seed's getConstrainedGoal (clamp, direction cone) and getNewGoalOmni
(a P step toward the requested goal, capped at a maximum speed, slower near the retina)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from server.eye import EyeGeometry
from server.ik.config import GoalShapingConfig
from server.kinematics import check_vector, snake_fk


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
    """Any of: retina_margin, lens, cone, reach, rate_limited, slow_zone."""
    speed_cap_mm_s: float
    retina_distance_m: float

    @property
    def fixture_offset_m(self) -> np.ndarray:
        """How far clamping moved the requested position (virtual-fixture displacement)."""
        return self.target_p_eye - self.requested_p_eye


def unit(v: np.ndarray) -> np.ndarray:
    return v / float(np.linalg.norm(v))


def project_to_cone(d: np.ndarray, axis: np.ndarray, half_angle: float) -> tuple[np.ndarray, bool]:
    """Nearest unit vector to ``d`` within ``half_angle`` of ``axis``; and whether it moved."""
    c = float(np.clip(d @ axis, -1.0, 1.0))
    if math.acos(c) <= half_angle + 1e-12:
        return d, False
    w = d - c * axis
    n = float(np.linalg.norm(w))
    if n < 1e-12:  # Anti-parallel: any perpendicular is as near.
        w = np.cross(axis, [1.0, 0.0, 0.0])
        if np.linalg.norm(w) < 1e-6:
            w = np.cross(axis, [0.0, 1.0, 0.0])
        n = float(np.linalg.norm(w))
    return math.cos(half_angle) * axis + math.sin(half_angle) * (w / n), True


def angle_between(a: np.ndarray, b: np.ndarray) -> float:
    c = float(a @ b)
    # np.clip on a float, without its overhead (a NaN stays NaN).
    return math.acos(1.0 if c > 1.0 else -1.0 if c < -1.0 else c)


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
        self._center = eye.center_eye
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
        if not math.isfinite(retina_distance_m):
            return math.radians(self.config.cone_far_deg)
        c = self.config
        s = (retina_distance_m - c.goal_margin_m) / max(c.cone_far_m - c.goal_margin_m, 1e-9)
        s = 1.0 if s > 1.0 else 0.0 if s < 0.0 else s
        return math.radians(c.cone_near_deg + (c.cone_far_deg - c.cone_near_deg) * s)

    def speed_cap_mm_s(self, retina_distance_m: float) -> float:
        c = self.config
        near = min(c.near_speed_mm_s, self.max_speed_mm_s)
        s = (retina_distance_m - c.slow_zone_m) / max(c.slow_ramp_m, 1e-9)
        return near + (self.max_speed_mm_s - near) * min(1.0, max(0.0, s))

    def retina_distance(self, p_eye: np.ndarray) -> float:
        """Distance to the retina surface in front of the tool, inf if the nearest wall is
        behind it (near the port the nearest wall is the one the tool came through)."""
        rel = p_eye - self._center
        if float(rel @ p_eye) <= 0.0:
            return math.inf
        return self.eye.retina_radius - math.sqrt(float(rel @ rel))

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
        result = self._constrain(p_eye, direction)
        self._memo = (key, (result[0].copy(), result[1].copy(), tuple(result[2])))
        return result

    def _constrain(
        self, p_eye: np.ndarray, direction: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, list[str]]:
        c = self.config
        eye = self.eye
        mods: list[str] = []
        p = p_eye.copy()
        center = eye.center_eye
        r_max = eye.retina_radius - c.goal_margin_m
        for _ in range(3):  # The sphere and the lens alternate until both hold.
            rel = p - center
            r = float(np.linalg.norm(rel))
            if r > r_max:
                p = center + rel * (r_max / r)
                if "retina_margin" not in mods:
                    mods.append("retina_margin")
            p_world = eye.eye_to_world(p)
            level = eye.lens_level(p_world, eye.config.lens_margin_m + c.goal_margin_m)
            if level < 1.0:
                lens_c = eye.lens_center_world - eye.port_world
                p = lens_c + (p - lens_c) / max(level, 1e-9) * (1.0 + 1e-9)
                if "lens" not in mods:
                    mods.append("lens")
            else:
                break
        d = unit(direction)
        outward = unit(p - center) if np.linalg.norm(p - center) > 1e-9 else -d
        # The cone applies where the retina is in front of the tool (seed Fig. 14).
        dist = self.retina_distance(p)
        facing = math.isfinite(dist)
        d1 = d
        if facing:
            d1, moved = project_to_cone(d, outward, self.cone_half_angle(dist))
            if moved:
                mods.append("cone")
        half = math.radians(c.reach_cone_deg)
        reach_axis, d2, moved = self._reach(p, d1, half)
        if moved:
            mods.append("reach")
            if facing and angle_between(d2, outward) > self.cone_half_angle(dist) + 1e-9:
                d2, _ = project_to_cone(outward, reach_axis, half)
        return p, d2, mods

    def shaft_axis(self, p_eye: np.ndarray, direction: np.ndarray) -> np.ndarray:
        """Shaft direction (port → "1_2") that puts a tip pointing ``direction`` at ``p_eye``.

        A fixed point: the snake's bend is the angle between shaft and tip, and its tip
        offset (a planar bend, tabulated from the seed's snake chain) moves the shaft.
        Scalar float maths: this runs every tick and numpy is slow on 3-vectors.
        """
        px, py, pz = (float(v) for v in p_eye)
        dx, dy, dz = (float(v) for v in direction)
        n = math.sqrt(px * px + py * py + pz * pz)
        ux, uy, uz = (px / n, py / n, pz / n) if n > 1e-9 else (dx, dy, dz)
        step = self._bend_angles[1] - self._bend_angles[0]
        table = self._bend_offsets
        for _ in range(3):
            c = max(-1.0, min(1.0, ux * dx + uy * dy + uz * dz))
            theta = math.acos(c)
            i = min(int(theta / step), len(table) - 2)
            f = theta / step - i
            axial = table[i, 0] * (1 - f) + table[i + 1, 0] * f
            lateral = abs(table[i, 1] * (1 - f) + table[i + 1, 1] * f)
            sx, sy, sz = dx - c * ux, dy - c * uy, dz - c * uz
            sn = math.sqrt(sx * sx + sy * sy + sz * sz)
            k = lateral / sn if sn > 1e-12 else 0.0
            # Tool points along -z: axial < 0 moves the tip along u; lateral bends toward d.
            tx, ty, tz = (
                px + axial * ux - k * sx,
                py + axial * uy - k * sy,
                pz + axial * uz - k * sz,
            )
            if tx * ux + ty * uy + tz * uz <= 0.0:
                # The snake base would be outside the port: the tool is straight through it.
                return np.array([px / n, py / n, pz / n]) if n > 1e-9 else np.array([dx, dy, dz])
            tn = math.sqrt(tx * tx + ty * ty + tz * tz)
            ux, uy, uz = tx / tn, ty / tn, tz / tn
        return np.array([ux, uy, uz])

    def _reach(
        self, p_eye: np.ndarray, direction: np.ndarray, half: float
    ) -> tuple[np.ndarray, np.ndarray, bool]:
        """Nearest direction the ±45° snake reaches at ``p_eye`` (shaft through the port)."""
        u = self.shaft_axis(p_eye, direction)
        if angle_between(u, direction) <= half + 1e-9:
            return u, direction, False
        # Bend to the limit, re-solving the shaft for that bend, a few times.
        d = direction
        for _ in range(3):
            d, _ = project_to_cone(direction, u, half)
            u = self.shaft_axis(p_eye, d)
        d, _ = project_to_cone(direction, u, half * 0.98)
        return u, d, True

    def shape(
        self, requested_p_eye: npt.ArrayLike, requested_dir: npt.ArrayLike, dt: float
    ) -> ShapedGoal:
        """One tick: constrain the request, then move the active goal toward it."""
        try:
            p_req = check_vector("requested_p_eye", requested_p_eye, 3)
            d_req = check_vector("requested_dir", requested_dir, 3)
        except ValueError as e:
            raise InvalidGoal(str(e)) from None
        if float(d_req @ d_req) < 1e-18:
            raise InvalidGoal("requested_dir must be non-zero")
        if self._p is None or self._d is None:
            raise RuntimeError("GoalShaper.reset() must be called before shape()")
        target_p, target_d, mods = self.constrain(p_req, unit(d_req))
        cap = self.speed_cap_mm_s(self.retina_distance(self._p))
        step = target_p - self._p
        move = step * min(1.0, self.config.gain_per_s * dt)
        n = math.sqrt(float(move @ move))
        if n > cap * 1e-3 * dt:
            move *= cap * 1e-3 * dt / n
            mods.append("rate_limited")
            if cap < self.max_speed_mm_s - 1e-9:
                mods.append("slow_zone")
        self._p = self._p + move
        angle = angle_between(self._d, target_d)
        if angle > 1e-12:
            turn = min(
                angle * min(1.0, self.config.gain_per_s * dt),
                math.radians(self.config.max_turn_deg_s) * dt,
            )
            self._d = _slerp(self._d, target_d, turn / angle)
        return ShapedGoal(
            p_eye=self._p.copy(),
            dir=self._d.copy(),
            target_p_eye=target_p,
            target_dir=target_d,
            requested_p_eye=p_req,
            requested_dir=unit(d_req),
            modifications=tuple(mods),
            speed_cap_mm_s=cap,
            retina_distance_m=self.retina_distance(self._p),
        )


def _slerp(a: np.ndarray, b: np.ndarray, t: float) -> np.ndarray:
    omega = angle_between(a, b)
    if omega < 1e-9:
        return b.copy()
    if abs(math.pi - omega) < 1e-6:
        w = np.cross(a, [1.0, 0.0, 0.0])
        if np.linalg.norm(w) < 1e-6:
            w = np.cross(a, [0.0, 1.0, 0.0])
        w = unit(w)
        return unit(math.cos(omega * t) * a + math.sin(omega * t) * w)
    s = math.sin(omega)
    return unit((math.sin((1 - t) * omega) * a + math.sin(t * omega) * b) / s)
