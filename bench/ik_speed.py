"""IK speed: our reduced-coordinate QP against mink's ``solve_ik`` on the same problem.

One goal sequence (a line and an arc inside the eye, then goals that press past the retina
margin and into the lens keep-out; 1 kHz ticks, the goal moving at 5 mm/s) through:

(a) our IK (server.ik.TipIK): one daqp QP per tick on the 7 commanded joints, assembled by
    hand (the coupling qpos = C·q eliminated, joint ranges and speeds as simple bounds);
(b) the fair peer, the best plain-mink set-up of the same problem: ``mink.solve_ik`` on all
    31 MuJoCo joints with daqp and the same damping; mink's own ``FrameTask`` (position),
    ``AxisAlignTask`` and ``DampingTask``; the coupling (``EqualityConstraintTask``) and the
    RCM (``RcmTask``: mink ships none) as hard equalities through ``constraints=``;
    ``ConfigurationLimit`` (gain 1: the exact range) and ``VelocityLimit``, with the eye
    boundary and insertion depth as mink ``Limit``s (``EyeBoundaryLimit``,
    ``InsertionDepthLimit``: mink ships none); the same direction-step cap;
(c) ``mink.solve_ik`` with our own task and limit classes: ``TipPositionTask`` and
    ``TipDirectionTask`` through mink's Task interface, the commanded-joint bounds
    (``CommandedJointLimit``, 14 rows on the 7 masters instead of mink's 72), else as (b).
    (b) → (c) is the formulation's gain; (c) → (a) the reduction and the assembly's;
(d) the seed's IK re-implemented in numpy: iterate least squares on the 6×5 eye-frame
    Jacobian until 0.05 mm / 1.5°, joint limits by clamping (its q_limits).

(a), (b) and (c) run interleaved, tick by tick (each on its own state, the order rotating),
so load from other processes falls on all three alike; each tick is timed by the wall clock
and by the thread's CPU time (which leaves out preemption: the p99 on a shared machine is
otherwise the scheduler's). One checker counts the ticks each leaves the eye margin,
a joint range or a joint speed. Prints a table, then as its last line one JSON object. Run:
``python bench/ik_speed.py``.
"""

from __future__ import annotations

import itertools
import json
import math
import sys
import time

import mink
import numpy as np
from mink.limits.limit import Constraint

from server.control.paths import arc, line
from server.ik import IkConfig, TipIK
from server.ik.eye_boundary_limit import EyeBoundaryLimit, boundary_points
from server.ik.insertion_limit import InsertionDepthLimit
from server.ik.joint_limit import CommandedJointLimit
from server.ik.rcm_task import RcmTask
from server.ik.solver import velocity_limits
from server.ik.tip_tasks import TipDirectionTask, TipPositionTask
from server.model import kinematics as K
from server.model.eye import register_eye
from server.model.mjcf import JointMap
from server.model.robot_config import RobotConfig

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


class CommandedJointRows(mink.Limit):
    """``CommandedJointLimit`` as a mink ``Limit``: its bounds as 14 rows on the masters.

    With the coupling a hard constraint, the other joints' range and speed rows (mink's
    ``ConfigurationLimit`` and ``VelocityLimit``: 72 rows) are copies of these.
    """

    def __init__(self, config: RobotConfig, jm: JointMap, nv: int):
        self.bounds = CommandedJointLimit(config)
        self.jm = jm
        E = np.zeros((7, nv))
        E[np.arange(7), jm.qpos_index] = jm.scale  # Hinges and slides only: qpos = dofs.
        self.G = np.vstack([E, -E])

    def compute_qp_inequalities(self, configuration: mink.Configuration, dt: float) -> Constraint:
        lb, ub = self.bounds.bounds(self.jm.from_qpos(configuration.q), dt)
        return Constraint(G=self.G, h=np.concatenate([ub, -lb]))


class Ours:
    """(a)."""

    def __init__(self, config, eye, q0):
        self.ik = TipIK(config, IkConfig(), eye)
        self.ik.reset(q0)
        self.failures = 0

    def step(self, p, d) -> tuple[np.ndarray, float]:
        r = self.ik.step(p, d, DT)
        self.failures += not r.ok
        return r.q, r.rcm_err_m


class MinkSolveIk:
    """(b) with mink's own classes, (c) with ours; both through ``mink.solve_ik``."""

    def __init__(self, config, eye, q0, our_classes: bool):
        ikc = IkConfig()
        # The reference IK lends its model, its Configuration (so that its direction-step
        # cap reads this variant's tip) and the coupling matrix; it never solves.
        self.ref = TipIK(config, ikc, eye)
        model = self.ref.model
        self.jm = self.ref.jm
        self.conf = self.ref.configuration
        self.conf.update(self.jm.to_qpos(q0))
        self.rcm = RcmTask("snake_base", eye.port_world, gain=ikc.rcm_gain)
        damping = mink.DampingTask(model, cost=ikc.damping_cost)
        self.pos: TipPositionTask | mink.FrameTask
        self.axis: TipDirectionTask | mink.AxisAlignTask
        if our_classes:
            self.pos = TipPositionTask("tip", cost=ikc.position_cost)
            self.axis = TipDirectionTask("tip", axis=K.TOOL_AXIS, cost=ikc.direction_cost)
            joints: list[mink.Limit] = [CommandedJointRows(config, self.jm, model.nv)]
        else:
            self.pos = mink.FrameTask(
                "tip", "site", position_cost=ikc.position_cost, orientation_cost=0.0
            )
            self.axis = mink.AxisAlignTask("tip", "site", axis=K.TOOL_AXIS, cost=ikc.direction_cost)
            joints = [
                mink.ConfigurationLimit(model, gain=1.0),
                mink.VelocityLimit(model, velocity_limits(config, model)),
            ]
        self.tasks = [self.pos, self.axis, damping]
        self.constraints = [mink.EqualityConstraintTask(model, cost=1.0), self.rcm]
        self.limits = [
            *joints,
            EyeBoundaryLimit(model, eye, ikc, C=self.jm.C, max_velocity=config.max_velocity()),
            InsertionDepthLimit(self.rcm, self.jm, ikc),
        ]
        self.damping = ikc.lm_damping
        self.failures = 0

    def step(self, p, d) -> tuple[np.ndarray, float]:
        conf = self.conf
        if isinstance(self.pos, TipPositionTask):
            self.pos.set_target(p)
        else:
            self.pos.set_target(mink.SE3.from_translation(p))
        self.axis.set_target(self.ref._direction_step(d))
        try:
            v = mink.solve_ik(
                conf,
                self.tasks,
                DT,
                "daqp",
                damping=self.damping,
                limits=self.limits,
                constraints=self.constraints,
                primal_tol=1e-10,  # As ours.
            )
            conf.integrate_inplace(v, DT)
        except mink.NoSolutionFound:
            self.failures += 1
        return self.jm.from_qpos(conf.q), self.rcm.lateral_error(conf)


def run_interleaved(config, eye, goals, q0):
    """(a), (b), (c) tick by tick, in an order rotating every tick: wall and thread-CPU
    times, position and RCM errors, violations, failures."""
    variants = {
        "ours": Ours(config, eye, q0),
        "mink_plain": MinkSolveIk(config, eye, q0, our_classes=False),
        "mink_our_classes": MinkSolveIk(config, eye, q0, our_classes=True),
    }
    checkers = {n: Checker(config, eye, IkConfig().eye_margin_m) for n in variants}
    n = len(goals)
    out = {
        name: {
            "t": np.zeros(n),
            "cpu": np.zeros(n),
            "pos_err": np.zeros(n),
            "rcm": np.zeros(n),
            "q_prev": q0,
        }
        for name in variants
    }
    names = list(variants)
    tip = checkers["ours"].model_ik.model.site("tip").id
    for k, (p, d) in enumerate(goals):
        for name in names[k % 3 :] + names[: k % 3]:
            c, t = time.thread_time(), time.perf_counter()
            q, rcm_err = variants[name].step(p, d)
            out[name]["t"][k] = time.perf_counter() - t
            out[name]["cpu"][k] = time.thread_time() - c
            checker = checkers[name]
            checker.check(out[name]["q_prev"], q)  # Leaves the checker's model at q.
            out[name]["q_prev"] = q
            out[name]["rcm"][k] = rcm_err
            x = checker.model_ik.configuration.data.site_xpos[tip]
            out[name]["pos_err"][k] = float(np.linalg.norm(x - p))
    for name, v in variants.items():
        out[name]["violations"] = checkers[name].counts
        out[name]["failures"] = v.failures
    return out


def run_seed(config, eye, goals, q0):
    """(d): the seed's InvKinSolver: iterate to 0.05 mm / 1.5°, clamp to q_limits."""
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
    runs = run_interleaved(config, eye, goals, q0)
    t_seed, iters, viol_seed = run_seed(config, eye, goals, q0)

    def ms(a, q):
        return float(np.percentile(a, q)) * 1e3

    labels = {
        "ours": "(a) ours: reduced QP, daqp",
        "mink_plain": "(b) solve_ik, mink classes",
        "mink_our_classes": "(c) solve_ik, our classes",
    }
    print(f"{len(goals)} ticks at 1 kHz, goal at {SPEED_M_S * 1e3:g} mm/s")
    print("position error: against the goal, along the line and the arc (reachable goals)")
    print("ms: wall clock; cpu: the thread's CPU time (what other processes' load leaves out)")
    print(
        f"{'method':30s} {'p50 ms':>7s} {'p99 ms':>7s} {'max ms':>7s} {'cpu p50':>7s}"
        f" {'cpu p99':>7s} {'pos err mm':>10s} {'RCM mm':>9s} {'viol':>5s} {'fail':>5s}"
    )
    for name, label in labels.items():
        r = runs[name]
        t, cpu = r["t"], r["cpu"]
        print(
            f"{label:30s} {ms(t, 50):7.3f} {ms(t, 99):7.3f} {t.max() * 1e3:7.3f}"
            f" {ms(cpu, 50):7.3f} {ms(cpu, 99):7.3f}"
            f" {r['pos_err'][feasible].max() * 1e3:10.6f} {r['rcm'].max() * 1e3:9.2e}"
            f" {sum(r['violations'].values()):5d} {r['failures']:5d}"
        )
    print(
        f"{'(d) seed: iterative LS':30s} {ms(t_seed, 50):7.3f} {ms(t_seed, 99):7.3f}"
        f" {t_seed.max() * 1e3:7.3f} {'':15s} {'tol 0.05':>10s} {'':9s}"
        f" {sum(viol_seed.values()):5d}"
    )
    for name, label in labels.items():
        print(f"{label}: violations {runs[name]['violations']}")
    print(f"seed: violations {viol_seed}; iterations p50 {np.median(iters):.0f}, max {iters.max()}")
    print("fail: ticks the solver found no step (ours: also the output guard's refusals)")
    ours, fair = runs["ours"], runs["mink_plain"]
    peers = {
        name: {
            "p50_ms": round(ms(runs[name]["t"], 50), 4),
            "p99_ms": round(ms(runs[name]["t"], 99), 4),
            "violations": sum(runs[name]["violations"].values()),
            "cpu_p50_ms": round(ms(runs[name]["cpu"], 50), 4),
            "cpu_p99_ms": round(ms(runs[name]["cpu"], 99), 4),
        }
        for name in ("mink_plain", "mink_our_classes")
    }
    result = {
        "tick_ms_p50": round(ms(ours["t"], 50), 4),
        "tick_ms_p99": round(ms(ours["t"], 99), 4),
        "peer_ms_p50": round(ms(fair["t"], 50), 4),
        "speedup_vs_peer": round(ms(fair["t"], 50) / ms(ours["t"], 50), 2),
        "seed_ms_p50": round(ms(t_seed, 50), 4),
        "seed_ms_p99": round(ms(t_seed, 99), 4),
        "max_pos_err_mm": round(float(ours["pos_err"][feasible].max()) * 1e3, 6),
        "max_rcm_err_mm": round(float(ours["rcm"].max()) * 1e3, 7),
        "violations": sum(ours["violations"].values()),
        "seed_violations": sum(viol_seed.values()),
        "peers": peers,
        "speedup_vs_fair_peer_p50": round(ms(fair["t"], 50) / ms(ours["t"], 50), 2),
        "speedup_vs_fair_peer_p99": round(ms(fair["t"], 99) / ms(ours["t"], 99), 2),
        "tick_cpu_ms_p50": round(ms(ours["cpu"], 50), 4),
        "tick_cpu_ms_p99": round(ms(ours["cpu"], 99), 4),
        "speedup_vs_fair_peer_cpu_p50": round(ms(fair["cpu"], 50) / ms(ours["cpu"], 50), 2),
        "speedup_vs_fair_peer_cpu_p99": round(ms(fair["cpu"], 99) / ms(ours["cpu"], 99), 2),
    }
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
