"""Headless path-following runs: the seed's "Evaluation of Inverse Kinematics Control".

A run approaches the path's *shaped* first point (the point after goal shaping: clamped
into the eye, out of the lens keep-out, above the retina margin), then traverses the path
at the given speed until the tip has settled at the last point's shaped goal, the run
stalls (no progress for ``stall_s``: it says at which point and why) or the timeout of the
time model passes. Every point is then classified: *reached* (the tip came within the
tolerance of its shaped goal), *unreachable* (it was the goal but the tip never came
within the tolerance) or *not run* (the run stopped before it); points whose shaped goal
differs from the requested one are *clamped*, with the reason and the distance.
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass, field

import numpy as np

from server.config import ServerConfig
from server.control.paths import PathPoint
from server.ik import GoalShaper
from server.loop import ControlLoop, TickRecord, tune_gc
from server.model.eye import EyeGeometry
from server.model.kinematics import snake_fk
from server.safety import SafetyState

APPROACH_SPEED_MM_S = 5.0
SETTLE_TOL_M = 2e-6
"""The approach ends with the tip this close to the shaped first point, settled."""
TOLERANCE_MM = 0.05
"""The seed's tracking tolerance (its IK iterated to 0.05 mm)."""
DIR_TOLERANCE_DEG = 1.5
"""The seed's direction tolerance (~1.5°)."""
STALL_S = 2.0
"""No progress (no point popped, the tip moved less than STALL_MOVE_M) for this long ends a
run early."""
STALL_MOVE_M = 1e-6
SETTLED_M = 1e-6
"""Settled: the tip moved less than this over the last 10 ticks."""
CHUNK = 10
CLAMP_EPS_M = 1e-9
CLAMP_EPS_RAD = 1e-6


class EvalError(RuntimeError):
    """Bad input or a run that cannot start (e.g. the path start cannot be reached)."""


@dataclass(frozen=True)
class PointShaping:
    """What goal shaping does to one path point (the same pure function the loop runs)."""

    raw_p: np.ndarray
    raw_dir: np.ndarray
    p: np.ndarray
    dir: np.ndarray
    modifications: tuple[str, ...]

    @property
    def distance_m(self) -> float:
        return float(np.linalg.norm(self.p - self.raw_p))

    @property
    def angle_deg(self) -> float:
        return math.degrees(math.acos(float(np.clip(self.dir @ self.raw_dir, -1.0, 1.0))))

    @property
    def clamped(self) -> bool:
        return self.distance_m > CLAMP_EPS_M or math.radians(self.angle_deg) > CLAMP_EPS_RAD


def shape_points(
    eye: EyeGeometry, config: ServerConfig, path: list[PathPoint]
) -> list[PointShaping]:
    shaper = GoalShaper(eye, config.ik.shaping)
    out = []
    for pt in path:
        p, d, mods = shaper.constrain(np.asarray(pt.p_eye, float), pt.dir / np.linalg.norm(pt.dir))
        out.append(PointShaping(pt.p_eye, pt.dir, p, d, tuple(mods)))
    return out


@dataclass(frozen=True)
class TimeModel:
    """How long the traversal should take: per segment between shaped goals, the P step of
    goal shaping toward a point ``gain`` per second, capped at the lowest of the maximum
    speed, the slow zone's cap along the segment and what the joint speeds allow (across the
    shaft: roll/pitch about the RCM times the RCM-to-tip distance plus the snake's bend rate
    times its length; along it: the stages), at least two ticks per point (pop, then step),
    the direction's turn rate; plus a settle tail. The timeout is 3 × this + 5 s."""

    nominal_s: float
    min_speed_mm_s: float
    joint_speed_mm_s: float
    slow_zone_s: float


def time_model(
    eye: EyeGeometry, config: ServerConfig, shaped: list[PointShaping], max_speed_mm_s: float
) -> TimeModel:
    sc = config.ik.shaping
    dt = 1.0 / config.loop.rate_hz
    shaper = GoalShaper(eye, sc)
    shaper.set_max_speed(max_speed_mm_s)
    vmax = np.array(config.robot.max_velocity())
    w_rot = float(min(vmax[3], vmax[4]))  # roll, pitch (rad/s)
    w_snake = float(min(vmax[5], vmax[6]))
    l_snake = abs(float(snake_fk(0.01, 0.0)[0, 3])) / 0.01  # tip travel per radian of bend
    v_stage = float(min(vmax[:3]))  # m/s
    g = sc.gain_per_s
    total = 0.05  # The tip's tail after the last step (settling).
    slow_total = 0.0
    v_min = math.inf
    v_joint_min = math.inf
    for a, b in itertools.pairwise(shaped):
        seg = b.p - a.p
        length = float(np.linalg.norm(seg))
        # The slow zone's cap along the segment (the cap follows the active goal's distance
        # to the retina): the saturated part at the harmonic mean, the tail at the end's.
        n_sub = max(1, math.ceil(length / 5e-5))
        caps = np.array(
            [
                shaper.speed_cap_mm_s(shaper.retina_distance(a.p + (b.p - a.p) * k / n_sub))
                for k in range(n_sub + 1)
            ]
        )
        cap = float(len(caps) / np.sum(1.0 / caps))
        v = cap * 1e-3
        if length > 0:
            mid = 0.5 * (a.p + b.p)
            lever = max(float(np.linalg.norm(mid)), 1e-3)
            axis = mid / lever
            u = seg / length
            ax = abs(float(u @ axis))
            lat = math.sqrt(max(0.0, 1.0 - ax * ax))
            vj = 1.0 / math.hypot(lat / (w_rot * lever + w_snake * l_snake), ax / v_stage)
            v_joint_min = min(v_joint_min, vj)
            v = min(v, vj)
        v_min = min(v_min, v)
        v_end = min(v, float(caps[-1]) * 1e-3)
        d_sat = v_end / g
        d0 = min(length, d_sat)
        t = max(0.0, length - d_sat) / v if v > 0 else 0.0
        if d0 > v_end * dt:
            t += math.ceil(math.log(v_end * dt / d0) / math.log(1.0 - g * dt)) * dt
        t = max(t + dt, 2 * dt)
        turn = math.acos(float(np.clip(a.dir @ b.dir, -1.0, 1.0)))
        t = max(t, turn / math.radians(sc.max_turn_deg_s))
        total += t
        if float(caps.min()) < max_speed_mm_s - 1e-9:
            slow_total += t
    return TimeModel(
        nominal_s=total,
        min_speed_mm_s=v_min * 1e3 if math.isfinite(v_min) else max_speed_mm_s,
        joint_speed_mm_s=v_joint_min * 1e3 if math.isfinite(v_joint_min) else math.inf,
        slow_zone_s=slow_total,
    )


@dataclass(frozen=True)
class PathRun:
    """One traversal: the records of every tick from the start of the path to its end."""

    path_name: str
    path: list[PathPoint]
    max_speed_mm_s: float
    records: list[TickRecord]
    traverse_s: float
    completed: bool
    wall_s: float
    dt: float
    config: ServerConfig
    eye: EyeGeometry
    shaped: list[PointShaping]
    model: TimeModel
    timeout_s: float
    tolerance_mm: float
    dir_tolerance_deg: float
    stop: dict | None = None
    """Why the run ended before the path's end: index, reason, t (None when it completed)."""
    approach: dict = field(default_factory=dict)


def _settle_at(
    loop: ControlLoop, target: np.ndarray, tol_m: float, stall_s: float
) -> tuple[bool, str]:
    """Step until the tip is within ``tol_m`` of ``target`` and settled, or stalls."""
    last_tip = loop.snapshot.tip_p_eye
    t_progress = loop.t
    while True:
        loop.step(CHUNK)
        tip = loop.eye.world_to_eye(loop.sim.tip()[0])
        moved = float(np.linalg.norm(tip - last_tip))
        if np.linalg.norm(tip - target) < tol_m and moved < SETTLED_M:
            return True, ""
        if moved > STALL_MOVE_M * CHUNK / 10:
            t_progress = loop.t
        last_tip = tip
        if loop.t - t_progress > stall_s:
            return False, why_stuck(loop)


def why_stuck(loop: ControlLoop) -> str:
    """Why the tip is not moving toward its goal, from the loop's current state."""
    reasons = []
    st = loop.arm.safety.status
    if loop.arm.safety.state >= SafetyState.HALT:
        names = [a.name for a in (*st.alarms, *st.latched)]
        reasons.append(f"safety {loop.arm.safety.state.name} ({', '.join(names) or 'latched'})")
    guard = loop.snapshot.ik_guard
    if guard:
        reasons.append(f"IK guard: {guard}")
    q = loop.sim.q()
    lo, hi = np.array(loop.config.robot.lower()), np.array(loop.config.robot.upper())
    at = [f"q{i + 1}" for i in range(7) if q[i] < lo[i] + 1e-4 or q[i] > hi[i] - 1e-4]
    if at:
        reasons.append(f"joints at their range ends: {', '.join(at)}")
    last = loop.records[-1] if loop.records else None
    if last is not None and last.min_snake_depth_m < loop.config.ik.eye_margin_m + 2e-5:
        reasons.append(
            f"a snake point at the eye margin ({last.min_snake_depth_m * 1e3:.3f} mm deep)"
        )
    tip = loop.eye.world_to_eye(loop.sim.tip()[0])
    goal = loop.snapshot.goal_p_eye
    gap = float(np.linalg.norm(tip - goal)) * 1e3
    reasons.append(f"tip {gap:.4f} mm from the active goal")
    if len(reasons) == 1:
        reasons.insert(0, "the IK's constraints hold the tip (no guard, no safety stop)")
    return "; ".join(reasons)


def run_path(
    config: ServerConfig,
    path_name: str,
    max_speed_mm_s: float,
    *,
    points: list[PathPoint],
    timeout_s: float | None = None,
    stall_s: float = STALL_S,
    tolerance_mm: float = TOLERANCE_MM,
    dir_tolerance_deg: float = DIR_TOLERANCE_DEG,
    progress: bool = False,
) -> PathRun:
    """Approach the shaped path start at 5 mm/s, then traverse at ``max_speed_mm_s``."""
    loop = ControlLoop(config)
    tune_gc(config.loop.gc_threshold0)
    path = points
    tol_m = tolerance_mm * 1e-3
    shaped = shape_points(loop.eye, config, path)
    first = shaped[0]
    approach = {
        "requested_mm": as_mm(first.raw_p),
        "shaped_mm": as_mm(first.p),
        "clamped": first.clamped,
        "modifications": list(first.modifications),
        "distance_mm": round(first.distance_m * 1e3, 9),
    }
    loop.arm.shaper.set_max_speed(APPROACH_SPEED_MM_S)
    reply = loop.commands.set_goal(first.raw_p * 1e3, first.raw_dir)
    loop.step(1)
    if not reply.result(0).get("ok"):
        raise EvalError(f"cannot set the approach goal: {reply.result(0)}")
    ok, why = _settle_at(loop, first.p, SETTLE_TOL_M, stall_s)
    if not ok:
        tip = loop.eye.world_to_eye(loop.sim.tip()[0])
        raise EvalError(
            f"the path start {as_mm(first.raw_p)} mm (shaped: {as_mm(first.p)} mm"
            f"{', ' + '+'.join(first.modifications) if first.modifications else ''}) cannot be "
            f"reached: the tip stopped at {as_mm(tip)} mm, "
            f"{np.linalg.norm(tip - first.p) * 1e3:.4f} mm from it ({why})"
        )
    loop.step(200)
    loop.arm.shaper.set_max_speed(max_speed_mm_s)
    model = time_model(loop.eye, config, shaped, max_speed_mm_s)
    timeout = timeout_s if timeout_s is not None else 3.0 * model.nominal_s + 5.0
    loop.records = []
    ticket = loop.commands.start_trajectory(points=[_point_json(p) for p in path])
    t0 = loop.t
    wall0 = time.perf_counter()
    bar = _progress(progress, model.nominal_s)
    completed = False
    stop: dict | None = None
    max_ticks = round(timeout / loop.dt)
    last_tip = loop.snapshot.tip_p_eye
    last_index, t_progress = -1, loop.t
    traj = loop.arm.trajectory
    for done in range(0, max_ticks, CHUNK):
        loop.step(CHUNK)
        if done == 0 and not ticket.result(0).get("ok"):
            raise EvalError(f"trajectory refused: {ticket.result(0)}")
        if bar is not None:
            bar.update(min(CHUNK * loop.dt, max(bar.total - bar.n, 0.0)))
        tip = loop.eye.world_to_eye(loop.sim.tip()[0])
        moved = float(np.linalg.norm(tip - last_tip))
        last_tip = tip
        if traj.at_end(tip, tol_m) and moved < max(SETTLED_M, 0.02 * tol_m):
            completed = True
            break
        if traj.index != last_index or moved > STALL_MOVE_M:
            last_index, t_progress = traj.index, loop.t
        elif loop.t - t_progress > stall_s:
            stop = {
                "index": traj.index,
                "reason": f"stalled: no progress for {stall_s:g} s at point {traj.index} "
                f"of {len(path)} ({why_stuck(loop)})",
                "t_s": round(loop.t - t0, 4),
            }
            break
    else:
        stop = {
            "index": traj.index,
            "reason": f"timeout after {timeout:.3f} s at point {traj.index} of {len(path)} "
            f"(time model {model.nominal_s:.3f} s; {why_stuck(loop)})",
            "t_s": round(loop.t - t0, 4),
        }
    if bar is not None:
        bar.close()
    wall = time.perf_counter() - wall0
    records = loop.records
    loop.records = None
    # The loop's own parsed points: bit for bit what it shaped.
    shaped = shape_points(loop.eye, config, traj.points) if traj.points else shaped
    return PathRun(
        path_name=path_name,
        path=path,
        max_speed_mm_s=max_speed_mm_s,
        records=records,
        traverse_s=loop.t - t0 if completed else math.nan,
        completed=completed,
        wall_s=wall,
        dt=loop.dt,
        config=config,
        eye=loop.eye,
        shaped=shaped,
        model=model,
        timeout_s=timeout,
        tolerance_mm=tolerance_mm,
        dir_tolerance_deg=dir_tolerance_deg,
        stop=stop,
        approach=approach,
    )


def as_mm(p: np.ndarray) -> list[float]:
    return [round(float(v) * 1e3, 6) for v in p]


def _point_json(p: PathPoint) -> dict[str, list[float]]:
    return {"p_eye_mm": (p.p_eye * 1e3).tolist(), "dir": p.dir.tolist()}


def _progress(enabled: bool, total_s: float):
    if not enabled or total_s < 3.0:
        return None
    from tqdm import tqdm

    return tqdm(
        total=round(total_s, 1), unit="sim s", leave=False, desc="simulating", mininterval=1.0
    )
