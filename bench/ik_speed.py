"""IK speed: our reduced-coordinate QP against a plain mink set-up and the seed's method.

One goal sequence (a line and an arc inside the eye, then goals that press past the retina
margin and into the lens keep-out; 1 kHz ticks, the goal moving at 5 mm/s) through:

(a) our IK (server.ik.TipIK): one daqp QP per tick on the 7 commanded joints;
(b) a plain mink set-up of the same problem as a peer would first write it:
    ``solve_ik`` on all 31 MuJoCo joints, ``EqualityConstraintTask`` coupling as a hard
    constraint, the RCM as a high-cost soft task, quadprog, the same limits;
(c) the seed's IK re-implemented in numpy: iterate least squares on the 6×5 eye-frame
    Jacobian until 0.05 mm / 1.5°, joint limits by clamping (its q_limits).

Prints a table, then as its last line one JSON object. Run: ``python bench/ik_speed.py``.
"""

from __future__ import annotations

import itertools
import json
import math
import sys
import time

import mink
import numpy as np
import qpsolvers

from server import kinematics as K
from server.eye import register_eye
from server.ik import IkConfig, TipIK
from server.ik.eye_boundary_limit import EyeBoundaryLimit, boundary_points
from server.ik.insertion_limit import InsertionDepthLimit
from server.ik.rcm_task import RcmTask
from server.ik.solver import velocity_limits
from server.model import joint_map
from server.robot_config import RobotConfig
from server.trajectories import arc, line

DT = 1e-3
SPEED_M_S = 5e-3


def goal_sequence(eye) -> tuple[list[tuple[np.ndarray, np.ndarray]], np.ndarray]:
    """World-frame (position, direction) goals, one per tick, moving at 5 mm/s, and which
    of them are reachable (the line and the arc; not the presses past the limits)."""
    L, A = line(eye), arc(eye)
    c = eye.center_world
    press_u = np.array([0.0, math.sin(math.radians(40)), -math.cos(math.radians(40))])
    waypoints = [(p.p_eye, p.dir) for p in (L[0], L[-1])]
    waypoints += [(p.p_eye, p.dir) for p in (A[0], A[len(A) // 2], A[-1])]
    press = c + press_u * (eye.retina_radius + 0.0005) - eye.port_world
    waypoints += [(press, press_u), (A[-1].p_eye, A[-1].dir)]
    lens = eye.lens_center_world - eye.port_world
    waypoints += [(lens, np.array([0.0, 0.0, -1.0])), (L[0].p_eye, L[0].dir)]
    goals, feasible = [], []
    for i, ((p0, d0), (p1, d1)) in enumerate(itertools.pairwise(waypoints)):
        n = max(1, int(np.linalg.norm(p1 - p0) / (SPEED_M_S * DT)))
        for k in range(n):
            s = k / n
            d = (1 - s) * d0 + s * d1
            goals.append((eye.port_world + (1 - s) * p0 + s * p1, d / np.linalg.norm(d)))
            feasible.append(i in (0, 2, 3))  # Along the line and along the arc.
    return goals, np.array(feasible)


def start_configuration(config, eye, p, d) -> np.ndarray:
    ik = TipIK(config, IkConfig(), eye)
    for _ in range(6000):
        ik.step(p, d, DT)
    return ik.q


class Checker:
    """Counts ticks that leave the eye margin, a joint range or a joint speed."""

    def __init__(self, config, eye, margin):
        self.model_ik = TipIK(config, IkConfig(), eye)
        self.points = boundary_points(self.model_ik.model)
        self.lo, self.hi = np.array(config.lower()), np.array(config.upper())
        self.vmax = np.array(config.max_velocity())
        self.eye, self.margin = eye, margin
        self.counts = {"eye_margin": 0, "joint_limit": 0, "joint_velocity": 0}

    def check(self, q_prev: np.ndarray, q: np.ndarray) -> None:
        conf = self.model_ik.configuration
        conf.update(self.model_ik.C @ q)
        pts = self.points.positions(conf.data)
        shaft = -conf.data.site("snake_base").xmat.reshape(3, 3)[:, 2]
        past = (pts - self.eye.port_world) @ shaft > IkConfig().port_exempt_m
        depth = self.eye.retina_radius - np.linalg.norm(pts - self.eye.center_world, axis=1)
        levels = [self.eye.lens_level(p) for p in pts]
        if np.any(depth[past] < self.margin - 1e-6) or min(levels) < 1.0 - 1e-3:
            self.counts["eye_margin"] += 1
        if np.any((q < self.lo - 1e-7) | (q > self.hi + 1e-7)):
            self.counts["joint_limit"] += 1
        if np.any(np.abs(q - q_prev) > self.vmax * DT * (1 + 1e-6) + 1e-12):
            self.counts["joint_velocity"] += 1


def run_ours(config, eye, goals, q0):
    ik = TipIK(config, IkConfig(), eye)
    ik.reset(q0)
    checker = Checker(config, eye, IkConfig().eye_margin_m)
    times, pos_err, rcm = [], [], []
    q_prev = q0
    for p, d in goals:
        t = time.perf_counter()
        r = ik.step(p, d, DT)
        times.append(time.perf_counter() - t)
        pos_err.append(r.pos_err_m)
        rcm.append(r.rcm_err_m)
        checker.check(q_prev, r.q)
        q_prev = r.q
    return np.array(times), np.array(pos_err), np.array(rcm), checker.counts


def run_peer(config, eye, goals, q0):
    """(b): the same problem written the plain mink way."""
    ik_ref = TipIK(config, IkConfig(), eye)
    model = ik_ref.model
    jm = joint_map(model)
    conf = mink.Configuration(model)
    conf.update(jm.to_qpos(q0))
    pos = mink.FrameTask("tip", "site", position_cost=1.0, orientation_cost=0.0)
    axis = mink.AxisAlignTask("tip", "site", axis=K.TOOL_AXIS, cost=1e-3)
    rcm = RcmTask("snake_base", eye.port_world, cost=1e3)
    damping = mink.DampingTask(model, cost=1e-6)
    coupling = mink.EqualityConstraintTask(model, cost=1.0)
    ikc = IkConfig()
    limits = [
        mink.ConfigurationLimit(model),
        mink.VelocityLimit(model, velocity_limits(config, model)),
        EyeBoundaryLimit(model, eye, ikc),
        InsertionDepthLimit(rcm, jm, ikc),
    ]
    times, errs = [], []
    failures = 0
    for p, d in goals:
        t = time.perf_counter()
        pos.set_target(mink.SE3.from_translation(p))
        axis.set_target(d)
        try:
            # quadprog needs a positive-definite Hessian: LM damping 1e-8 (mink's 1e-12 fails).
            v = mink.solve_ik(
                conf,
                [pos, axis, rcm, damping],
                DT,
                "quadprog",
                damping=1e-8,
                limits=limits,
                constraints=[coupling],
            )
            conf.integrate_inplace(v, DT)
        except (mink.NoSolutionFound, qpsolvers.exceptions.ProblemError):
            failures += 1
        times.append(time.perf_counter() - t)
        errs.append(float(np.linalg.norm(conf.data.site("tip").xpos - p)))
    return np.array(times), np.array(errs), failures


def run_seed(config, eye, goals, q0):
    """(c): the seed's InvKinSolver: iterate to 0.05 mm / 1.5°, clamp to q_limits."""
    lo, hi = np.array(config.lower()), np.array(config.upper())
    checker = Checker(config, eye, IkConfig().eye_margin_m)
    q_eye, _ = K.robot_to_eye_q(q0, eye.port_world)
    lo_eye = np.array([lo[3], lo[4], 0.0, lo[5], lo[6]])
    hi_eye = np.array([hi[3], hi[4], 0.03, hi[5], hi[6]])
    times, iters = [], []
    q_prev = q0
    for p, d in goals:
        t = time.perf_counter()
        x_goal = np.concatenate([p - eye.port_world, d])
        n = 0
        for _ in range(50):
            n += 1
            T = K.eye_fk(q_eye)
            x = np.concatenate([T[:3, 3], K.tip_direction(T)])
            delta = x_goal - x
            pos_err = float(np.linalg.norm(delta[:3]))
            rot_err = float(np.linalg.norm(delta[3:]))
            if pos_err < 5e-5 and rot_err < math.radians(1.5):
                break
            dq = np.linalg.lstsq(K.eye_jacobian(q_eye), delta, rcond=None)[0]
            q_eye = np.clip(q_eye + dq, lo_eye, hi_eye)
        q = np.clip(K.eye_to_robot_q(q_eye, eye.port_world), lo, hi)
        times.append(time.perf_counter() - t)
        iters.append(n)
        checker.check(q_prev, q)
        q_prev = q
    return np.array(times), np.array(iters), checker.counts


def main() -> int:
    config = RobotConfig()
    eye = register_eye(config)
    goals, feasible = goal_sequence(eye)
    q0 = start_configuration(config, eye, *goals[0])
    t_ours, err, rcm, viol = run_ours(config, eye, goals, q0)
    t_peer, err_peer, peer_failures = run_peer(config, eye, goals, q0)
    t_seed, iters, viol_seed = run_seed(config, eye, goals, q0)

    def ms(a, q):
        return float(np.percentile(a, q)) * 1e3

    rows = [
        ("(a) ours: reduced QP, daqp", t_ours, f"{err[feasible].max() * 1e3:.6f}"),
        ("(b) plain mink, quadprog", t_peer, f"{err_peer[feasible].max() * 1e3:.6f}"),
        ("(c) seed: iterative LS", t_seed, "tolerance 0.05"),
    ]
    print(f"{len(goals)} ticks at 1 kHz, goal at {SPEED_M_S * 1e3:g} mm/s")
    print("position error: against the goal, along the line and the arc (reachable goals)")
    print(f"{'method':32s} {'p50 ms':>8s} {'p99 ms':>8s} {'max ms':>8s} {'max pos err mm':>15s}")
    for name, t, e in rows:
        print(f"{name:32s} {ms(t, 50):8.3f} {ms(t, 99):8.3f} {t.max() * 1e3:8.3f} {e:>15s}")
    print(f"ours: violations {viol}; RCM max {rcm.max() * 1e3:.6f} mm")
    print(f"peer: QP failures {peer_failures}")
    print(f"seed: violations {viol_seed}; iterations p50 {np.median(iters):.0f}, max {iters.max()}")
    result = {
        "tick_ms_p50": round(ms(t_ours, 50), 4),
        "tick_ms_p99": round(ms(t_ours, 99), 4),
        "peer_ms_p50": round(ms(t_peer, 50), 4),
        "speedup_vs_peer": round(ms(t_peer, 50) / ms(t_ours, 50), 2),
        "seed_ms_p50": round(ms(t_seed, 50), 4),
        "seed_ms_p99": round(ms(t_seed, 99), 4),
        "max_pos_err_mm": round(float(err[feasible].max()) * 1e3, 6),
        "max_rcm_err_mm": round(float(rcm.max()) * 1e3, 7),
        "violations": sum(viol.values()),
        "seed_violations": sum(viol_seed.values()),
    }
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
