"""The tip IK: one QP per control tick, assembled from mink's tasks and limits on the full
model (compiled, in ``server.kernels.qp``) and solved (daqp) on the seven commanded joints."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import daqp
import mink
import mujoco
import numpy as np
import numpy.typing as npt
import qpsolvers

from server.ik.eye_boundary_limit import EyeBoundaryLimit
from server.ik.guard import OutputGuard
from server.ik.ik_config import IkConfig
from server.ik.insertion_limit import InsertionDepthLimit
from server.ik.joint_limit import CommandedJointLimit
from server.ik.rcm_task import RcmTask
from server.ik.tip_tasks import TipDirectionTask, TipPositionTask
from server.kernels import qp as kernel_qp
from server.model.eye import EyeGeometry
from server.model.kinematics import TOOL_AXIS, check_vector
from server.model.mjcf import joint_map, load_model
from server.model.robot_config import JOINT_NAMES, RobotConfig


@dataclass(slots=True)
class ReducedQp:
    """min ½xᵀHx + cᵀx  s.t.  Gx ≤ h,  Ax = b,  lb ≤ x ≤ ub  (x = Δq, commanded joints).

    Views of ``TipIK``'s buffers, made every tick (slots, not frozen: a frozen dataclass
    sets each field through ``object.__setattr__``)."""

    H: np.ndarray
    c: np.ndarray
    G: np.ndarray
    h: np.ndarray
    A: np.ndarray
    b: np.ndarray
    lb: np.ndarray
    ub: np.ndarray


@dataclass(frozen=True)
class IkResult:
    """Outcome of one tick. ``q`` is what to command (the last safe q when guarded)."""

    q: np.ndarray
    ok: bool
    guard: str | None
    solve_s: float
    rcm_err_m: float
    dist_m: float
    min_retina_depth_m: float
    min_lens_level: float
    pos_err_m: float
    dir_err_rad: float


def velocity_limits(config: RobotConfig, model: mujoco.MjModel) -> dict[str, float]:
    """VelocityLimit dict on MuJoCo joints: the snake's masters turn q6/12, q7/12."""
    jm = joint_map(model)
    out = {}
    for i, name in enumerate(JOINT_NAMES):
        jnt = int(np.flatnonzero(model.jnt_qposadr == jm.qpos_index[i])[0])
        out[model.joint(jnt).name] = config.limits[name].max_velocity / jm.scale[i]
    return out


class TipIK:
    r"""Differential IK with hard safety rows, in reduced (commanded-joint) coordinates.

    Variables: the step :math:`\Delta q \in R^7` of the commanded joints; MuJoCo's
    :math:`\Delta qpos = C \Delta q` (the coupling, exact by construction). Every mink task
    and limit is evaluated on the full model and mapped through C: objective
    :math:`\tfrac12 \|W C \Delta q - e\|^2`, inequalities :math:`G C \Delta q \le h`,
    equalities (RCM) :math:`A C \Delta q = b`. ``joint_margin`` is the joints' keep-out, a
    fraction of each range (``CommandedJointLimit``): the loop sets it past the safety
    monitor's joint-limit alarm band.
    """

    def __init__(
        self,
        config: RobotConfig,
        ik: IkConfig,
        eye: EyeGeometry,
        model: mujoco.MjModel | None = None,
        *,
        joint_margin: float | np.ndarray = 0.0,
    ):
        self.config = config
        self.ik = ik
        self.eye = eye
        self.model = model if model is not None else load_model(config)
        self.jm = joint_map(self.model)
        self.C = self.jm.C
        self.configuration = mink.Configuration(self.model)
        self.position_task = TipPositionTask("tip", cost=ik.position_cost)
        self.direction_task = TipDirectionTask("tip", axis=TOOL_AXIS, cost=ik.direction_cost)
        self.rcm_task = RcmTask("snake_base", eye.port_world, gain=ik.rcm_gain)
        self.joint_limit = CommandedJointLimit(config, margin=joint_margin)
        self.eye_limit = EyeBoundaryLimit(
            self.model, eye, ik, C=self.C, max_velocity=config.max_velocity()
        )
        self.insertion_limit = InsertionDepthLimit(self.rcm_task, self.jm, ik)
        # Damping (a DampingTask on every MuJoCo joint) in reduced coordinates: constant.
        self._H_damping = ik.damping_cost**2 * (self.C.T @ self.C) + ik.lm_damping * np.eye(7)
        self.guard = OutputGuard(config, ik.guard_rcm_m)
        self._data = self.configuration.data
        self._tip_id = self.model.site("tip").id
        self._axis = TOOL_AXIS.tolist()
        self._jac_tip = np.zeros((6, self.model.nv))
        self._JC, self._W = np.zeros((6, 7)), np.zeros((6, 7))
        self._H, self._c = np.zeros((7, 7)), np.zeros(7)
        self._J_rcm = np.zeros((3, 7))
        # The insertion limit's rows of q6, q7 (the snake), in reduced coordinates.
        self._E_snake = InsertionDepthLimit.signed_rows(np.eye(7)[5:7])
        # QP buffers (see _qp): insertion 5 rows, eye boundary ≤ 2 per point + 1, RCM 2.
        max_rows = 5 + 2 * len(self.eye_limit.points) + 1 + 2
        self._rows = np.zeros((max_rows, 7))
        self._upper = np.zeros(7 + max_rows)
        self._lower = np.zeros(7 + max_rows)
        self._sense = np.zeros(7 + max_rows, dtype=np.intc)
        self._m_in = -1
        """Inequality rows of the last QP (the senses and lower bounds are laid out for it)."""
        self._q = np.zeros(7)
        self.reset(np.zeros(7))

    @property
    def q(self) -> np.ndarray:
        return self._q.copy()

    def reset(self, q: npt.ArrayLike) -> None:
        self._q = check_vector("q", q, 7).copy()
        self._set_configuration(self._q)

    def _set_configuration(self, q: np.ndarray) -> None:
        """Forward kinematics at ``q`` (what ``Configuration.update`` does, without the
        equality-constraint Jacobians: the coupling is eliminated, never a constraint)."""
        data = self._data
        np.matmul(self.C, q, out=data.qpos)
        mujoco.mj_kinematics(self.model, data)
        mujoco.mj_comPos(self.model, data)

    def tip_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Tip position and pointing direction (world) of the IK's own model."""
        data = self._data
        return (
            data.site_xpos[self._tip_id].copy(),
            data.site_xmat[self._tip_id].reshape(3, 3) @ TOOL_AXIS,
        )

    def rcm_error(self) -> float:
        return self.rcm_task.lateral_error(self.configuration)

    def _qp(self, dt: float) -> tuple[ReducedQp, float]:
        """Assemble the reduced QP at the current q; also the RCM error there.

        The rows are written into buffers kept across ticks, laid out as daqp takes them:
        ``[G; A]`` and the bounds ``[ub, h, b]`` / ``[lb, -inf, b]``; the returned QP holds
        views of them, valid until the next call.
        """
        model, data, C = self.model, self._data, self.C
        jac, tip = self._jac_tip, self._tip_id
        mujoco.mj_jacSite(model, data, jac[:3], jac[3:], tip)
        pos, dirn = self.position_task, self.direction_task
        assert pos.target is not None and dirn.target is not None
        H, c = self._H, self._c
        kernel_qp.tip_objective(
            jac, C, data.site_xpos[tip], data.site_xmat[tip], pos.target, dirn.target,
            dirn.axis, pos.cost, dirn.cost, pos.gain, dirn.gain, self._H_damping,
            self._JC, self._W, H, c,
        )  # fmt: skip
        rows, upper, lower, sense = self._rows, self._upper, self._lower, self._sense
        self.joint_limit.write_bounds(self._q, dt, lower[:7], upper[:7])
        J_rcm = self._J_rcm
        r0, r1, r2 = self.rcm_task.rows(model, data, C, J_rcm)
        m = self.insertion_limit.write_rows(
            r2, J_rcm[2], self._q[5:7], self._E_snake, rows, upper[7:]
        )
        m += self.eye_limit.write_rows(data, dt, C, rows[m:], upper[7 + m :])
        if m != self._m_in:  # The layout of the lower bounds and senses moved.
            lower[7 : 7 + m] = -1e30
            sense[7 : 7 + m] = 0
            sense[7 + m : 9 + m] = 5
            self._m_in = m
        # The RCM: two equality rows after the inequalities.
        rows[m : m + 2] = J_rcm[:2]
        gain = self.rcm_task.gain
        b0, b1 = -gain * r0, -gain * r1
        upper[7 + m] = lower[7 + m] = b0
        upper[8 + m] = lower[8 + m] = b1
        qp = ReducedQp(
            H=H,
            c=c,
            G=rows[:m],
            h=upper[7 : 7 + m],
            A=rows[m : m + 2],
            b=upper[7 + m : 9 + m],
            lb=lower[:7],
            ub=upper[:7],
        )
        return qp, math.hypot(r0, r1)

    def _solve(self, qp: ReducedQp) -> np.ndarray | None:
        if self.ik.solver == "daqp":
            n = 7 + len(qp.h) + len(qp.b)  # The rows _qp wrote, in daqp's layout.
            x, _, exitflag, _ = daqp.solve(
                qp.H,
                qp.c,
                self._rows[: n - 7],
                self._upper[:n],
                self._lower[:n],
                self._sense[:n],
                primal_tol=1e-10,
            )
            return np.asarray(x) if exitflag > 0 else None
        problem = qpsolvers.Problem(qp.H, qp.c, qp.G, qp.h, qp.A, qp.b, qp.lb, qp.ub)
        return qpsolvers.solve_problem(problem, solver=self.ik.solver).x

    def _hold(self, reason: str, solve_s: float) -> IkResult:
        return IkResult(
            q=self._q.copy(),
            ok=False,
            guard=reason,
            solve_s=solve_s,
            rcm_err_m=self.rcm_error(),
            dist_m=self.insertion_limit.last_dist,
            min_retina_depth_m=self.eye_limit.last_min_depth,
            min_lens_level=self.eye_limit.last_min_lens_level,
            pos_err_m=math.nan,
            dir_err_rad=math.nan,
        )

    def _direction_step(self, d_goal: np.ndarray) -> np.ndarray:
        """Turn from the tip's direction toward the goal by at most ``max_dir_step_rad``.

        Plain floats (3-vectors); ``d_goal`` is finite and non-zero (checked by ``step``).
        """
        d0, d1, d2 = self._tip_direction()
        g0, g1, g2 = d_goal.tolist()
        n = math.sqrt(g0 * g0 + g1 * g1 + g2 * g2)
        g0, g1, g2 = g0 / n, g1 / n, g2 / n
        c = max(-1.0, min(1.0, d0 * g0 + d1 * g1 + d2 * g2))
        a = self.ik.max_dir_step_rad
        if math.acos(c) <= a:
            return np.array((g0, g1, g2))
        w0, w1, w2 = g0 - c * d0, g1 - c * d1, g2 - c * d2
        n = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
        if n < 1e-12:  # Opposite: turn about any perpendicular (d × x, or d × y).
            w0, w1, w2 = (0.0, d2, -d1) if abs(d0) < 0.9 else (-d2, 0.0, d0)
            n = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
        ca, sa = math.cos(a), math.sin(a) / n
        return np.array((ca * d0 + sa * w0, ca * d1 + sa * w1, ca * d2 + sa * w2))

    def _tip_direction(self) -> tuple[float, float, float]:
        """The tip's pointing direction (world), R_tip @ TOOL_AXIS, on plain floats."""
        r = self._data.site_xmat[self._tip_id].tolist()
        a0, a1, a2 = self._axis
        return (
            r[0] * a0 + r[1] * a1 + r[2] * a2,
            r[3] * a0 + r[4] * a1 + r[5] * a2,
            r[6] * a0 + r[7] * a1 + r[8] * a2,
        )

    def step(
        self, p_world_goal: npt.ArrayLike, dir_world_goal: npt.ArrayLike, dt: float
    ) -> IkResult:
        """Solve one tick toward the goal; hold still (ok=False) if the guard refuses.

        A goal that is not finite (or a zero direction) is refused the same way: the
        robot holds and ``guard`` says why.
        """
        t0 = time.perf_counter()
        try:
            p_goal = check_vector("p_world_goal", p_world_goal, 3)
            d_goal = check_vector("dir_world_goal", dir_world_goal, 3)
            if math.sqrt(sum(x * x for x in d_goal.tolist())) < 1e-9:
                raise ValueError("dir_world_goal must be non-zero")
        except ValueError as e:
            return self._hold(f"invalid goal: {e}", time.perf_counter() - t0)
        # Checked above, and _direction_step returns a unit vector: no set_target re-checks.
        self.position_task.target = p_goal.copy()  # Ours, writable (as the kernels take it).
        self.direction_task.target = self._direction_step(d_goal)
        dq: np.ndarray | None
        rcm_before = math.nan
        try:
            qp, rcm_before = self._qp(dt)
            dq = self._solve(qp)
        except (ValueError, np.linalg.LinAlgError, mink.NoSolutionFound):
            dq = None
        if dq is not None and all(map(math.isfinite, dq.tolist())):
            dq = self.guard.fit_speed(dq, dt)
        reason = self.guard.check(self._q, dq, dt)
        rcm_err = rcm_before
        if reason is None:
            assert dq is not None
            q_new = self._q + dq
            self._set_configuration(q_new)
            rcm_after = self.rcm_error()
            reason = self.guard.check_rcm(rcm_after, rcm_before)
            if reason is None:
                self._q, rcm_err = q_new, rcm_after
            else:
                self._set_configuration(self._q)
        if not math.isfinite(rcm_err):
            rcm_err = self.rcm_error()
        solve_s = time.perf_counter() - t0
        e0, e1, e2 = (self._data.site_xpos[self._tip_id] - p_goal).tolist()
        u0, u1, u2 = self._tip_direction()
        g0, g1, g2 = d_goal.tolist()
        cos_dir = (u0 * g0 + u1 * g1 + u2 * g2) / math.sqrt(g0 * g0 + g1 * g1 + g2 * g2)
        return IkResult(
            q=self._q.copy(),
            ok=reason is None,
            guard=reason,
            solve_s=solve_s,
            rcm_err_m=rcm_err,
            dist_m=self.insertion_limit.last_dist,
            min_retina_depth_m=self.eye_limit.last_min_depth,
            min_lens_level=self.eye_limit.last_min_lens_level,
            pos_err_m=math.sqrt(e0 * e0 + e1 * e1 + e2 * e2),
            dir_err_rad=math.acos(max(-1.0, min(1.0, cos_dir))),
        )
