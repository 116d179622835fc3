"""Headless path-following runs: the seed's "Evaluation of Inverse Kinematics Control"."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from server.config import ServerConfig
from server.loop import ControlLoop, TickRecord, tune_gc
from server.trajectories import PathPoint, make_path, path_length_m

APPROACH_TIMEOUT_S = 30.0
APPROACH_SPEED_MM_S = 5.0
SETTLE_TOL_M = 2e-6


class EvalError(RuntimeError):
    """A run that could not be completed (e.g. the path start is unreachable)."""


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


def _approach(loop: ControlLoop, point: PathPoint) -> None:
    """Bring the tip to the path's first point (not part of the evaluation)."""
    reply = loop.commands.set_goal(point.p_eye * 1e3, point.dir)
    loop.step(1)
    if not reply.result(0).get("ok"):
        raise EvalError(f"cannot set the approach goal: {reply.result(0)}")
    limit = int(APPROACH_TIMEOUT_S / loop.dt)
    for _ in range(0, limit, 50):
        loop.step(50)
        snap = loop.snapshot
        if np.linalg.norm(snap.tip_p_eye - point.p_eye) < SETTLE_TOL_M:
            loop.step(200)
            return
    raise EvalError(
        f"the path start {np.round(point.p_eye * 1e3, 3)} mm was not reached in "
        f"{APPROACH_TIMEOUT_S} s (tip at {np.round(loop.snapshot.tip_p_eye * 1e3, 3)} mm)"
    )


def run_path(
    config: ServerConfig,
    path_name: str,
    max_speed_mm_s: float,
    *,
    timeout_s: float | None = None,
    progress: bool = False,
) -> PathRun:
    """Approach the path start at 5 mm/s, then traverse the path at ``max_speed_mm_s``."""
    loop = ControlLoop(config)
    tune_gc(config.loop.gc_threshold0)
    path = make_path(path_name, loop.eye)
    loop.shaper.set_max_speed(APPROACH_SPEED_MM_S)
    _approach(loop, path[0])
    loop.shaper.set_max_speed(max_speed_mm_s)
    length = path_length_m(path)
    nominal_s = length / (max_speed_mm_s * 1e-3)
    timeout_s = timeout_s if timeout_s is not None else 3.0 * nominal_s + 5.0
    loop.records = []
    ticket = loop.commands.start_trajectory(points=[_point_json(p) for p in path])
    t0 = loop.t
    wall0 = time.perf_counter()
    bar = _progress(progress, nominal_s)
    completed = False
    max_ticks = int(timeout_s / loop.dt)
    chunk = 10
    for done in range(0, max_ticks, chunk):
        loop.step(chunk)
        if done == 0 and not ticket.result(0).get("ok"):
            raise EvalError(f"trajectory refused: {ticket.result(0)}")
        if bar is not None:
            bar.update(min(chunk * loop.dt, max(bar.total - bar.n, 0.0)))
        if loop.trajectory_done():
            completed = True
            break
    if bar is not None:
        bar.close()
    wall = time.perf_counter() - wall0
    records = loop.records
    loop.records = None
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
    )


def _point_json(p: PathPoint) -> dict[str, list[float]]:
    return {"p_eye_mm": (p.p_eye * 1e3).tolist(), "dir": p.dir.tolist()}


def _progress(enabled: bool, total_s: float):
    if not enabled or total_s < 3.0:
        return None
    from tqdm import tqdm

    return tqdm(
        total=round(total_s, 1), unit="sim s", leave=False, desc="simulating", mininterval=1.0
    )


def summarize(run: PathRun) -> dict:
    """The summary.json numbers for one run."""
    R = run.records
    cfg = run.config
    tip = np.stack([r.tip_p_eye for r in R])
    goal = np.stack([r.goal_p_eye for r in R])
    pos_err = np.linalg.norm(tip - goal, axis=1)
    dots = np.clip(
        np.einsum("ij,ij->i", np.stack([r.tip_dir for r in R]), np.stack([r.goal_dir for r in R])),
        -1,
        1,
    )
    dir_err = np.degrees(np.arccos(dots))
    rcm = np.array([r.rcm_err_m for r in R])
    ik_ms = np.array([r.ik_s for r in R]) * 1e3
    tick_ms = np.array([r.tick_s for r in R]) * 1e3
    q = np.stack([r.q for r in R])
    q_cmd = np.stack([r.q_cmd for r in R])
    lo, hi = np.array(cfg.robot.lower()), np.array(cfg.robot.upper())
    vmax = np.array(cfg.robot.max_velocity())
    depth = np.array([min(r.retina_depth_m, r.min_snake_depth_m) for r in R])
    margin = cfg.ik.eye_margin_m
    dq = np.abs(np.diff(q_cmd, axis=0))
    violations = {
        "eye_margin": int(np.sum(depth < margin - 1e-6)),
        "joint_limit": int(np.sum(np.any((q < lo - 1e-6) | (q > hi + 1e-6), axis=1))),
        "joint_velocity": int(np.sum(np.any(dq > vmax * run.dt * (1 + 1e-6) + 1e-12, axis=1))),
    }
    path_pts = np.stack([p.p_eye for p in run.path])
    path_dev = _distance_to_polyline(tip, path_pts)
    sim_s = len(R) * run.dt
    return {
        "path": run.path_name,
        "max_speed_mm_s": run.max_speed_mm_s,
        "ticks": len(R),
        "completed": run.completed,
        "traverse_s": _round(run.traverse_s, 4),
        "path_length_mm": round(path_length_m(run.path) * 1e3, 4),
        "pos_err_mm": {
            "max": _round(pos_err.max() * 1e3, 6),
            "rms": _round(math.sqrt(float(np.mean(pos_err**2))) * 1e3, 6),
            "p95": _round(float(np.percentile(pos_err, 95)) * 1e3, 6),
        },
        "path_dev_mm": {
            "max": _round(path_dev.max() * 1e3, 6),
            "rms": _round(math.sqrt(float(np.mean(path_dev**2))) * 1e3, 6),
        },
        "dir_err_deg": {
            "max": _round(dir_err.max(), 4),
            "rms": _round(math.sqrt(float(np.mean(dir_err**2))), 4),
        },
        "rcm_err_mm": {"max": _round(rcm.max() * 1e3, 6)},
        "ik_ms": {
            "p50": _round(float(np.median(ik_ms)), 4),
            "p99": _round(float(np.percentile(ik_ms, 99)), 4),
            "max": _round(float(ik_ms.max()), 4),
        },
        "tick_ms": {
            "p50": _round(float(np.median(tick_ms)), 4),
            "p99": _round(float(np.percentile(tick_ms, 99)), 4),
        },
        "violations": violations,
        "shaped_ticks": int(sum(r.shaped for r in R)),
        "ik_guard_ticks": int(sum(not r.ik_ok for r in R)),
        "realtime_factor": _round(sim_s / run.wall_s, 3) if run.wall_s > 0 else None,
    }


def _round(x: float, k: int) -> float | None:
    return round(float(x), k) if math.isfinite(x) else None


def _distance_to_polyline(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    a, b = poly[:-1], poly[1:]
    ab = b - a
    L2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-30)
    out = np.empty(len(points))
    for i, p in enumerate(points):
        t = np.clip(np.einsum("ij,ij->i", p - a, ab) / L2, 0.0, 1.0)
        out[i] = float(np.min(np.linalg.norm(a + t[:, None] * ab - p, axis=1)))
    return out
