"""The control loop: the only owner of robot state.

One tick = commands → inputs (gizmo goal | trajectory queue | Omni) → goal shaping →
safety filter → IK → simulation step → sensing → safety monitor → outputs. Everyone else
hands it commands (``CommandApi``) and reads immutable ``Snapshot``s. Time is injected: the
same loop runs headless (``step(n)``, simulated time, deterministic) or from
``RealtimeDriver`` (its own thread at the configured rate).
"""

from __future__ import annotations

import gc
import math
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from server.commands import Command, CommandApi, Reply, Ticket, error, ok
from server.config import ServerConfig
from server.eye import register_eye
from server.force_filter import ForceFilter
from server.ik import GoalShaper, IkResult, InvalidGoal, ShapedGoal, TipIK
from server.safety import SafetyInputs, SafetyMonitor, SafetyState, SafetyStatus
from server.sensing import (
    FbgSimulator,
    ForceEstimate,
    ForceEstimator,
    ToolGeometry,
    ToolLoads,
)
from server.sensing.lab import lab_calibration
from server.sim import ContactTruth, Simulation
from server.teleop.feedback import ForceFeedback
from server.teleop.mapping import GoalPose, TeleopMapper
from server.teleop.watchdog import InputState, InputWatchdog
from server.teleop_input import TeleopInput
from server.trajectories import PathPoint, make_path


@dataclass(frozen=True)
class TickRecord:
    """Per-tick numbers for evaluations (kept only when ``loop.records`` is a list)."""

    t: float
    requested_p_eye: np.ndarray
    goal_p_eye: np.ndarray
    goal_dir: np.ndarray
    tip_p_eye: np.ndarray
    tip_dir: np.ndarray
    q: np.ndarray
    q_cmd: np.ndarray
    ik_s: float
    tick_s: float
    ik_ok: bool
    shaped: bool
    rcm_err_m: float
    retina_depth_m: float
    min_snake_depth_m: float
    truth: ContactTruth
    estimate: ForceEstimate
    safety_state: str
    trajectory_index: int
    fbg_II_to_sclera_m: float
    """True distance from FBG set II to the sclera contact (nan without contact)."""


@dataclass(frozen=True)
class Snapshot:
    """Immutable state, published every ``loop.snapshot_every`` ticks."""

    t: float
    tick: int
    mode: str
    engaged: bool
    safety: SafetyStatus
    q: np.ndarray
    q_cmd: np.ndarray
    tip_p_eye: np.ndarray
    tip_dir: np.ndarray
    goal_p_eye: np.ndarray
    goal_dir: np.ndarray
    requested_p_eye: np.ndarray
    requested_dir: np.ndarray
    modifications: tuple[str, ...]
    tip_force_mN: float
    sclera_force_mN: float
    true_tip_force_mN: float
    true_sclera_force_mN: float
    f_world_tip: np.ndarray
    f_world_sclera: np.ndarray
    p_world_sclera: np.ndarray | None
    rcm_err_mm: float
    retina_dist_mm: float
    ik_guard: str | None
    input_source: str
    input_age_ms: float | None
    input_rejected: int
    input_state: str
    bridge_alive: bool | None
    rate_hz: float
    tick_ms_p99: float
    ik_ms_p50: float
    ik_ms_p99: float
    deadline_misses: int
    trajectory: str | None
    trajectory_progress: float
    recording: str | None
    max_speed_mm_s: float
    motion_scale: float
    feedback_N: np.ndarray
    body_xpos: np.ndarray
    body_xquat: np.ndarray

    def telemetry(self) -> dict[str, Any]:
        """The ``sher/state`` payload (JSON-ready, schema v1)."""

        def r(v: np.ndarray | None, k: int = 4) -> list[float] | None:
            return None if v is None else [round(float(x), k) for x in v]

        return {
            "v": 1,
            "t": round(self.t, 4),
            "tick": self.tick,
            "mode": self.mode,
            "engaged": self.engaged,
            "safety": {
                "state": self.safety.state.name,
                "alarms": [{"name": a.name, "message": a.message} for a in self.safety.alarms],
                "warnings": [{"name": w.name, "message": w.message} for w in self.safety.warnings],
                "latched": [a.name for a in self.safety.latched],
                "events": [_event_dict(e) for e in self.safety.events[-5:]],
            },
            "q": r(self.q, 7),
            "tip": {"p_eye_mm": r(self.tip_p_eye * 1e3), "dir": r(self.tip_dir)},
            "goal": {
                "p_eye_mm": r(self.goal_p_eye * 1e3),
                "dir": r(self.goal_dir),
                "requested_p_eye_mm": r(self.requested_p_eye * 1e3),
                "modifications": list(self.modifications),
            },
            "forces": {
                "tip_mN": _finite(self.tip_force_mN),
                "sclera_mN": _finite(self.sclera_force_mN),
                "true_tip_mN": round(self.true_tip_force_mN, 4),
                "true_sclera_mN": round(self.true_sclera_force_mN, 4),
            },
            "rcm_err_mm": round(self.rcm_err_mm, 6),
            "retina_dist_mm": round(self.retina_dist_mm, 4),
            "ik_guard": self.ik_guard,
            "input": {
                "source": self.input_source,
                "age_ms": None if self.input_age_ms is None else round(self.input_age_ms, 2),
                "rejected": self.input_rejected,
                "state": self.input_state,
                "bridge_alive": self.bridge_alive,
            },
            "loop": {
                "rate_hz": round(self.rate_hz, 1),
                "tick_ms_p99": round(self.tick_ms_p99, 4),
                "ik_ms_p50": round(self.ik_ms_p50, 4),
                "ik_ms_p99": round(self.ik_ms_p99, 4),
                "deadline_misses": self.deadline_misses,
            },
            "trajectory": {"name": self.trajectory, "progress": round(self.trajectory_progress, 4)},
            "recording": self.recording,
            "max_speed_mm_s": self.max_speed_mm_s,
            "motion_scale": self.motion_scale,
            "feedback_N": r(self.feedback_N),
        }


def _finite(x: float) -> float | None:
    return round(x, 4) if math.isfinite(x) else None


def _event_dict(e: Any) -> dict[str, Any]:
    return {
        "t": round(e.t, 4),
        "from": e.from_state.name,
        "to": e.to_state.name,
        "cause": e.cause,
        "values": {k: (round(v, 4) if math.isfinite(v) else None) for k, v in e.values.items()},
    }


@dataclass
class _Stats:
    tick_s: deque[float] = field(default_factory=lambda: deque(maxlen=2000))
    ik_s: deque[float] = field(default_factory=lambda: deque(maxlen=2000))
    rate_hz: float = 0.0
    tick_p99_ms: float = 0.0
    ik_p50_ms: float = 0.0
    ik_p99_ms: float = 0.0
    deadline_misses: int = 0


class ControlLoop:
    """Owns the simulation, the IK, goal shaping, sensing, safety and the input chain."""

    def __init__(self, config: ServerConfig | None = None):
        self.config = config = config or ServerConfig()
        self.dt = 1.0 / config.loop.rate_hz
        self.eye = register_eye(config.robot)
        self.sim = Simulation(config.robot, config.sim, self.eye)
        self.ik = TipIK(config.robot, config.ik, self.eye)
        self.shaper = GoalShaper(self.eye, config.ik.shaping)
        self.safety = SafetyMonitor(config.safety)
        self.commands = CommandApi()
        self.teleop_input = TeleopInput(config.teleop.validation)
        self.mapper = TeleopMapper(config.teleop.mapping, config.teleop.tremor_filter)
        self.watchdog = InputWatchdog(config.teleop.watchdog)
        self.feedback = ForceFeedback(
            config.teleop.feedback, R_eye_device=config.teleop.mapping.R_eye_device
        )
        self.on_feedback: Callable[[np.ndarray, bool], None] | None = None
        self.on_snapshot: Callable[[Snapshot], None] | None = None
        self.pose_source: Callable[[], None] | None = None
        """Called at the start of every tick to offer the poses that arrived since the last
        (the Zenoh bus drains its ring buffer into ``offer_pose``); must not raise."""
        self.records: list[TickRecord] | None = None
        self.clock: Callable[[], float] = lambda: self.t
        self.recorder: Any = None
        self._lo = np.array(config.robot.lower())
        self._hi = np.array(config.robot.upper())
        self._stats = _Stats()
        self._stage_index = self.sim.jm.qpos_index[:5]
        self._lo5, self._hi5 = self._lo[:5], self._hi[:5]
        self._inv_range5 = 1.0 / (self._hi5 - self._lo5)
        self._snapshot_lock = threading.Lock()
        self._fbg_sites = tuple(self.sim.model.site(s).id for s in ("fbg_I", "fbg_II", "fbg_III"))
        self._setup_sensing()
        self.reset_state()

    # --- set-up ----------------------------------------------------------------------
    def _setup_sensing(self) -> None:
        """Calibrate the FBG tool in a jig (a lab calibration), then tare it at rest."""
        cfg = self.config
        jig = self._tool_geometry(None, validate=True)
        self.fbg = FbgSimulator(cfg.fbg)
        calibration = lab_calibration(FbgSimulator(cfg.fbg), jig)
        self.estimator = ForceEstimator(calibration, cfg.estimator)
        self.force_filter = ForceFilter(cfg.loop.force_filter_tau_s, self.dt)
        rate = cfg.fbg.rate_hz
        self._fbg_t0 = cfg.loop.tare_samples / rate
        self.estimator.tare([self.fbg.read(k / rate, jig) for k in range(cfg.loop.tare_samples)])

    def reset_state(self) -> None:
        self.t = 0.0
        self.tick_count = 0
        self.mode = "hold"
        q0 = np.zeros(7)
        self.sim.reset(q0)
        self.ik.reset(q0)
        self.q_cmd = q0.copy()
        p, d = self.sim.tip()
        self._goal_pose = (self.eye.world_to_eye(p), d)
        self.shaper.reset(*self._goal_pose)
        self._gizmo_goal = self._goal_pose
        self._requested = self._goal_pose
        self._path: list[PathPoint] = []
        self._path_index = 0
        self._path_name: str | None = None
        self._shaped: ShapedGoal | None = None
        self._ik_result: IkResult | None = None
        self._truth = self.sim.truth
        self._estimate: ForceEstimate | None = None
        self._feedback_N = np.zeros(3)
        self._tip_depth = math.inf
        self._input_status = self.watchdog.check(self.clock())
        self.port_shift = np.zeros(3)
        self.ik.rcm_task.p_world_port = self.eye.port_world
        self._snapshot = self._make_snapshot()

    # --- public ------------------------------------------------------------------------
    @property
    def snapshot(self) -> Snapshot:
        with self._snapshot_lock:
            return self._snapshot

    def step(self, n: int = 1) -> Snapshot:
        """Headless: run n ticks in simulated time, as fast as they go."""
        for _ in range(n):
            self.tick()
        return self.snapshot

    def offer_pose(self, payload: bytes | str) -> bool:
        """From the bus thread: one Omni payload, stamped with the loop's clock."""
        return self.teleop_input.offer(payload, self.clock())

    def offer_liveliness(self, alive: bool) -> None:
        self.teleop_input.set_alive(alive)

    def push_port(self, delta_world_m: np.ndarray) -> np.ndarray:
        """Experiment hook (sclera-push): move the IK's registered port laterally.

        The robot keeps its RCM at the registered point, so a shifted registration pushes
        the shaft against the real sclerotomy. The push is a motion like any other: the
        safety monitor may refuse it (HALT). Returns the shift applied.
        """
        if np.linalg.norm(self.port_shift + delta_world_m) < np.linalg.norm(self.port_shift):
            applied = np.asarray(delta_world_m, dtype=float)  # Back toward the port: less load.
        else:
            u_tool = -self.sim.site_pose("snake_base")[1][:, 2]
            decision = self.safety.filter_motion(delta_world_m, 0.0, u_world_tool=u_tool)
            applied = decision.dp_world_tip if decision.verdict != "refuse" else np.zeros(3)
        self.port_shift = self.port_shift + applied
        self.ik.rcm_task.p_world_port = self.eye.port_world + self.port_shift
        return applied

    # --- the tick --------------------------------------------------------------------
    def tick(self) -> None:
        t_start = time.perf_counter()
        if self.pose_source is not None:
            self.pose_source()
        self._drain_commands()
        requested = self._requested_goal()
        self._requested = requested
        estop = self.safety.state == SafetyState.ESTOP
        ik: IkResult | None = None
        if not estop:
            shaped = self._shape(requested)
            self._shaped = shaped
            p_world = self.eye.eye_to_world(shaped.p_eye)
            ik = self.ik.step(p_world, shaped.dir, self.dt)
            self._ik_result = ik
        q_new = self.ik.q if ik is not None else self.q_cmd
        qd = (q_new - self.q_cmd) / self.dt
        self.q_cmd = q_new
        self._truth = self.sim.step(self.q_cmd, qd)
        self.t += self.dt
        self.tick_count += 1
        self._sense()
        self._update_safety(ik)
        self._teleop_feedback()
        tick_s = time.perf_counter() - t_start
        self._stats.tick_s.append(tick_s)
        if ik is not None:
            self._stats.ik_s.append(ik.solve_s)
        if self.records is not None:
            self.records.append(self._record(ik, tick_s))
        if self.tick_count % 100 == 0:
            self._update_stats()
        if self.tick_count % self.config.loop.snapshot_every == 0:
            snap = self._make_snapshot()
            with self._snapshot_lock:
                self._snapshot = snap
            if self.on_snapshot is not None:
                self.on_snapshot(snap)

    # --- inputs ----------------------------------------------------------------------
    def _current_goal(self) -> tuple[np.ndarray, np.ndarray]:
        """The active goal (hold mode requests it, so the robot stays where it is)."""
        if self._shaped is not None:
            return self._shaped.p_eye, self._shaped.dir
        return self._goal_pose

    def _requested_goal(self) -> tuple[np.ndarray, np.ndarray]:
        if self.mode == "gizmo":
            return self._gizmo_goal
        if self.mode == "trajectory":
            return self._trajectory_goal()
        if self.mode == "omni":
            return self._teleop_goal()
        return self._current_goal()

    def _trajectory_goal(self) -> tuple[np.ndarray, np.ndarray]:
        if self._path_index >= len(self._path):
            return self._current_goal()
        head = self._path[self._path_index]
        shaped = self._shaped
        if shaped is not None and self._path_index < len(self._path) - 1:
            # Pop the head once the active goal is within one tick's travel of it, so the
            # goal runs along the path at the speed cap instead of stopping at each point.
            reach = max(shaped.speed_cap_mm_s * 1e-3 * self.dt, 1e-7)
            if np.linalg.norm(head.p_eye - shaped.p_eye) <= reach:
                self._path_index += 1  # One point per tick.
                head = self._path[self._path_index]
        return head.p_eye, head.dir

    def _teleop_goal(self) -> tuple[np.ndarray, np.ndarray]:
        now = self.clock()
        taken = self.teleop_input.take()
        if taken is not None:
            self.watchdog.on_sample(taken[1])
        alive = self.teleop_input.alive
        if alive is not None:
            self.watchdog.on_liveliness(alive)
        status = self.watchdog.check(now)
        self._input_status = status
        if status.state == InputState.LOST and self.mapper.engaged:
            self.mapper.disengage(status.reason or "input lost")
        current = self._current_goal()
        if status.state != InputState.OK or taken is None:
            if status.state == InputState.OK and self.mapper.last_goal is not None:
                last = self.mapper.last_goal
                return last.p_eye, last.dir_eye
            return current
        goal = self.mapper.update(taken[0], GoalPose(current[0], current[1]))
        if goal is None:
            return current
        return goal.p_eye, goal.dir_eye

    # --- shaping and safety filter ------------------------------------------------------
    def _shape(self, requested: tuple[np.ndarray, np.ndarray]) -> ShapedGoal:
        previous = self._current_goal()
        try:
            shaped = self.shaper.shape(requested[0], requested[1], self.dt)
        except InvalidGoal:
            self.shaper.reset(*previous)
            return self.shaper.shape(previous[0], previous[1], self.dt)
        if self.safety.state < SafetyState.HALT:
            return shaped
        # HALT: the safety monitor decides what part of the goal's motion may happen.
        dp = shaped.p_eye - previous[0]
        u_tool = -self.sim.site_pose("snake_base")[1][:, 2]
        decision = self.safety.filter_motion(dp, float(dp @ u_tool), u_world_tool=u_tool)
        if decision.verdict == "allow":
            return shaped
        p_allowed = previous[0] + decision.dp_world_tip
        self.shaper.reset(p_allowed, previous[1])
        return ShapedGoal(
            p_eye=p_allowed,
            dir=previous[1],
            target_p_eye=shaped.target_p_eye,
            target_dir=shaped.target_dir,
            requested_p_eye=shaped.requested_p_eye,
            requested_dir=shaped.requested_dir,
            modifications=(*shaped.modifications, f"safety_{decision.verdict}"),
            speed_cap_mm_s=shaped.speed_cap_mm_s,
            retina_distance_m=self.shaper.retina_distance(p_allowed),
        )

    # --- sensing ---------------------------------------------------------------------
    def _tool_geometry(
        self, n_contact: np.ndarray | None, *, validate: bool = False
    ) -> ToolGeometry:
        """The sensor sets' poses now, from the FBG sites' MuJoCo frames.

        ``validate`` (the set-up's jig) checks the layout (a straight shaft, sets in order)
        with the full constructor; the rigid shaft keeps it every tick after.
        """
        sim = self.sim
        xpos, xmat = sim.data.site_xpos, sim.data.site_xmat
        i, ii, iii = self._fbg_sites
        p = xpos.copy()  # One copy of every site position; the geometry takes views of it.
        # The sites share the shaft body's frame: one (read-only) copy serves all three while
        # MuJoCo's rotations are bit-identical.
        R_I = xmat[i].reshape(3, 3).copy()
        R_bytes = R_I.tobytes()
        build = ToolGeometry if validate else ToolGeometry._trusted
        return build(
            R_world_I=R_I,
            p_world_I=p[i],
            R_world_II=R_I if xmat[ii].tobytes() == R_bytes else xmat[ii].reshape(3, 3).copy(),
            p_world_II=p[ii],
            R_world_III=R_I if xmat[iii].tobytes() == R_bytes else xmat[iii].reshape(3, 3).copy(),
            p_world_III=p[iii],
            p_world_tip=p[sim.tip_site],
            n_world_contact=n_contact,
        )

    def _sense(self) -> None:
        eye = self.eye
        p_tip = self.sim.data.site_xpos[self.sim.tip_site]
        rel = p_tip - eye.center_world
        r = math.sqrt(rel.dot(rel))  # np.linalg.norm(rel), bit for bit
        depth = eye.retina_radius - r
        self._tip_depth = depth
        # The registered retina normal (force direction on the tool) near the surface in
        # front of the tool; near the port the nearest wall is the one it came through.
        in_front = float(rel.dot(p_tip - eye.port_world)) > 0.0  # rel @ (...), bit for bit
        near = in_front and depth < self.config.loop.contact_normal_within_m
        n_contact = eye.inward_normal(p_tip) if near else None
        geometry = self._tool_geometry(n_contact)
        truth = self._truth
        loads = ToolLoads._trusted(truth.f_world_tip, truth.f_world_sclera, truth.p_world_sclera)
        reading = self.fbg.read(self._fbg_t0 + self.t, geometry, loads)
        self._estimate = self.force_filter(self.estimator.estimate(reading, geometry))

    def _joint_limit_fraction(self) -> float:
        """Smallest distance to a range end over q1..q5, as a fraction of the range (the
        snake at its ±45° is normal use, not a limit alarm)."""
        q = self.sim.data.qpos[self._stage_index]
        return float(np.min(np.minimum(q - self._lo5, self._hi5 - q) * self._inv_range5))

    def _update_safety(self, ik: IkResult | None) -> None:
        est = self._estimate
        assert est is not None
        margin = self._tip_depth
        input_fault = False
        reason = ""
        if self.mode == "omni" and self.teleop_input.input_alarm(self.clock()):
            input_fault, reason = True, f"sustained bad input ({self.teleop_input.last_reject})"
        self.safety.update(
            self.t,
            SafetyInputs(
                tip_force_mN=est.tip_force_mN,
                sclera_force_mN=est.sclera_force_mN,
                estimator_fault=not est.healthy,
                estimator_fault_reason=est.fault_reason,
                low_observability=est.low_observability,
                rcm_error_mm=self._truth.port_offset_m * 1e3,
                eye_margin_mm=margin * 1e3,
                joint_limit_fraction=self._joint_limit_fraction(),
                ik_guard=ik is not None and not ik.ok,
                ik_guard_reason="" if ik is None or ik.guard is None else ik.guard,
                input_fault=input_fault,
                input_fault_reason=reason,
                f_world_tip=est.f_world_tip,
            ),
        )

    def _teleop_feedback(self) -> None:
        if self.on_feedback is None or self.mode != "omni":
            return
        shaped = self._shaped
        est = self._estimate
        engaged = self.mapper.engaged and self.safety.state != SafetyState.ESTOP
        stale = self._input_status.state != InputState.OK
        if shaped is None or est is None:
            return
        f_tip = est.f_world_tip if np.isfinite(est.f_world_tip).all() else np.zeros(3)
        self._feedback_N = self.feedback.compute(
            requested_p_eye=self._requested[0],
            shaped_p_eye=shaped.target_p_eye,
            tip_force_eye_N=f_tip,
            dt_s=self.dt,
            engaged=engaged,
            stale=stale,
            clutched=self.mapper.clutched,
        )
        self.on_feedback(self._feedback_N, engaged and not stale)

    # --- commands ----------------------------------------------------------------------
    def _drain_commands(self) -> None:
        q = self.commands.queue
        while not q.empty():
            command, ticket = q.get_nowait()
            try:
                reply = self._apply(command)
            except (ValueError, OSError) as e:
                reply = error(str(e))
            ticket.set(reply)

    def _apply(self, c: Command) -> Reply:
        a = c.args
        state = self.safety.state
        if c.name == "estop":
            self.safety.estop(a["reason"])
            return ok()
        if c.name == "reset":
            self.safety.reset()
            self._reanchor_goal()
            return ok()
        if c.name == "ack":
            self.safety.acknowledge()
            return ok()
        if c.name == "record_stop":
            return self._record_stop()
        if c.name == "record_start":
            return self._record_start(a["path"])
        if c.name == "scale":
            self.mapper.set_motion_scale(a["scale"])
            return ok()
        if c.name == "max_speed":
            self.shaper.set_max_speed(a["max_speed_mm_s"])
            return ok()
        if state == SafetyState.ESTOP and c.name in ("goal", "trajectory", "mode"):
            return error("E-STOP is active: reset first")
        if c.name == "mode":
            return self._set_mode(a["mode"])
        if c.name == "goal":
            current = self._current_goal()
            d = current[1] if a["dir"] is None else a["dir"]
            self._set_mode("gizmo")
            self._gizmo_goal = (a["p_eye"], d)
            return ok()
        if c.name == "trajectory":
            points = a["points"] if a["points"] is not None else make_path(a["path"], self.eye)
            self._path, self._path_index = points, 0
            self._path_name = a["path"] or "points"
            self.mode = "trajectory"
            return ok()
        if c.name == "stop_trajectory":
            self._path, self._path_index, self._path_name = [], 0, None
            if self.mode == "trajectory":
                self.mode = "hold"
            return ok()
        return error(f"unknown command {c.name!r}")

    def _set_mode(self, mode: str) -> Reply:
        if mode == self.mode:
            return ok()
        current = self._current_goal()
        if mode == "gizmo":
            self._gizmo_goal = current
        if mode == "omni":
            self.mapper.disengage("mode changed: press and release the clutch to engage")
        if self.mode == "omni":
            self.mapper.disengage("left Omni mode")
        self.mode = mode
        return ok()

    def _reanchor_goal(self) -> None:
        """After a reset, hold where the tool is."""
        p, d = self.sim.tip()
        pose = (self.eye.world_to_eye(p), d)
        self.shaper.reset(*pose)
        self._goal_pose = pose
        self._shaped = None
        self._gizmo_goal = pose
        self.mode = "hold"

    def _record_start(self, path: str | None) -> Reply:
        from server.recorder import Recorder

        if self.recorder is not None:
            return error(f"already recording to {self.recorder.path}")
        self.recorder = Recorder.open(path)
        return {"ok": True, "path": str(self.recorder.path)}

    def _record_stop(self) -> Reply:
        if self.recorder is None:
            return error("not recording")
        recorder, self.recorder = self.recorder, None
        # Flushing may take a while: never in the control loop's thread.
        threading.Thread(target=recorder.close, name="recorder-close", daemon=False).start()
        return {"ok": True, "path": str(recorder.path)}

    # --- outputs ---------------------------------------------------------------------
    def _update_stats(self) -> None:
        s = self._stats
        ticks = np.asarray(s.tick_s)
        s.tick_p99_ms = float(np.percentile(ticks, 99)) * 1e3 if ticks.size else 0.0
        if s.ik_s:
            ik = np.asarray(s.ik_s)
            s.ik_p50_ms = float(np.median(ik)) * 1e3
            s.ik_p99_ms = float(np.percentile(ik, 99)) * 1e3

    def set_rate(self, rate_hz: float, deadline_misses: int) -> None:
        """The real-time driver reports the achieved rate."""
        self._stats.rate_hz = rate_hz
        self._stats.deadline_misses = deadline_misses

    def _make_snapshot(self) -> Snapshot:
        sim = self.sim
        p_tip, d_tip = sim.tip()
        goal = self._current_goal()
        est = self._estimate
        truth = self._truth
        shaped = self._shaped
        ik = self._ik_result
        status = self._input_status
        nan3 = np.full(3, math.nan)
        s = self._stats
        progress = 0.0
        if self._path:
            progress = min(1.0, (self._path_index + 1) / len(self._path))
        return Snapshot(
            t=self.t,
            tick=self.tick_count,
            mode=self.mode,
            engaged=self.mode == "omni" and self.mapper.engaged,
            safety=self.safety.status,
            q=sim.q(),
            q_cmd=self.q_cmd.copy(),
            tip_p_eye=self.eye.world_to_eye(p_tip),
            tip_dir=d_tip,
            goal_p_eye=np.array(goal[0]),
            goal_dir=np.array(goal[1]),
            requested_p_eye=np.array(self._requested[0]),
            requested_dir=np.array(self._requested[1]),
            modifications=shaped.modifications if shaped is not None else (),
            tip_force_mN=est.tip_force_mN if est is not None else 0.0,
            sclera_force_mN=est.sclera_force_mN if est is not None else 0.0,
            true_tip_force_mN=float(np.linalg.norm(truth.f_world_tip)) * 1e3,
            true_sclera_force_mN=float(np.linalg.norm(truth.f_world_sclera)) * 1e3,
            f_world_tip=est.f_world_tip if est is not None else nan3,
            f_world_sclera=est.f_world_sclera if est is not None else nan3,
            p_world_sclera=truth.p_world_sclera,
            rcm_err_mm=truth.port_offset_m * 1e3,
            retina_dist_mm=self.eye.retina_depth(p_tip) * 1e3,
            ik_guard=None if ik is None else ik.guard,
            input_source=self.mode,
            input_age_ms=None if status.input_age_s is None else status.input_age_s * 1e3,
            input_rejected=self.teleop_input.rejected(),
            input_state=status.state.value,
            bridge_alive=self.teleop_input.alive,
            rate_hz=s.rate_hz,
            tick_ms_p99=s.tick_p99_ms,
            ik_ms_p50=s.ik_p50_ms,
            ik_ms_p99=s.ik_p99_ms,
            deadline_misses=s.deadline_misses,
            trajectory=self._path_name,
            trajectory_progress=progress,
            recording=None if self.recorder is None else str(self.recorder.path),
            max_speed_mm_s=self.shaper.max_speed_mm_s,
            motion_scale=self.mapper.motion_scale,
            feedback_N=self._feedback_N.copy(),
            body_xpos=sim.data.xpos.copy(),
            body_xquat=sim.data.xquat.copy(),
        )

    def _record(self, ik: IkResult | None, tick_s: float) -> TickRecord:
        p_tip, d_tip = self.sim.tip()
        shaped = self._shaped
        assert shaped is not None or ik is None
        goal = self._current_goal()
        est = self._estimate
        assert est is not None
        mods = shaped.modifications if shaped is not None else ()
        geometric = [m for m in mods if m not in ("rate_limited", "slow_zone")]
        return TickRecord(
            t=self.t,
            requested_p_eye=np.array(self._requested[0]),
            goal_p_eye=np.array(goal[0]),
            goal_dir=np.array(goal[1]),
            tip_p_eye=self.eye.world_to_eye(p_tip),
            tip_dir=d_tip,
            q=self.sim.q(),
            q_cmd=self.q_cmd.copy(),
            ik_s=ik.solve_s if ik is not None else 0.0,
            tick_s=tick_s,
            ik_ok=ik.ok if ik is not None else True,
            shaped=bool(geometric),
            rcm_err_m=self._truth.port_offset_m,
            retina_depth_m=self.eye.retina_depth(p_tip),
            min_snake_depth_m=ik.min_retina_depth_m if ik is not None else math.inf,
            truth=self._truth,
            estimate=est,
            safety_state=self.safety.state.name,
            trajectory_index=self._path_index,
            fbg_II_to_sclera_m=math.nan
            if self._truth.p_world_sclera is None
            else float(
                np.linalg.norm(self.sim.site_pose("fbg_II")[0] - self._truth.p_world_sclera)
            ),
        )

    def trajectory_done(self, tol_m: float = 5e-5) -> bool:
        """The queue is empty and the simulated tip has reached the final point."""
        if not self._path or self._path_index < len(self._path) - 1:
            return False
        p_tip = self.eye.world_to_eye(self.sim.tip()[0])
        return bool(np.linalg.norm(p_tip - self._path[-1].p_eye) < tol_m)


def tune_gc(threshold0: int) -> None:
    """Process-wide GC policy for a running loop (``loop.gc_threshold0``; 0: no change).

    Start-up objects (models, configuration, meshes) move to the permanent generation, so
    no collection traverses them again, and the youngest generation is collected after
    ``threshold0`` allocations instead of 700. A tick frees what it allocates by reference
    counting; the collector only has to find cycles, which the tick does not make.
    """
    if threshold0 <= 0:
        return
    gc.collect()
    gc.freeze()
    _, t1, t2 = gc.get_threshold()
    gc.set_threshold(threshold0, max(t1, 20), max(t2, 20))


class RealtimeDriver:
    """Runs the loop in its own thread at the configured rate, counting deadline misses."""

    def __init__(self, loop: ControlLoop):
        self.loop = loop
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="control-loop", daemon=True)
        self._t0 = time.monotonic()
        loop.clock = lambda: time.monotonic() - self._t0
        self.misses = 0
        self.ticks = 0

    def start(self) -> RealtimeDriver:
        sys.setswitchinterval(self.loop.config.loop.gil_switch_interval_s)
        tune_gc(self.loop.config.loop.gc_threshold0)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)

    def _run(self) -> None:
        dt = self.loop.dt
        next_t = time.perf_counter()
        window_start, window_ticks = next_t, 0
        while not self._stop.is_set():
            self.loop.tick()
            self.ticks += 1
            window_ticks += 1
            next_t += dt
            now = time.perf_counter()
            if now > next_t:
                self.misses += 1
                if now > next_t + dt:
                    next_t = now  # Do not catch up a backlog: hold the rate from now.
            else:
                while (remaining := next_t - time.perf_counter()) > 0:
                    if remaining > 2e-4:
                        time.sleep(remaining - 1.5e-4)
            if now - window_start >= 1.0:
                self.loop.set_rate(window_ticks / (now - window_start), self.misses)
                window_start, window_ticks = now, 0


__all__ = ["ControlLoop", "RealtimeDriver", "Snapshot", "TickRecord", "Ticket", "tune_gc"]
