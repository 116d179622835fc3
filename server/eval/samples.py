"""samples.csv: one row per tick at full precision (Python's round-trip float repr).

The same columns for path runs, sweep runs, force scenarios and replays, so every number of
summary.json can be recomputed from them. Positions are eye-frame mm, directions unit
vectors, forces mN (estimate from the simulated FBG tool, truth from the physics).

- ``req_*``: the requested goal (the path point, the Omni-mapped goal, the gizmo goal);
- ``shaped_*``: after goal shaping's clamps and cones (before the rate limit);
- ``active_*``: the rate-limited goal the IK tracks this tick (what ``pos_err_mm`` and
  ``dir_err_deg`` are measured against);
- ``tip_*``: the simulated tip (MuJoCo), ``q*`` its joints, ``q_cmd*`` the commands;
- ``eye_rot_*_deg``: the globe's true rotation from its registered pose (world rotation
  vector, degrees), ``eye_rot_est_*_deg`` the one the RCM policy believes (all 0 while
  the eye is still; nan in records made without them).
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from server.loop import TickRecord

XYZ = ("x", "y", "z")


def _cols(prefix: str, unit: str) -> list[str]:
    return [f"{prefix}_{a}{unit}" for a in XYZ]


COLUMNS = [
    "t_s",
    "tick",
    "path_index",
    "mode",
    "engaged",
    "input_state",
    *_cols("req", "_mm"),
    *_cols("req_d", ""),
    *_cols("shaped", "_mm"),
    *_cols("shaped_d", ""),
    *_cols("active", "_mm"),
    *_cols("active_d", ""),
    *_cols("tip", "_mm"),
    *_cols("tip_d", ""),
    "pos_err_mm",
    "dir_err_deg",
    "modifications",
    "speed_cap_mm_s",
    *(f"q{i + 1}" for i in range(7)),
    *(f"q_cmd{i + 1}" for i in range(7)),
    "rcm_err_mm",
    "retina_dist_mm",
    "min_snake_depth_mm",
    "tip_force_est_mN",
    "tip_force_true_mN",
    "sclera_force_est_mN",
    "sclera_force_true_mN",
    *_cols("f_tip_est", "_mN"),
    *_cols("f_tip_true", "_mN"),
    *_cols("f_sclera_est", "_mN"),
    *_cols("f_sclera_true", "_mN"),
    *_cols("eye_rot", "_deg"),
    *_cols("eye_rot_est", "_deg"),
    "safety_state",
    "ik_ok",
    "ik_guard",
    "ik_ms",
    "tick_ms",
]

_NAN3 = (math.nan, math.nan, math.nan)


def _f(v: float) -> float:
    return float(v)


def _v(v: np.ndarray | None, scale: float = 1.0) -> tuple[float, ...]:
    if v is None:
        return _NAN3
    return tuple(float(x) * scale for x in v)


def _rotvec_deg(R: np.ndarray | None) -> tuple[float, ...]:
    if R is None:
        return _NAN3
    return tuple(Rotation.from_matrix(R).as_rotvec(degrees=True).tolist())


def row(r: TickRecord, dt: float) -> list[object]:
    g = r.shaping
    err = float(np.linalg.norm(r.tip_p_eye - r.goal_p_eye))
    dir_err = math.degrees(math.acos(float(np.clip(r.tip_dir @ r.goal_dir, -1.0, 1.0))))
    est, truth = r.estimate, r.truth
    return [
        _f(r.t),
        round(r.t / dt),
        r.trajectory_index,
        r.mode,
        int(r.engaged),
        r.input_state,
        *_v(r.requested_p_eye, 1e3),
        *_v(r.requested_dir),
        *_v(None if g is None else g.target_p_eye, 1e3),
        *_v(None if g is None else g.target_dir),
        *_v(r.goal_p_eye, 1e3),
        *_v(r.goal_dir),
        *_v(r.tip_p_eye, 1e3),
        *_v(r.tip_dir),
        err * 1e3,
        dir_err,
        ";".join(g.modifications) if g is not None else "",
        _f(g.speed_cap_mm_s) if g is not None else math.nan,
        *_v(r.q),
        *_v(r.q_cmd),
        r.rcm_err_m * 1e3,
        r.retina_depth_m * 1e3,
        r.min_snake_depth_m * 1e3,
        _f(est.tip_force_mN),
        float(np.linalg.norm(truth.f_world_tip)) * 1e3,
        _f(est.sclera_force_mN),
        float(np.linalg.norm(truth.f_world_sclera)) * 1e3,
        *_v(est.f_world_tip, 1e3),
        *_v(truth.f_world_tip, 1e3),
        *_v(est.f_world_sclera, 1e3),
        *_v(truth.f_world_sclera, 1e3),
        *_rotvec_deg(r.eye_R),
        *_rotvec_deg(r.eye_R_est),
        r.safety_state,
        int(r.ik_ok),
        r.ik_guard or "",
        r.ik_s * 1e3,
        r.tick_s * 1e3,
    ]


def write_samples(records: list[TickRecord], path: Path, dt: float) -> None:
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(COLUMNS)
        for r in records:
            w.writerow(row(r, dt))


def read_samples(path: Path) -> dict[str, np.ndarray]:
    """The numeric columns as float arrays, the others as string arrays (for checks)."""
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    head, body = rows[0], rows[1:]
    out: dict[str, np.ndarray] = {}
    for k, name in enumerate(head):
        col = [r[k] for r in body]
        try:
            out[name] = np.array([float(x) for x in col])
        except ValueError:
            out[name] = np.array(col)
    return out
