"""One arm's controller: goal source → shaping → IK, then estimation → RCM policy → safety.

The tick calls its stages on both sides of the robot's step, since the robot moves
between them (the loop stamps each stage's time):

    request(now); shape(); solve()      → q_cmd, q̇_cmd  (goal source, shaping, the IK's QP)
    robot.command(q_cmd, q̇_cmd); m = robot.measure()
    measure(m); sense(); monitor(t, now)                 (FK of m, forces, RCM policy, safety)

It sees the robot only through its measurements (``server/control/robot_interface.py``),
and the plant's ground truth never reaches it. A second arm is a second instance.
"""

from __future__ import annotations

import math

import numpy as np

from server.config import ServerConfig
from server.control.arm_kinematics import ArmKinematics
from server.control.arm_sensing import ArmSensing
from server.control.input_stream import TeleopInput
from server.control.rcm_policy import RcmPolicy
from server.control.robot_interface import Measurements
from server.control.trajectory import DONE_TOL_M, TrajectoryFollower
from server.control.vessel_task import VesselTask, default_vessel
from server.ik import GoalShaper, IkResult, InvalidGoal, ShapedGoal, TipIK
from server.model.eye import EyeFrame, EyeGeometry
from server.safety import SafetyInputs, SafetyMonitor, SafetyState
from server.sensing import ForceEstimate
from server.teleop.feedback import ForceFeedback
from server.teleop.mapping import GoalPose, TeleopMapper
from server.teleop.validation import DeviceSample
from server.teleop.watchdog import InputState, InputWatchdog

Pose = tuple[np.ndarray, np.ndarray]
"""A goal: position (eye frame, m) and pointing direction (eye frame, unit)."""


class ArmController:
    """Goal source, shaping, IK, estimation, RCM policy and safety of one arm."""

    def __init__(self, config: ServerConfig, eye: EyeGeometry, measured: Measurements):
        """``measured``: the arm's robot's measurements now."""
        self.config = config
        self.dt = 1.0 / config.loop.rate_hz
        self.eye = eye
        # Stage joints stop short of the monitor's joint-limit alarm band; the snake's ±45°
        # is normal use, which the monitor does not watch.
        keep = config.safety.joint_keepout_fraction
        self.ik = TipIK(config.robot, config.ik, eye, joint_margin=np.array([keep] * 5 + [0.0] * 2))
        self.shaper = GoalShaper(eye, config.ik.shaping)
        self.eye_frame = EyeFrame(eye)
        """The eye frame at the pose the controller believes (the RCM policy's estimate):
        goals map through it into the world and the IK's eye constraints sit at it."""
        self.rcm_policy = RcmPolicy(eye, config.rcm)
        self.task = VesselTask(default_vessel(eye, config.task.vessel_path), eye, config.task)
        self.safety = SafetyMonitor(config.safety)
        self.teleop_input = TeleopInput(config.teleop.validation)
        self.mapper = TeleopMapper(config.teleop.mapping, config.teleop.tremor_filter)
        self.watchdog = InputWatchdog(config.teleop.watchdog)
        self.feedback = ForceFeedback(
            config.teleop.feedback, R_eye_device=config.teleop.mapping.R_eye_device
        )
        self.trajectory = TrajectoryFollower()
        self.kin = ArmKinematics(self.ik.model, measured)
        """The tool's poses at the measured joints: the controller's view of the robot."""
        self.sensing = ArmSensing(config, self.kin, self.dt)

    def reset(self, q0: np.ndarray, measured: Measurements, now: float) -> None:
        """Hold where the measured tool is (the robot was reset to ``q0``), with every stage
        at rest."""
        self.engage_until_s = -1.0
        self.mode = "hold"
        self.kin.update(measured)
        self.rcm_policy.reset()
        self.port_shift = np.zeros(3)
        self._set_eye_estimate()
        self.ik.reset(q0)
        self.q_cmd = q0.copy()
        self.qd_cmd = np.zeros_like(q0)
        p, d = self.kin.tip()
        self._goal_pose = (self.eye_frame.to_eye(p), self.eye_frame.dir_to_eye(d))
        self.shaper.reset(*self._goal_pose)
        self.gizmo_goal = self._goal_pose
        self.requested = self._goal_pose
        self.trajectory.stop()
        self.shaped: ShapedGoal | None = None
        self.ik_result: IkResult | None = None
        """The newest IK result (kept through an E-STOP, for the state)."""
        self._moving = True
        """This tick's shaping ran (not E-STOP): ``solve`` solves toward it."""
        self.ik_tick: IkResult | None = None
        """This tick's IK result (None: the tick solved none, E-STOP)."""
        self.sensing.reset()
        self.feedback_N = np.zeros(3)
        self.input_status = self.watchdog.check(now)
        self._input_switches = self.teleop_input.switches

    @property
    def estimate(self) -> ForceEstimate | None:
        """The newest force estimate (None before the first sensing tick)."""
        return self.sensing.estimate

    # --- the tick's two halves ----------------------------------------------------------
    def request(self, now: float) -> None:
        """The goal source's request for this tick (``requested``)."""
        self.requested = self._requested_goal(now)

    def shape(self) -> None:
        """Shape the request into this tick's goal (``shaped``); nothing in E-STOP, where
        nothing moves."""
        self._moving = self.safety.state != SafetyState.ESTOP
        if self._moving:
            self.shaped = self._shape(self.requested)

    def solve(self) -> IkResult | None:
        """Solve the IK toward the shaped goal (None in E-STOP). ``q_cmd`` and ``qd_cmd``
        are the command."""
        ik: IkResult | None = None
        if self._moving:
            shaped = self.shaped
            assert shaped is not None
            frame = self.eye_frame
            p_goal = shaped.p_eye
            if self.task.fixture and self.safety.state < SafetyState.HALT:
                p_goal = self.task.fixture_goal(p_goal)  # The guidance fixture: to the vessel.
            ik = self.ik.step(frame.to_world(p_goal), frame.dir_to_world(shaped.dir), self.dt)
            self.ik_result = ik
        self.ik_tick = ik
        q_new = self.ik.q if ik is not None else self.q_cmd
        self.qd_cmd = (q_new - self.q_cmd) / self.dt
        self.q_cmd = q_new
        return ik

    def measure(self, measured: Measurements) -> None:
        """The tool's pose at the joints the robot measured after the command."""
        self.kin.update(measured)

    def sense(self) -> None:
        """Forces and margins, then the RCM policy's estimate for the next tick."""
        self.sensing.sense(self.eye_frame, self.ik.rcm_task.p_world_port)
        self._update_rcm_policy()

    # --- inputs ----------------------------------------------------------------------
    def current_goal(self) -> Pose:
        """The active goal (hold mode requests it, so the robot stays where it is)."""
        if self.shaped is not None:
            return self.shaped.p_eye, self.shaped.dir
        return self._goal_pose

    def _requested_goal(self, now: float) -> Pose:
        # The input stream is watched in every mode: the state (and the page) tell its health
        # whatever the mode; only omni mode steers by it.
        was_ok = self.input_status.state == InputState.OK
        taken = self._watch_input(now)
        if self.mode == "omni":
            return self._teleop_goal(taken, was_ok)
        if self.mode == "gizmo":
            return self.gizmo_goal
        if self.mode == "trajectory":
            goal = self.trajectory.goal(self.shaped, self.dt)
            return goal if goal is not None else self.current_goal()
        return self.current_goal()

    def _watch_input(self, now: float) -> tuple[DeviceSample, float] | None:
        """The newest accepted sample (None: none since the last tick) into the watchdog,
        with the stream's liveliness and round trip; its verdict in ``input_status``."""
        taken = self.teleop_input.take()
        if taken is not None:
            self.watchdog.on_sample(taken[1])
        self.watchdog.on_liveliness(self.teleop_input.alive)
        self.input_status = self.watchdog.check(now, self.teleop_input.rtt_s(now))
        return taken

    def _teleop_goal(self, taken: tuple[DeviceSample, float] | None, was_ok: bool) -> Pose:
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
        status = self.input_status
        if status.state in (InputState.HOLD, InputState.LOST) and was_ok:
            # The stream went stale: stop where the tool is now, never finish the way to a
            # request that nobody is making any more; fresh samples re-anchor the mapping.
            self.mapper.hold()
            self.freeze_at_tip()
        if status.state == InputState.LOST and self.mapper.engaged:
            self.mapper.disengage(status.reason or "input lost")
        current = self.current_goal()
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
    def _shape(self, requested: Pose) -> ShapedGoal:
        previous = self.current_goal()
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
        u_tool = self.tool_axis()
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

    def tool_axis(self) -> np.ndarray:
        """Down the tool (world): minus the snake base's z axis."""
        return -self.kin.site_pose("snake_base")[1][:, 2]

    # --- estimation ------------------------------------------------------------------
    def _update_rcm_policy(self) -> None:
        """The RCM policy's tick: from this tick's (filtered) sclera force estimate, the RCM
        target and the eye pose estimate the next tick's goals and constraints use."""
        policy = self.rcm_policy
        est = self.sensing.estimate
        assert est is not None
        if policy.policy == "registered" and policy.at_rest:
            return  # Nothing moves: the registered pose and port, as set.
        policy.update(
            self.dt,
            f_world_sclera_N=est.f_world_sclera,
            shaft_axis=self.sensing.shaft_axis(),
            R_tracked=self.kin.measured.R_eye_tracked,
        )
        self._set_eye_estimate()

    def _set_eye_estimate(self) -> None:
        policy = self.rcm_policy
        self.eye_frame.set_rotation(policy.R_est)
        self.ik.eye_limit.set_eye(self.eye_frame.geometry())
        self.ik.rcm_task.p_world_port = policy.rcm_target_world + self.port_shift

    def push_port(self, delta_world_m: np.ndarray) -> np.ndarray:
        """Experiment hook (sclera-push): move the IK's registered port laterally.

        The robot keeps its RCM at the registered point, so a shifted registration pushes
        the shaft against the real sclerotomy. The push is a motion like any other: the
        safety monitor may refuse it (HALT). Returns the shift applied.
        """
        if np.linalg.norm(self.port_shift + delta_world_m) < np.linalg.norm(self.port_shift):
            applied = np.asarray(delta_world_m, dtype=float)  # Back toward the port: less load.
        else:
            decision = self.safety.filter_motion(delta_world_m, 0.0, u_world_tool=self.tool_axis())
            applied = decision.dp_world_tip if decision.verdict != "refuse" else np.zeros(3)
        self.port_shift = self.port_shift + applied
        self.ik.rcm_task.p_world_port = self.rcm_policy.rcm_target_world + self.port_shift
        return applied

    # --- safety and feedback ---------------------------------------------------------
    def monitor(self, t: float, now: float) -> None:
        """The safety monitor's tick on this tick's estimates and margins."""
        est = self.sensing.estimate
        assert est is not None
        ik = self.ik_tick
        teleop = self.teleop_input
        input_fault = False
        reason = ""
        if self.mode == "omni" and teleop.input_alarm(now):
            input_fault, reason = True, f"sustained bad input ({teleop.last_reject})"
        foreign = teleop.foreign_warning(now)
        lost = self.mode == "omni" and self.input_status.state == InputState.LOST
        band = self.safety.config.joint_limit_fraction
        nearest_joint, joint_text = self.sensing.joint_limit(band.warn + band.hysteresis)
        self.safety.update(
            t,
            SafetyInputs(
                tip_force_mN=est.tip_force_mN,
                sclera_force_mN=est.sclera_force_mN,
                estimator_fault=not est.healthy,
                estimator_fault_reason=est.fault_reason,
                low_observability=est.low_observability,
                rcm_error_mm=self.sensing.rcm_deviation_mm(self.ik.rcm_task.p_world_port),
                eye_margin_mm=self.sensing.tip_depth * 1e3,
                joint_limit_fraction=nearest_joint,
                joint_limit_joint=joint_text,
                ik_guard=ik is not None and not ik.ok,
                ik_guard_reason="" if ik is None or ik.guard is None else ik.guard,
                input_fault=input_fault,
                input_fault_reason=reason,
                foreign_stream=foreign is not None,
                foreign_stream_reason=foreign or "",
                input_lost=lost,
                input_lost_reason=(self.input_status.reason or "") if lost else "",
                f_world_tip=est.f_world_tip,
            ),
        )

    def haptic_feedback(self) -> tuple[np.ndarray, bool] | None:
        """Omni mode: the force the operator feels (N, device frame) and whether it is to
        be rendered (engaged, fresh input); None outside omni mode."""
        if self.mode != "omni":
            return None
        shaped = self.shaped
        est = self.sensing.estimate
        engaged = self.mapper.engaged and self.safety.state != SafetyState.ESTOP
        stale = self.input_status.state != InputState.OK
        if shaped is None or est is None:
            return None
        f_tip = est.f_world_tip
        if not all(map(math.isfinite, f_tip.tolist())):
            f_tip = np.zeros(3)
        self.feedback_N = self.feedback.compute(
            requested_p_eye=self.requested[0],
            shaped_p_eye=shaped.target_p_eye,
            # The goals are eye-frame, and so is the force the operator feels: the estimate
            # is world-frame, and the eye frame turns with the globe (adaptive, tracked).
            tip_force_eye_N=self.eye_frame.dir_to_eye(f_tip),
            dt_s=self.dt,
            engaged=engaged,
            stale=stale,
            clutched=self.mapper.clutched,
        )
        return self.feedback_N, engaged and not stale

    # --- modes -----------------------------------------------------------------------
    def set_mode(self, mode: str) -> None:
        if mode == self.mode:
            return
        current = self.current_goal()
        if mode == "gizmo":
            self.gizmo_goal = current
        if mode == "omni":
            self.mapper.disengage("mode changed: press and release the clutch to engage")
        if self.mode == "omni":
            self.mapper.disengage("left Omni mode")
        self.mode = mode

    def freeze_at_tip(self) -> None:
        """Make the tool's pose now the active goal (no motion left in the rate limiter)."""
        p, d = self.kin.tip()
        pose = (self.eye_frame.to_eye(p), self.eye_frame.dir_to_eye(d))
        self.shaper.reset(*pose)
        self._goal_pose = pose
        self.shaped = None
        self.gizmo_goal = pose

    def tip_eye(self) -> Pose:
        """The measured tip's position and direction in the believed eye frame."""
        p, d = self.kin.tip()
        return self.eye_frame.to_eye(p), self.eye_frame.dir_to_eye(d)

    def trajectory_done(self, tol_m: float = DONE_TOL_M) -> bool:
        """The queue is at its last point and the measured tip has reached that point's
        shaped goal (the clamped point when shaping had to clamp it)."""
        return self.trajectory.at_end(self.eye_frame.to_eye(self.kin.tip()[0]), tol_m)


__all__ = ["ArmController", "Pose"]
