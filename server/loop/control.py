"""The control loop: the only owner of robot state.

One tick = input (Zenoh poses, liveliness and commands; in-process commands; the active
goal source) → goal shaping → IK → ``robot.command`` (the plant's step) → ``robot.measure``
→ sensing → safety monitor → publish (force feedback, snapshot, state). The controller
sees the robot only through its measurements (``server/control/robot_interface.py``): the
tool's pose comes from the measured joints (``ArmKinematics``), the forces from its FBG
samples. The plant's ``truth()`` feeds records, scores and the state's true forces, never a
decision. Everyone else sends commands and reads published state. Time is injected: the
same loop runs headless (``step(n)``, simulated time, deterministic) or under
``RealtimeDriver`` (paced by the wall clock, one thread).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from typing import Any, Protocol

import msgspec
import numpy as np

from server.config import ServerConfig
from server.control.arm_kinematics import ArmKinematics
from server.control.command_api import Command, CommandApi, Reply, error, ok
from server.control.force_filter import ForceFilter
from server.control.input_stream import TeleopInput
from server.control.paths import PathPoint, make_path
from server.control.rcm_policy import RcmPolicy
from server.control.vessel_task import VesselTask, default_vessel
from server.ik import GoalShaper, IkResult, InvalidGoal, ShapedGoal, TipIK
from server.loop.snapshot import IDLE_LOOP, Snapshot, TickRecord
from server.loop.stats import SUMMARY_EVERY, TickTimes
from server.loop.trajectory import DONE_TOL_M, TrajectoryFollower
from server.model.eye import EyeFrame, register_eye
from server.model.robot_config import JOINT_LABELS
from server.plant.fbg import FbgSimulator
from server.plant.lab import lab_calibration
from server.plant.robot import Plant, PlantTruth, SimRobot
from server.plant.sim import Simulation
from server.protocol.commands import PATH_NAMES, REGISTRY
from server.protocol.state import LoopMsg
from server.safety import SafetyInputs, SafetyMonitor, SafetyState
from server.sensing import ForceEstimate, ForceEstimator, ToolGeometry
from server.teleop.feedback import ForceFeedback
from server.teleop.mapping import GoalPose, TeleopMapper
from server.teleop.validation import DeviceSample
from server.teleop.watchdog import InputState, InputWatchdog

ENGAGE_REQUEST_S = 2.0
"""How long an ``input/engage`` request stands (the Engage button): a scripted bridge
clicks while the server waits for a click and the request stands."""


class LoopIO(Protocol):
    """What connects a loop to the outside (the Zenoh bus); every call is in the tick."""

    def poll(self) -> None:
        """Start of the tick: hand in new poses, liveliness changes and commands."""
        ...

    def feedback(self, f_N: np.ndarray, active: bool) -> None:
        """Each omni tick: the force for the haptic device."""
        ...

    def publish(self, snapshot: Snapshot) -> None:
        """Each snapshot tick: the state for everyone else."""
        ...


class ControlLoop:
    """Owns the plant (a ``Robot``), the IK, goal shaping, sensing, safety and the input chain."""

    def __init__(self, config: ServerConfig | None = None, *, robot: Plant | None = None):
        """``robot``: the plant to drive (default: the simulated one, ``SimRobot``)."""
        self.config = config = config or ServerConfig()
        self.dt = 1.0 / config.loop.rate_hz
        self.eye = register_eye(config.robot)
        self._named_paths = {name: make_path(name, self.eye) for name in PATH_NAMES}
        """The named paths, built once (in the eye frame, which the eye's motion does not
        change): building one in the tick cost it 1-3 ms (a point at a time)."""
        self.robot: Plant = robot if robot is not None else SimRobot.from_config(config, self.eye)
        # Stage joints stop short of the monitor's joint-limit alarm band; the snake's ±45°
        # is normal use, which the monitor does not watch.
        keep = config.safety.joint_keepout_fraction
        self.ik = TipIK(
            config.robot, config.ik, self.eye, joint_margin=np.array([keep] * 5 + [0.0] * 2)
        )
        self.shaper = GoalShaper(self.eye, config.ik.shaping)
        self.eye_frame = EyeFrame(self.eye)
        """The eye frame at the pose the loop believes (the RCM policy's estimate): goals
        map through it into the world and the IK's eye constraints sit at it."""
        self.rcm_policy = RcmPolicy(self.eye, config.rcm)
        self._true_frame = EyeFrame(self.eye)
        """The eye frame at the globe's true pose (scores and records: ground truth)."""
        self.task = VesselTask(
            default_vessel(self.eye, config.task.vessel_path), self.eye, config.task
        )
        self.safety = SafetyMonitor(config.safety)
        self.commands = CommandApi(config.files)
        self.teleop_input = TeleopInput(config.teleop.validation)
        self.mapper = TeleopMapper(config.teleop.mapping, config.teleop.tremor_filter)
        self.watchdog = InputWatchdog(config.teleop.watchdog)
        self.feedback = ForceFeedback(
            config.teleop.feedback, R_eye_device=config.teleop.mapping.R_eye_device
        )
        self.trajectory = TrajectoryFollower()
        self.io: LoopIO | None = None
        self.records: list[TickRecord] | None = None
        self.clock: Callable[[], float] = lambda: self.t
        """Seconds on the input clock: simulated time headless, the wall clock in real time."""
        self.recorder: Any = None
        self.recording_error: str | None = None
        """Why the last recording stopped by itself (its writes failed), None otherwise."""
        self.times = TickTimes()
        self.stage_clock: Callable[[], int] = time.perf_counter_ns
        """The stage stamps' clock, ns (a profiler may set ``time.thread_time_ns``)."""
        self.realtime: LoopMsg = IDLE_LOOP
        """Set by the real-time driver: rate, real-time factor, lag, misses."""
        self._sensing_tick = True
        """This tick reads the FBG (``loop.sense_every``; the first tick always does)."""
        self.light_tick = True
        """This tick reads no sensors (or every tick does, ``loop.sense_every = 1``): the bus
        does its 500 Hz work in it (force publication, liveliness and command queries), so
        the sensing ticks and the others cost about the same."""
        self._summary = (0.0, 0.0, 0.0, 0.0)
        self._lo = np.array(config.robot.lower())
        self._hi = np.array(config.robot.upper())
        self.arm = ArmKinematics(self.ik.model, self.robot.measure())
        """The tool's poses at the measured joints: the controller's view of the robot."""
        self._lo5, self._hi5 = self._lo[:5].tolist(), self._hi[:5].tolist()
        self._inv_range5 = [1.0 / (hi - lo) for lo, hi in zip(self._lo5, self._hi5, strict=True)]
        self._snapshot_lock = threading.Lock()
        self._fbg_sites = np.array(
            [self.arm.model.site(s).id for s in ("fbg_I", "fbg_II", "fbg_III")]
        )
        self._appliers: dict[str, Callable[[dict[str, Any]], Reply]] = {
            "mode": lambda a: self._set_mode(a["mode"]),
            "estop": self._cmd_estop,
            "reset": self._cmd_reset,
            "ack": lambda a: (self.safety.acknowledge(), ok())[1],
            "goal": self._cmd_goal,
            "trajectory/start": self._cmd_trajectory,
            "trajectory/stop": self._cmd_stop_trajectory,
            "scale": lambda a: (self.mapper.set_motion_scale(a["scale"]), ok())[1],
            "max_speed": lambda a: (self.shaper.set_max_speed(a["max_speed_mm_s"]), ok())[1],
            "record/start": self._cmd_record_start,
            "record/stop": self._cmd_record_stop,
            "input/switch": self._cmd_input_switch,
            "input/engage": self._cmd_input_engage,
            "eye/motion": self._cmd_eye_motion,
            "rcm/policy": self._cmd_rcm_policy,
            "task/start": self._cmd_task_start,
            "task/stop": self._cmd_task_stop,
            "task/fixture": self._cmd_task_fixture,
        }
        assert self._appliers.keys() == REGISTRY.keys(), "every registered command applies"
        self._setup_sensing()
        self.reset_state()

    # --- set-up ----------------------------------------------------------------------
    def _setup_sensing(self) -> None:
        """Calibrate the FBG tool in a jig (a lab calibration), then tare it at rest."""
        cfg = self.config
        jig = self._tool_geometry(None).checked()
        calibration = lab_calibration(FbgSimulator(cfg.fbg), jig)
        self.estimator = ForceEstimator(calibration, cfg.estimator)
        self._sense_every = cfg.loop.sense_every  # >= 1 (LoopConfig checks it)
        self.force_filter = ForceFilter(cfg.loop.force_filter_tau_s, self.dt * self._sense_every)
        self.estimator.tare(self.robot.tare(cfg.loop.tare_samples))

    def reset_state(self) -> None:
        self.t = 0.0
        self._engage_until_s = -1.0
        self.tick_count = 0
        self.mode = "hold"
        q0 = np.zeros(7)
        self.robot.reset(q0)
        self.arm.update(self.robot.measure())
        self.rcm_policy.reset()
        self.port_shift = np.zeros(3)
        self._set_eye_estimate()
        self.ik.reset(q0)
        self.q_cmd = q0.copy()
        p, d = self.arm.tip()
        self._goal_pose = (self.eye_frame.to_eye(p), self.eye_frame.dir_to_eye(d))
        self.shaper.reset(*self._goal_pose)
        self._gizmo_goal = self._goal_pose
        self._requested = self._goal_pose
        self.trajectory.stop()
        self._shaped: ShapedGoal | None = None
        self._ik_result: IkResult | None = None
        self._truth: PlantTruth = self.robot.truth()
        self._estimate: ForceEstimate | None = None
        self._feedback_N = np.zeros(3)
        self._tip_depth = math.inf
        self._input_status = self.watchdog.check(self.clock())
        self._input_switches = self.teleop_input.switches
        self._snapshot = self._make_snapshot()

    # --- public ------------------------------------------------------------------------
    @property
    def sim(self) -> Simulation:
        """The simulated plant's MuJoCo simulation, for tests and experiments (the
        controller reads only the robot's measurements)."""
        return self._sim_robot().sim

    @property
    def fbg(self) -> FbgSimulator:
        """The simulated plant's FBG tool (fault injection in tests and scenarios)."""
        return self._sim_robot().fbg

    def _sim_robot(self) -> SimRobot:
        if not isinstance(self.robot, SimRobot):
            raise TypeError(f"this loop drives a {type(self.robot).__name__}, not a simulation")
        return self.robot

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
        """One Omni payload, stamped with the loop's clock; True if accepted."""
        return self.teleop_input.offer(payload, self.clock())

    def offer_liveliness(self, alive: bool, session: str = "") -> None:
        """A bridge token of ``session`` (``""``: a session-less bridge) came or went."""
        self.teleop_input.set_alive(alive, session)

    def offer_scripted(self, alive: bool, session: str) -> None:
        """The scripted-device token of ``session``'s bridge came or went."""
        self.teleop_input.set_scripted(alive, session)

    def apply(self, name: str, args: dict[str, Any]) -> Reply:
        """Apply one validated command now (the tick's thread only)."""
        if self.safety.state == SafetyState.ESTOP and REGISTRY[name].moves:
            return error("E-STOP is active: reset first")
        try:
            return self._appliers[name](args)
        except Exception as e:  # A command must never stop the tick.
            return error(f"{name} failed: {type(e).__name__}: {str(e)[:200]}")

    def push_port(self, delta_world_m: np.ndarray) -> np.ndarray:
        """Experiment hook (sclera-push): move the IK's registered port laterally.

        The robot keeps its RCM at the registered point, so a shifted registration pushes
        the shaft against the real sclerotomy. The push is a motion like any other: the
        safety monitor may refuse it (HALT). Returns the shift applied.
        """
        if np.linalg.norm(self.port_shift + delta_world_m) < np.linalg.norm(self.port_shift):
            applied = np.asarray(delta_world_m, dtype=float)  # Back toward the port: less load.
        else:
            u_tool = -self.arm.site_pose("snake_base")[1][:, 2]
            decision = self.safety.filter_motion(delta_world_m, 0.0, u_world_tool=u_tool)
            applied = decision.dp_world_tip if decision.verdict != "refuse" else np.zeros(3)
        self.port_shift = self.port_shift + applied
        self.ik.rcm_task.p_world_port = self.rcm_policy.rcm_target_world + self.port_shift
        return applied

    def trajectory_done(self, tol_m: float = DONE_TOL_M) -> bool:
        """The queue is at its last point and the simulated tip has reached that point's
        shaped goal (the clamped point when shaping had to clamp it)."""
        return self.trajectory.at_end(self.eye_frame.to_eye(self.arm.tip()[0]), tol_m)

    def set_realtime(self, stats: LoopMsg) -> None:
        """The real-time driver reports rate, real-time factor, lag and misses."""
        self.realtime = stats

    # --- the tick --------------------------------------------------------------------
    def tick(self) -> None:
        times = self.times
        clock = self.stage_clock
        times.begin(clock())
        self._sensing_tick = self._estimate is None or self.tick_count % self._sense_every == 0
        self.light_tick = self._sense_every == 1 or not self._sensing_tick
        if self.io is not None:
            self.io.poll()
        self._drain_commands()
        requested = self._requested_goal()
        self._requested = requested
        times.mark(0, clock())
        estop = self.safety.state == SafetyState.ESTOP
        ik: IkResult | None = None
        if not estop:
            shaped = self._shape(requested)
            self._shaped = shaped
            times.mark(1, clock())
            frame = self.eye_frame
            p_goal = shaped.p_eye
            if self.task.fixture and self.safety.state < SafetyState.HALT:
                p_goal = self.task.fixture_goal(p_goal)  # The guidance fixture: to the vessel.
            ik = self.ik.step(frame.to_world(p_goal), frame.dir_to_world(shaped.dir), self.dt)
            self._ik_result = ik
        else:
            times.mark(1, clock())
        times.mark(2, clock())
        q_new = self.ik.q if ik is not None else self.q_cmd
        qd = (q_new - self.q_cmd) / self.dt
        self.q_cmd = q_new
        self.robot.command(self.q_cmd, qd)
        self.arm.update(self.robot.measure())
        self._truth = self.robot.truth()
        self.t += self.dt
        self.tick_count += 1
        times.mark(3, clock())
        self._sense()
        self._update_rcm_policy()
        times.mark(4, clock())
        self._update_safety(ik)
        if self.task.active or self.records is not None:
            self._true_frame.set_rotation(self._truth.R_eye)
        if self.task.active:
            self._score_task()
        times.mark(5, clock())
        self._teleop_feedback()
        if self.records is not None:
            self.records.append(self._record(ik))
        # A change of the input's health is published at once, not up to 10 ticks later:
        # the operator's page and a watching client see a lost bridge within a tick.
        if self.tick_count % self.config.loop.snapshot_every == 0 or self._input_status.changed:
            if self.trajectory.active:
                self.trajectory.update_done(self.eye_frame.to_eye(self.arm.tip()[0]))
            snap = self._make_snapshot()
            with self._snapshot_lock:
                self._snapshot = snap
            if self.io is not None:
                self.io.publish(snap)
        if self.tick_count % SUMMARY_EVERY == 0:
            self._summary = times.summary()
        times.mark(6, clock())
        times.end(ik.solve_s if ik is not None else 0.0)

    # --- inputs ----------------------------------------------------------------------
    def _current_goal(self) -> tuple[np.ndarray, np.ndarray]:
        """The active goal (hold mode requests it, so the robot stays where it is)."""
        if self._shaped is not None:
            return self._shaped.p_eye, self._shaped.dir
        return self._goal_pose

    def _requested_goal(self) -> tuple[np.ndarray, np.ndarray]:
        # The input stream is watched in every mode: the state (and the page) tell its health
        # whatever the mode; only omni mode steers by it.
        was_ok = self._input_status.state == InputState.OK
        taken = self._watch_input()
        if self.mode == "omni":
            return self._teleop_goal(taken, was_ok)
        if self.mode == "gizmo":
            return self._gizmo_goal
        if self.mode == "trajectory":
            goal = self.trajectory.goal(self._shaped, self.dt)
            return goal if goal is not None else self._current_goal()
        return self._current_goal()

    def _watch_input(self) -> tuple[DeviceSample, float] | None:
        """The newest accepted sample (None: none since the last tick) into the watchdog,
        with the stream's liveliness and round trip; its verdict in ``_input_status``."""
        now = self.clock()
        taken = self.teleop_input.take()
        if taken is not None:
            self.watchdog.on_sample(taken[1])
        self.watchdog.on_liveliness(self.teleop_input.alive)
        self._input_status = self.watchdog.check(now, self.teleop_input.rtt_s(now))
        return taken

    def _teleop_goal(
        self, taken: tuple[DeviceSample, float] | None, was_ok: bool
    ) -> tuple[np.ndarray, np.ndarray]:
        """The goal from the Omni sample ``taken`` (None: none new); ``was_ok``: the input's
        verdict before this tick's was OK."""
        switches = self.teleop_input.switches
        if switches != self._input_switches:
            # Another stream locked (or none): it engages only with a clutch click of its own.
            self._input_switches = switches
            if self.mapper.engaged:
                gone = self.teleop_input.session is None and self.teleop_input.alive is False
                self.mapper.disengage(
                    "Omni lost: its bridge's liveliness token went away (the bridge exited)"
                    if gone
                    else "input stream changed: press and release the clutch"
                )
        status = self._input_status
        if status.state in (InputState.HOLD, InputState.LOST) and was_ok:
            # The stream went stale: stop where the tool is now, never finish the way to a
            # request that nobody is making any more; fresh samples re-anchor the mapping.
            self.mapper.hold()
            self._freeze_at_tip()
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
        # HALT: the safety monitor decides what part of the goal's motion may happen. It
        # works in the world frame (the tool axis, the last tip force); goals are eye-frame,
        # and the eye frame turns with the globe under the adaptive and tracked policies.
        frame = self.eye_frame
        dp = frame.dir_to_world(shaped.p_eye - previous[0])
        u_tool = -self.arm.site_pose("snake_base")[1][:, 2]
        decision = self.safety.filter_motion(dp, float(dp @ u_tool), u_world_tool=u_tool)
        if decision.verdict == "allow":
            return shaped
        p_allowed = previous[0] + frame.dir_to_eye(decision.dp_world_tip)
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
    def _tool_geometry(self, n_contact: np.ndarray | None) -> ToolGeometry:
        """The sensor sets' poses now, from the FBG sites' MuJoCo frames (unchecked: the
        set-up checks the jig, and the rigid shaft keeps its layout), and the port the IK
        holds the shaft through."""
        data, sites = self.arm.data, self._fbg_sites
        return ToolGeometry(
            R_world_sets=data.site_xmat[sites].reshape(3, 3, 3),
            p_world_sets=data.site_xpos[sites],
            p_world_tip=data.site_xpos[self.arm.tip_site].copy(),
            n_world_contact=n_contact,
            p_world_port=self.ik.rcm_task.p_world_port,
        )

    def _shaft_axis(self) -> np.ndarray:
        """Up the shaft (world): the z axis of "1_2"."""
        return self.arm.data.xmat[self.arm.shaft_body, 2::3].copy()

    def _update_rcm_policy(self) -> None:
        """The RCM policy's tick: from this tick's (filtered) sclera force estimate, the RCM
        target and the eye pose estimate the next tick's goals and constraints use."""
        policy = self.rcm_policy
        est = self._estimate
        assert est is not None
        if policy.policy == "registered" and policy.at_rest:
            return  # Nothing moves: the registered pose and port, as set.
        policy.update(
            self.dt,
            f_world_sclera_N=est.f_world_sclera,
            shaft_axis=self._shaft_axis(),
            R_tracked=self.arm.measured.R_eye_tracked,
        )
        self._set_eye_estimate()

    def _set_eye_estimate(self) -> None:
        policy = self.rcm_policy
        self.eye_frame.set_rotation(policy.R_est)
        self.ik.eye_limit.set_eye(self.eye_frame.geometry())
        self.ik.rcm_task.p_world_port = policy.rcm_target_world + self.port_shift

    def _rcm_deviation_mm(self) -> float:
        """The simulated shaft's lateral offset from the RCM target the IK holds, mm; 0
        while the shaft is not through it (the snake in the port), as for the sclera."""
        arm = self.arm
        z = arm.data.xmat[arm.shaft_body, 2::3]
        d = self.ik.rcm_task.p_world_port - arm.data.xpos[arm.shaft_body]
        s = float(d @ z)
        if s <= 0.0:
            return 0.0
        d = d - s * z
        return math.sqrt(float(d @ d)) * 1e3

    def _sense(self) -> None:
        """The tip's eye margin every tick; FBG reading and force estimate every
        ``loop.sense_every`` ticks (the first tick included), held in between."""
        eye = self.eye_frame.geometry()
        p_tip = self.arm.data.site_xpos[self.arm.tip_site]
        rel = p_tip - eye.center_world
        r = math.sqrt(rel.dot(rel))  # np.linalg.norm(rel), bit for bit
        depth = eye.retina_radius - r
        # A tip no further past the port along the shaft than ``ik.port_exempt_m`` is in the
        # sclerotomy's wall, where the retina's sphere means nothing and the RCM governs (as
        # in the IK's eye boundary): no eye margin to alarm on. Without this a retraction in
        # HALT, which may withdraw the tool to the port, raised an alarm that kept the HALT.
        z = self.arm.data.xmat[self.arm.shaft_body, 2::3]  # The shaft points along -z.
        past_port = float((eye.port_world - p_tip).dot(z))
        self._tip_depth = depth if past_port > self.config.ik.port_exempt_m else math.inf
        reading = self.arm.measured.fbg
        if reading is None:  # The interrogator's sample comes every loop.sense_every ticks.
            return
        # The registered retina normal (force direction on the tool) near the surface in
        # front of the tool; near the port the nearest wall is the one it came through.
        in_front = float(rel.dot(p_tip - eye.port_world)) > 0.0  # rel @ (...), bit for bit
        near = in_front and depth < self.config.loop.contact_normal_within_m
        n_contact = eye.inward_normal(p_tip) if near else None
        geometry = self._tool_geometry(n_contact)
        self._estimate = self.force_filter(self.estimator.estimate(reading, geometry))

    def _joint_limit(self) -> tuple[float, str]:
        """Smallest distance to a range end over q1..q5, as a fraction of the range (the
        snake at its ±45° is normal use, not a limit alarm), and, once it is near the warn
        band, which joint and where in its range."""
        q = self.arm.measured.q[:5].tolist()
        nearest, at, joint = math.inf, 0.0, 0
        for i, (x, lo, hi, k) in enumerate(
            zip(q, self._lo5, self._hi5, self._inv_range5, strict=True)
        ):
            f = min(x - lo, hi - x) * k
            if f < nearest:
                nearest, at, joint = f, (x - lo) * k, i
        band = self.safety.config.joint_limit_fraction
        if nearest > band.warn + band.hysteresis:
            return nearest, ""
        return nearest, f"{JOINT_LABELS[joint]} at {100.0 * at:.1f} % of its range"

    def _update_safety(self, ik: IkResult | None) -> None:
        est = self._estimate
        assert est is not None
        margin = self._tip_depth
        input_fault = False
        reason = ""
        now = self.clock()
        if self.mode == "omni" and self.teleop_input.input_alarm(now):
            input_fault, reason = True, f"sustained bad input ({self.teleop_input.last_reject})"
        foreign = self.teleop_input.foreign_warning(now)
        lost = self.mode == "omni" and self._input_status.state == InputState.LOST
        nearest_joint, joint_text = self._joint_limit()
        self.safety.update(
            self.t,
            SafetyInputs(
                tip_force_mN=est.tip_force_mN,
                sclera_force_mN=est.sclera_force_mN,
                estimator_fault=not est.healthy,
                estimator_fault_reason=est.fault_reason,
                low_observability=est.low_observability,
                rcm_error_mm=self._rcm_deviation_mm(),
                eye_margin_mm=margin * 1e3,
                joint_limit_fraction=nearest_joint,
                joint_limit_joint=joint_text,
                ik_guard=ik is not None and not ik.ok,
                ik_guard_reason="" if ik is None or ik.guard is None else ik.guard,
                input_fault=input_fault,
                input_fault_reason=reason,
                foreign_stream=foreign is not None,
                foreign_stream_reason=foreign or "",
                input_lost=lost,
                input_lost_reason=(self._input_status.reason or "") if lost else "",
                f_world_tip=est.f_world_tip,
            ),
        )

    def _score_task(self) -> None:
        truth = self._truth.contact
        latched = self.safety.status.latched
        self.task.update(
            self.t,
            self._true_frame.to_eye(self._truth.p_world_tip),
            tip_force_mN=float(np.linalg.norm(truth.f_world_tip)) * 1e3,
            sclera_force_mN=float(np.linalg.norm(truth.f_world_sclera)) * 1e3,
            latched=tuple((a.name, a.t) for a in latched) if latched else (),
        )

    def _teleop_feedback(self) -> None:
        if self.io is None or self.mode != "omni":
            return
        shaped = self._shaped
        est = self._estimate
        engaged = self.mapper.engaged and self.safety.state != SafetyState.ESTOP
        stale = self._input_status.state != InputState.OK
        if shaped is None or est is None:
            return
        f_tip = est.f_world_tip
        if not all(map(math.isfinite, f_tip.tolist())):
            f_tip = np.zeros(3)
        self._feedback_N = self.feedback.compute(
            requested_p_eye=self._requested[0],
            shaped_p_eye=shaped.target_p_eye,
            # The goals are eye-frame, and so is the force the operator feels: the estimate
            # is world-frame, and the eye frame turns with the globe (adaptive, tracked).
            tip_force_eye_N=self.eye_frame.dir_to_eye(f_tip),
            dt_s=self.dt,
            engaged=engaged,
            stale=stale,
            clutched=self.mapper.clutched,
        )
        self.io.feedback(self._feedback_N, engaged and not stale)

    # --- commands ----------------------------------------------------------------------
    def _drain_commands(self) -> None:
        q = self.commands.queue
        while not q.empty():
            command, ticket = q.get_nowait()
            ticket.set(self._apply_command(command))

    def _apply_command(self, c: Command) -> Reply:
        reply = self.apply(c.name, c.args)
        return {**reply, "dropped": c.dropped} if c.dropped else reply

    def _cmd_estop(self, a: dict[str, Any]) -> Reply:
        reason = a["reason"] or "E-STOP"
        self.safety.estop(f"{reason} (by {a['by']})" if a["by"] else reason)
        return ok()

    def _cmd_reset(self, a: dict[str, Any]) -> Reply:
        self.safety.reset()
        self._reanchor_goal()
        return ok()

    def _cmd_goal(self, a: dict[str, Any]) -> Reply:
        current = self._current_goal()
        d = current[1] if a["dir"] is None else np.array(a["dir"])
        self._set_mode("gizmo")
        self._gizmo_goal = (np.array(a["p_eye_mm"]) * 1e-3, d)
        return ok()

    def _cmd_trajectory(self, a: dict[str, Any]) -> Reply:
        if a.get("path_points") is not None:  # Built off the tick (commands.prepare, bus).
            points, name = a["path_points"], a.get("label") or "points"
        elif a["points"] is not None:
            points = [PathPoint(np.array(p) * 1e-3, np.array(d)) for p, d in a["points"]]
            name = a.get("label") or "points"
        elif a["path"].endswith(".json"):
            return error("path files are read by the command's sender, not in the tick")
        else:
            name = a["path"]
            named = self._named_paths.get(name)
            points = list(named) if named is not None else make_path(name, self.eye)
        self.trajectory.start(name, points)
        self.mode = "trajectory"
        return ok(points=len(points))

    def _cmd_stop_trajectory(self, a: dict[str, Any]) -> Reply:
        self.trajectory.stop()
        if self.mode == "trajectory":
            self.mode = "hold"
        return ok()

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

    def _freeze_at_tip(self) -> None:
        """Make the tool's pose now the active goal (no motion left in the rate limiter)."""
        p, d = self.arm.tip()
        pose = (self.eye_frame.to_eye(p), self.eye_frame.dir_to_eye(d))
        self.shaper.reset(*pose)
        self._goal_pose = pose
        self._shaped = None
        self._gizmo_goal = pose

    def _reanchor_goal(self) -> None:
        """After a reset, hold where the tool is."""
        self._freeze_at_tip()
        self.mode = "hold"

    def _cmd_eye_motion(self, a: dict[str, Any]) -> Reply:
        """Start the motion. A fixed RCM cannot follow a moving eye: under the registered
        policy a moving eye switches it to tracked, unless ``keep_policy``.

        Not to adaptive: a 5° saccade while only the snake is in the port (the README's
        goal 0 0 -3) moves the port 1 mm with no sclera force to adapt to, and the shaft
        entering it then met 260 mN within 0.2 s under either policy, past the 120 mN alarm.
        """
        motion = a["motion"]
        self.robot.start_motion(motion)
        policy = self.rcm_policy
        if motion == "still" or policy.policy != "registered" or a.get("keep_policy"):
            return ok(rcm_policy=policy.policy)
        policy.set_policy("tracked")
        note = (
            "RCM policy registered -> tracked: a fixed RCM cannot follow the moving eye, "
            "it would press the sclera. Choose registered again to keep it."
        )
        self.safety.note(f"eye motion {motion}: {note}")
        return ok(rcm_policy="tracked", note=note)

    def _cmd_rcm_policy(self, a: dict[str, Any]) -> Reply:
        self.rcm_policy.set_policy(a["policy"])
        return ok()

    def _cmd_task_start(self, a: dict[str, Any]) -> Reply:
        if a["fixture"] is not None:
            self.task.fixture = a["fixture"]
        self.task.reset(self.t)
        self.task.active = True
        return ok(vessel=self.task.vessel.name)

    def _cmd_task_stop(self, a: dict[str, Any]) -> Reply:
        self.task.active = False
        return ok(**self.task.summary())

    def _cmd_task_fixture(self, a: dict[str, Any]) -> Reply:
        self.task.fixture = a["on"]
        return ok()

    def _cmd_record_start(self, a: dict[str, Any]) -> Reply:
        recorder = a.get("recorder")
        if recorder is None:
            return error("record/start opens its file in the command's sender, not in the tick")
        if self.recorder is not None:
            threading.Thread(target=recorder.close, name="recorder-close").start()
            return error(f"already recording to {self.recorder.path}")
        self.recorder = recorder
        self.recording_error = None
        return ok(path=str(recorder.path))

    def _cmd_input_switch(self, a: dict[str, Any]) -> Reply:
        failed = self.teleop_input.switch(a["session"])
        if failed is not None:
            return error(failed)
        if self.mapper.engaged:
            self.mapper.disengage("input stream switched: press and release the clutch")
        locked = self.teleop_input.session
        return ok(session=None if locked is None else locked or "-")

    def _cmd_input_engage(self, a: dict[str, Any]) -> Reply:
        if self.mode != "omni":
            return error("not in omni mode: choose omni first")
        if self.mapper.engaged:
            return ok(engaged=True)
        if self.teleop_input.session is None:
            return error("no input stream: start a haptics bridge")
        if not self.teleop_input.scripted:
            return error("the Omni is a real device: press and release its clutch")
        if self.safety.state >= SafetyState.HALT:
            return error(f"{self.safety.state.name}: acknowledge or reset first")
        self._engage_until_s = self.t + ENGAGE_REQUEST_S
        return ok(engaged=False)

    def _cmd_record_stop(self, a: dict[str, Any]) -> Reply:
        if self.recorder is None:
            return error("not recording")
        recorder, self.recorder = self.recorder, None
        # Flushing may take a while: never in the control loop's thread.
        threading.Thread(target=recorder.close, name="recorder-close", daemon=False).start()
        return ok(path=str(recorder.path), written=recorder.count, dropped=recorder.dropped)

    def _recording(self) -> str | None:
        """The recording's path; a recording whose writes failed is stopped here (closed
        off the tick) and its reason kept in ``recording_error``."""
        recorder = self.recorder
        if recorder is None:
            return None
        if recorder.failed is None:
            return str(recorder.path)
        self.recorder = None
        self.recording_error = (
            f"{recorder.path} stopped: {recorder.failed} ({recorder.count} messages written, "
            f"{recorder.dropped} dropped)"
        )
        threading.Thread(target=recorder.close, name="recorder-close", daemon=False).start()
        return None

    # --- outputs ---------------------------------------------------------------------
    def _make_snapshot(self) -> Snapshot:
        p_tip, d_tip = self.arm.tip()
        goal = self._current_goal()
        est = self._estimate
        truth = self._truth.contact
        ik = self._ik_result
        status = self._input_status
        session = self.teleop_input.session
        t50, t99, i50, i99 = self._summary
        traj = self.trajectory
        wanted = (
            self.mode == "omni"
            and not self.mapper.engaged
            and session is not None
            and status.state == InputState.OK
            and self.safety.state < SafetyState.HALT
        )
        return Snapshot(
            t=self.t,
            tick=self.tick_count,
            mode=self.mode,
            engaged=self.mode == "omni" and self.mapper.engaged,
            safety=self.safety.status,
            q=self.arm.measured.q.copy(),
            q_cmd=self.q_cmd.copy(),
            tip_p_eye=self.eye_frame.to_eye(p_tip),
            tip_dir=self.eye_frame.dir_to_eye(d_tip),
            goal_p_eye=np.array(goal[0]),
            goal_dir=np.array(goal[1]),
            requested_p_eye=np.array(self._requested[0]),
            requested_dir=np.array(self._requested[1]),
            shaped=self._shaped,
            tip_force_mN=est.tip_force_mN if est is not None else 0.0,
            sclera_force_mN=est.sclera_force_mN if est is not None else 0.0,
            # np.linalg.norm of a 1-D vector is sqrt(x·x): the same float, without its checks.
            true_tip_force_mN=math.sqrt(truth.f_world_tip.dot(truth.f_world_tip)) * 1e3,
            true_sclera_force_mN=math.sqrt(truth.f_world_sclera.dot(truth.f_world_sclera)) * 1e3,
            f_world_tip=est.f_world_tip if est is not None else np.full(3, math.nan),
            f_world_sclera=est.f_world_sclera if est is not None else np.full(3, math.nan),
            p_world_sclera=truth.p_world_sclera,
            rcm_err_mm=truth.port_offset_m * 1e3,
            retina_dist_mm=self.eye.retina_depth(p_tip) * 1e3,
            ik_guard=None if ik is None else ik.guard,
            input_source=self.mode,
            input_age_ms=None if status.input_age_s is None else status.input_age_s * 1e3,
            input_rejected=self.teleop_input.rejected(),
            input_state=status.state.value,
            bridge_alive=self.teleop_input.alive,
            input_rtt_ms=None if status.rtt_s is None else status.rtt_s * 1e3,
            input_session=None if session is None else session or "-",
            input_foreign=self.teleop_input.foreign,
            input_missed=self.teleop_input.missed,
            input_shed=self.teleop_input.shed,
            input_disengaged=(
                self.mapper.disengage_reason
                if self.mode == "omni" and not self.mapper.engaged
                else None
            ),
            input_clutch_wanted=wanted,
            input_scripted=self.teleop_input.scripted,
            input_engage_requested=wanted and self.t < self._engage_until_s,
            stats=msgspec.structs.replace(
                self.realtime, tick_ms_p50=t50, tick_ms_p99=t99, ik_ms_p50=i50, ik_ms_p99=i99
            ),
            trajectory=traj.name,
            trajectory_phase=traj.phase,
            trajectory_progress=traj.progress,
            trajectory_index=traj.index,
            trajectory_count=len(traj.points),
            recording=self._recording(),
            recording_error=self.recording_error,
            max_speed_mm_s=self.shaper.max_speed_mm_s,
            motion_scale=self.mapper.motion_scale,
            feedback_N=self._feedback_N.copy(),
            eye_R=self._truth.R_eye,
            eye_R_est=self.rcm_policy.R_est.copy(),
            eye_motion=self.robot.motion,
            rcm_policy=self.rcm_policy.policy,
            rcm_offset_m=self.rcm_policy.offset_m.copy(),
            task=self.task.summary() if self.task.active or self.task.n else None,
            task_active=self.task.active,
            task_lateral_now_m=self.task.lateral_now,
            task_height_now_m=self.task.height_now,
        )

    def _record(self, ik: IkResult | None) -> TickRecord:
        p_tip, d_tip = self.arm.tip()
        shaped = self._shaped
        assert shaped is not None or ik is None
        truth = self._truth.contact
        goal = self._current_goal()
        est = self._estimate
        assert est is not None
        mods = shaped.modifications if shaped is not None else ()
        geometric = [m for m in mods if m not in ("rate_limited", "slow_zone", "lens_path")]
        tick_s = (self.stage_clock() - int(self.times._row[0])) * 1e-9
        return TickRecord(
            t=self.t,
            requested_p_eye=np.array(self._requested[0]),
            goal_p_eye=np.array(goal[0]),
            goal_dir=np.array(goal[1]),
            tip_p_eye=self.eye_frame.to_eye(p_tip),
            tip_dir=self.eye_frame.dir_to_eye(d_tip),
            q=self.arm.measured.q.copy(),
            q_cmd=self.q_cmd.copy(),
            ik_s=ik.solve_s if ik is not None else 0.0,
            tick_s=tick_s,
            ik_ok=ik.ok if ik is not None else True,
            shaped=bool(geometric),
            rcm_err_m=truth.port_offset_m,
            retina_depth_m=self.eye.retina_depth(p_tip),
            min_snake_depth_m=ik.min_retina_depth_m if ik is not None else math.inf,
            truth=truth,
            estimate=est,
            safety_state=self.safety.state.name,
            trajectory_index=self.trajectory.index,
            fbg_II_to_sclera_m=math.nan
            if truth.p_world_sclera is None
            else float(np.linalg.norm(self.arm.site_pose("fbg_II")[0] - truth.p_world_sclera)),
            requested_dir=np.array(self._requested[1]),
            shaping=shaped,
            ik_guard=None if ik is None else ik.guard,
            mode=self.mode,
            engaged=self.mode == "omni" and self.mapper.engaged,
            input_state=self._input_status.state.value,
            eye_R=self._true_frame.R.copy(),
            eye_R_est=self.rcm_policy.R_est.copy(),
            rcm_target_world=self.ik.rcm_task.p_world_port.copy(),
        )
