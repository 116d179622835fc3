"""A path run's summary: every point's status (reached, unreachable, not run), the
tracking errors against the active goal, and the ``summary.json`` numbers with the verdict.
"""

from __future__ import annotations

import math

import numpy as np

from server.control.paths import path_length_m
from server.eval.runner import PathRun, as_mm
from server.loop import TickRecord


def point_status(run: PathRun) -> tuple[list[str], np.ndarray]:
    """Per point: reached / unreachable / not_run, and the tip's closest approach (m) to
    its shaped goal once it was the goal (nan if it never was)."""
    R = run.records
    n = len(run.shaped)
    if not R:
        return ["not_run"] * n, np.full(n, math.nan)
    tip = np.stack([r.tip_p_eye for r in R])
    index = np.array([r.trajectory_index for r in R])
    first_tick = np.searchsorted(np.maximum.accumulate(index), np.arange(n), side="left")
    targets = np.stack([s.p for s in run.shaped])
    closest = np.full(n, math.nan)
    # Reverse cumulative minima in blocks of points: min over ticks k >= first_tick[i].
    block = max(1, int(4e6 // max(len(R), 1)))
    for s in range(0, n, block):
        e = min(n, s + block)
        d = np.linalg.norm(tip[None, :, :] - targets[s:e, None, :], axis=2)
        tail = np.minimum.accumulate(d[:, ::-1], axis=1)[:, ::-1]
        for i in range(s, e):
            k = first_tick[i]
            if k < len(R):
                closest[i] = tail[i - s, k]
    tol = run.tolerance_mm * 1e-3
    status = [
        "not_run" if not math.isfinite(c) else "reached" if c <= tol else "unreachable"
        for c in closest
    ]
    return status, closest


def errors(records: list[TickRecord]) -> tuple[np.ndarray, np.ndarray]:
    """Per tick: tip position error (m) and direction error (deg) against the active goal."""
    tip = np.stack([r.tip_p_eye for r in records])
    goal = np.stack([r.goal_p_eye for r in records])
    pos = np.linalg.norm(tip - goal, axis=1)
    dots = np.clip(
        np.einsum(
            "ij,ij->i",
            np.stack([r.tip_dir for r in records]),
            np.stack([r.goal_dir for r in records]),
        ),
        -1,
        1,
    )
    return pos, np.degrees(np.arccos(dots))


def summarize(run: PathRun) -> dict:
    """The summary.json numbers for one run, with the verdict."""
    R = run.records
    cfg = run.config
    tip = np.stack([r.tip_p_eye for r in R])
    pos_err, dir_err = errors(R)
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
    targets = np.stack([s.p for s in run.shaped])
    raw = np.stack([p.p_eye for p in run.path])
    path_dev = distance_to_polyline(tip, targets)
    sim_s = len(R) * run.dt
    status, closest = point_status(run)
    clamped = [
        {
            "index": i,
            "reason": list(s.modifications),
            "requested_mm": as_mm(s.raw_p),
            "shaped_mm": as_mm(s.p),
            "distance_mm": round(s.distance_m * 1e3, 9),
            "dir_change_deg": round(s.angle_deg, 6),
        }
        for i, s in enumerate(run.shaped)
        if s.clamped
    ]
    unreachable = [
        {"index": i, "closest_mm": round(float(closest[i]) * 1e3, 9)}
        for i, st in enumerate(status)
        if st == "unreachable"
    ]
    tol = run.tolerance_mm
    pos_max_mm = float(pos_err.max()) * 1e3
    dir_max = float(dir_err.max())
    failures = []
    if not run.completed:
        failures.append("the run stopped before the end of the path")
    if pos_max_mm > tol:
        failures.append(f"position error {pos_max_mm:.6f} mm > tolerance {tol:g} mm")
    if dir_max > run.dir_tolerance_deg:
        failures.append(f"direction error {dir_max:.4f}° > tolerance {run.dir_tolerance_deg:g}°")
    if unreachable:
        failures.append(f"{len(unreachable)} points never reached within {tol:g} mm")
    return {
        "path": run.path_name,
        "max_speed_mm_s": run.max_speed_mm_s,
        "ticks": len(R),
        "points": len(run.path),
        "completed": run.completed,
        "within_tolerance": not failures,
        "tolerance_mm": tol,
        "dir_tolerance_deg": run.dir_tolerance_deg,
        "verdict_failures": failures,
        "points_reached": status.count("reached"),
        "points_clamped": len(clamped),
        "points_unreachable": len(unreachable),
        "points_not_run": status.count("not_run"),
        "stopped_early": run.stop,
        "clamped": clamped[:200],
        "unreachable": unreachable[:200],
        "approach": run.approach,
        "traverse_s": _round(run.traverse_s, 4),
        "time_model": {
            "nominal_s": round(run.model.nominal_s, 4),
            "timeout_s": round(run.timeout_s, 4),
            "slow_zone_s": round(run.model.slow_zone_s, 4),
            "min_speed_mm_s": round(run.model.min_speed_mm_s, 4),
            "joint_speed_mm_s": _round(run.model.joint_speed_mm_s, 4),
        },
        "path_length_mm": round(path_length_m(run.path) * 1e3, 4),
        "shaped_length_mm": round(_length(targets) * 1e3, 4),
        "raw_path_points_mm": None if len(raw) > 2 else [as_mm(p) for p in raw],
        "pos_err_mm": {
            "max": _round(pos_max_mm, 6),
            "rms": _round(math.sqrt(float(np.mean(pos_err**2))) * 1e3, 6),
            "p95": _round(float(np.percentile(pos_err, 95)) * 1e3, 6),
        },
        "path_dev_mm": {
            "max": _round(path_dev.max() * 1e3, 6),
            "rms": _round(math.sqrt(float(np.mean(path_dev**2))) * 1e3, 6),
        },
        "dir_err_deg": {
            "max": _round(dir_max, 4),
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


def _length(p: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) if len(p) > 1 else 0.0


def _round(x: float, k: int) -> float | None:
    return round(float(x), k) if math.isfinite(x) else None


def distance_to_polyline(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Distance of each point to a polyline (to the point itself for a one-point path)."""
    if len(poly) == 1:
        return np.linalg.norm(points - poly[0], axis=1)
    a, b = poly[:-1], poly[1:]
    ab = b - a
    L2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-30)
    out = np.empty(len(points))
    for i, p in enumerate(points):
        t = np.clip(np.einsum("ij,ij->i", p - a, ab) / L2, 0.0, 1.0)
        out[i] = float(np.min(np.linalg.norm(a + t[:, None] * ab - p, axis=1)))
    return out
