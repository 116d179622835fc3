"""Goal shaping: the seed's getConstrainedGoal (clamp, direction cone) and getNewGoalOmni
(a P step toward the requested goal, capped at a maximum speed, slower near the retina)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from server.ik.ik_config import GoalShapingConfig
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
"""Per-tick geometry runs on float triples: numpy's per-call overhead dominates on 3-vectors."""


def _dot(a: Vec3, b: Vec3) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _norm(a: Vec3) -> float:
    return math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


def _unit(a: Vec3) -> Vec3:
    n = _norm(a)
    return (a[0] / n, a[1] / n, a[2] / n)


def _cross(a: Vec3, b: Vec3) -> Vec3:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _vec3(v: np.ndarray) -> Vec3:
    x, y, z = v.tolist()
    return (x, y, z)


def unit(v: np.ndarray) -> np.ndarray:
    return v / math.sqrt(float(v @ v))


def project_to_cone(d: Vec3, axis: Vec3, half_angle: float) -> tuple[Vec3, bool]:
    """Nearest unit vector to ``d`` within ``half_angle`` of ``axis``; and whether it moved."""
    c = _dot(d, axis)
    c = 1.0 if c > 1.0 else -1.0 if c < -1.0 else c
    if math.acos(c) <= half_angle + 1e-12:
        return d, False
    w = (d[0] - c * axis[0], d[1] - c * axis[1], d[2] - c * axis[2])
    n = _norm(w)
    if n < 1e-12:  # Anti-parallel: any perpendicular is as near.
        w = _cross(axis, (1.0, 0.0, 0.0))
        if _norm(w) < 1e-6:
            w = _cross(axis, (0.0, 1.0, 0.0))
        n = _norm(w)
    ca, sa = math.cos(half_angle), math.sin(half_angle)
    return (
        ca * axis[0] + sa * (w[0] / n),
        ca * axis[1] + sa * (w[1] / n),
        ca * axis[2] + sa * (w[2] / n),
    ), True


def angle_between(a: Vec3, b: Vec3) -> float:
    c = _dot(a, b)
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
        self._bend_step = float(self._bend_angles[1] - self._bend_angles[0])
        self._bend_table: list[tuple[float, float]] = [
            (axial, lateral) for axial, lateral in self._bend_offsets.tolist()
        ]
        self._center = _vec3(eye.center_eye)
        self._lens_center = _vec3(eye.lens_center_world - eye.port_world)
        # Lens keep-out grown by the goal margin: level = |(p - c_L) @ M| (EyeGeometry).
        self._lens_M: list[list[float]] = eye.lens_metric(
            eye.config.lens_margin_m + config.goal_margin_m
        ).tolist()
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
        return self._retina_distance(_vec3(p_eye))

    def _retina_distance(self, p: Vec3) -> float:
        c = self._center
        rel = (p[0] - c[0], p[1] - c[1], p[2] - c[2])
        if _dot(rel, p) <= 0.0:
            return math.inf
        return self.eye.retina_radius - _norm(rel)

    def _lens_level(self, p: Vec3) -> float:
        c, M = self._lens_center, self._lens_M
        q0, q1, q2 = p[0] - c[0], p[1] - c[1], p[2] - c[2]
        u0 = q0 * M[0][0] + q1 * M[1][0] + q2 * M[2][0]
        u1 = q0 * M[0][1] + q1 * M[1][1] + q2 * M[2][1]
        u2 = q0 * M[0][2] + q1 * M[1][2] + q2 * M[2][2]
        return math.sqrt(u0 * u0 + u1 * u1 + u2 * u2)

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
        p, d, mods = self._constrain(_vec3(p_eye), _vec3(direction))
        result = np.array(p), np.array(d), mods
        self._memo = (key, (result[0].copy(), result[1].copy(), tuple(mods)))
        return result

    def _constrain(self, p: Vec3, direction: Vec3) -> tuple[Vec3, Vec3, list[str]]:
        c = self.config
        mods: list[str] = []
        center = self._center
        lens_c = self._lens_center
        r_max = self.eye.retina_radius - c.goal_margin_m
        for _ in range(3):  # The sphere and the lens alternate until both hold.
            rel = (p[0] - center[0], p[1] - center[1], p[2] - center[2])
            r = _norm(rel)
            if r > r_max:
                k = r_max / r
                p = (center[0] + rel[0] * k, center[1] + rel[1] * k, center[2] + rel[2] * k)
                if "retina_margin" not in mods:
                    mods.append("retina_margin")
            level = self._lens_level(p)
            if level < 1.0:
                k = max(level, 1e-9)
                p = (
                    lens_c[0] + (p[0] - lens_c[0]) / k * (1.0 + 1e-9),
                    lens_c[1] + (p[1] - lens_c[1]) / k * (1.0 + 1e-9),
                    lens_c[2] + (p[2] - lens_c[2]) / k * (1.0 + 1e-9),
                )
                if "lens" not in mods:
                    mods.append("lens")
            else:
                break
        d = _unit(direction)
        rel = (p[0] - center[0], p[1] - center[1], p[2] - center[2])
        outward = _unit(rel) if _norm(rel) > 1e-9 else (-d[0], -d[1], -d[2])
        # The cone applies where the retina is in front of the tool (seed Fig. 14).
        dist = self._retina_distance(p)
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
        """
        return np.array(self._shaft_axis(_vec3(p_eye), _vec3(direction)))

    def _shaft_axis(self, p: Vec3, d: Vec3) -> Vec3:
        px, py, pz = p
        dx, dy, dz = d
        n = math.sqrt(px * px + py * py + pz * pz)
        ux, uy, uz = (px / n, py / n, pz / n) if n > 1e-9 else (dx, dy, dz)
        step = self._bend_step
        table = self._bend_table
        last = len(table) - 2
        for _ in range(3):
            c = max(-1.0, min(1.0, ux * dx + uy * dy + uz * dz))
            theta = math.acos(c)
            i = min(int(theta / step), last)
            f = theta / step - i
            (axial0, lateral0), (axial1, lateral1) = table[i], table[i + 1]
            axial = axial0 * (1 - f) + axial1 * f
            lateral = abs(lateral0 * (1 - f) + lateral1 * f)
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
                return (px / n, py / n, pz / n) if n > 1e-9 else (dx, dy, dz)
            tn = math.sqrt(tx * tx + ty * ty + tz * tz)
            ux, uy, uz = tx / tn, ty / tn, tz / tn
        return (ux, uy, uz)

    def _reach(self, p: Vec3, direction: Vec3, half: float) -> tuple[Vec3, Vec3, bool]:
        """Nearest direction the ±45° snake reaches at ``p`` (shaft through the port)."""
        u = self._shaft_axis(p, direction)
        if angle_between(u, direction) <= half + 1e-9:
            return u, direction, False
        # Bend to the limit, re-solving the shaft for that bend, a few times.
        d = direction
        for _ in range(3):
            d, _ = project_to_cone(direction, u, half)
            u = self._shaft_axis(p, d)
        d, _ = project_to_cone(direction, u, half * 0.98)
        return u, d, True

    def _lens_normal(self, p: Vec3) -> Vec3:
        """Outward unit normal of the lens level set at ``p``: ∇|(p - c)M| ∝ M Mᵀ (p - c)."""
        c, M = self._lens_center, self._lens_M
        q0, q1, q2 = p[0] - c[0], p[1] - c[1], p[2] - c[2]
        u = [q0 * M[0][j] + q1 * M[1][j] + q2 * M[2][j] for j in range(3)]
        g = (
            M[0][0] * u[0] + M[0][1] * u[1] + M[0][2] * u[2],
            M[1][0] * u[0] + M[1][1] * u[1] + M[1][2] * u[2],
            M[2][0] * u[0] + M[2][1] * u[1] + M[2][2] * u[2],
        )
        n = _norm(g)
        return (g[0] / n, g[1] / n, g[2] / n) if n > 0.0 else (0.0, 0.0, 1.0)

    def _safe_step(self, p: Vec3, m: Vec3, mods: list[str], max_slide: float) -> Vec3:
        """``p + m``, or the step slid along the boundary it would cross, so that the active
        goal never enters the lens keep-out (grown by the goal margin) nor leaves the retina
        margin, at any tick and at any rate: the target is outside the keep-out, but the
        straight step toward it can cut through the (non-convex) keep-out.

        An active goal already inside (reset at a tip in the margin) may not go deeper:
        the bounds are the start's own level and radius where those are worse. Sliding
        removes the step's inward normal part, then a radial pull puts the curvature's
        residue back on the boundary; a step that still fails is not taken (a corner).
        A slide is at most ``max_slide`` long (``lens_slide_speed_mm_s``).
        """
        center = self._center
        r_max = self.eye.retina_radius - self.config.goal_margin_m
        level_min = min(1.0, self._lens_level(p))
        r_bound = max(r_max, _norm((p[0] - center[0], p[1] - center[1], p[2] - center[2])))

        def ok(q: Vec3) -> bool:
            rel = (q[0] - center[0], q[1] - center[1], q[2] - center[2])
            return self._lens_level(q) >= level_min and _norm(rel) <= r_bound * (1 + 1e-12)

        q = (p[0] + m[0], p[1] + m[1], p[2] + m[2])
        if ok(q):
            return q
        for _ in range(2):  # The lens, then the sphere (or the other way), each slid along.
            if self._lens_level(q) < level_min:
                n = self._lens_normal(p)
                inward = min(0.0, _dot(m, n))
                m = (m[0] - inward * n[0], m[1] - inward * n[1], m[2] - inward * n[2])
                k = _norm(m)
                if k > max_slide:
                    m = (m[0] * max_slide / k, m[1] * max_slide / k, m[2] * max_slide / k)
                q = (p[0] + m[0], p[1] + m[1], p[2] + m[2])
                level = self._lens_level(q)
                if 0.0 < level < level_min:
                    c = self._lens_center
                    k = level_min / level * (1.0 + 1e-12)
                    q = (
                        c[0] + (q[0] - c[0]) * k,
                        c[1] + (q[1] - c[1]) * k,
                        c[2] + (q[2] - c[2]) * k,
                    )
                if "lens_path" not in mods:
                    mods.append("lens_path")
            rel = (q[0] - center[0], q[1] - center[1], q[2] - center[2])
            r = _norm(rel)
            if r > r_bound:
                k = r_bound / r
                q = (center[0] + rel[0] * k, center[1] + rel[1] * k, center[2] + rel[2] * k)
                m = (q[0] - p[0], q[1] - p[1], q[2] - p[2])
            if ok(q):
                return q
        return p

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
        p0, p1, p2 = _vec3(self._p)
        cap = self.speed_cap_mm_s(self._retina_distance((p0, p1, p2)))
        gain = min(1.0, self.config.gain_per_s * dt)
        t0, t1, t2 = _vec3(target_p)
        m0, m1, m2 = (t0 - p0) * gain, (t1 - p1) * gain, (t2 - p2) * gain
        n = math.sqrt(m0 * m0 + m1 * m1 + m2 * m2)
        if n > cap * 1e-3 * dt:
            k = cap * 1e-3 * dt / n
            m0, m1, m2 = m0 * k, m1 * k, m2 * k
            mods.append("rate_limited")
            if cap < self.max_speed_mm_s - 1e-9:
                mods.append("slow_zone")
        slide = min(cap, self.config.lens_slide_speed_mm_s) * 1e-3 * dt
        p_new = self._safe_step((p0, p1, p2), (m0, m1, m2), mods, slide)
        self._p = np.array(p_new)
        d_old, d_target = _vec3(self._d), _vec3(target_d)
        angle = angle_between(d_old, d_target)
        if angle > 1e-12:
            turn = min(
                angle * gain,
                math.radians(self.config.max_turn_deg_s) * dt,
            )
            self._d = np.array(_slerp(d_old, d_target, turn / angle))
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


def _slerp(a: Vec3, b: Vec3, t: float) -> Vec3:
    omega = angle_between(a, b)
    if omega < 1e-9:
        return b
    if abs(math.pi - omega) < 1e-6:
        w = _cross(a, (1.0, 0.0, 0.0))
        if _norm(w) < 1e-6:
            w = _cross(a, (0.0, 1.0, 0.0))
        w = _unit(w)
        ca, sa = math.cos(omega * t), math.sin(omega * t)
        return _unit((ca * a[0] + sa * w[0], ca * a[1] + sa * w[1], ca * a[2] + sa * w[2]))
    s = math.sin(omega)
    ka, kb = math.sin((1 - t) * omega), math.sin(t * omega)
    return _unit(
        ((ka * a[0] + kb * b[0]) / s, (ka * a[1] + kb * b[1]) / s, (ka * a[2] + kb * b[2]) / s)
    )
