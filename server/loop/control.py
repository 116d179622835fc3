"""The control loop: the only owner of robot state, and the tick's pipeline.

One tick, for each arm (one today; the pipeline is written for a list):

    bus.poll() → commands → arm.request → arm.shape → arm.solve (IK) → robot.command →
    robot.measure → arm.measure → arm.sense → arm.monitor → feedback → record → publish

The arm's controller (``server/control/arm.py``) sees its robot only through the
measurements; the plant's ``truth()`` feeds records, scores and the state, never a
decision. Time is injected: the same loop runs headless (``step(n)``, simulated time,
deterministic) or under ``RealtimeDriver`` (the wall clock, one thread).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from server.app.command_service import CommandApi, Reply
from server.config import ServerConfig
from server.control.arm import ArmController
from server.control.paths import make_path
from server.loop.appliers import apply_command, drain_commands
from server.loop.loop_io import LoopIO
from server.loop.outputs import make_record, make_snapshot, score_task
from server.loop.snapshot import IDLE_LOOP, Snapshot, TickRecord
from server.loop.stats import SUMMARY_EVERY, SUMMARY_PHASE, TickTimes
from server.model.eye import EyeFrame, register_eye
from server.plant.fbg import FbgSimulator
from server.plant.lab import lab_calibration
from server.plant.robot import Plant, PlantTruth, SimRobot
from server.plant.sim import Simulation
from server.protocol.commands import PATH_NAMES
from server.protocol.state import LoopMsg


class ControlLoop:
    """Owns the plant (a ``Robot``), its arm's controller, the command queue and outputs."""

    def __init__(self, config: ServerConfig | None = None, *, robot: Plant | None = None):
        """``robot``: the plant to drive (default: the simulated one, ``SimRobot``)."""
        self.config = config = config or ServerConfig()
        self.dt = 1.0 / config.loop.rate_hz
        self.eye = register_eye(config.robot)
        self.named_paths = {name: make_path(name, self.eye) for name in PATH_NAMES}
        """The named paths (eye frame), built once: one built in a tick cost it 1-3 ms."""
        self.robot: Plant = robot if robot is not None else SimRobot.from_config(config, self.eye)
        self.arms = [ArmController(config, self.eye, self.robot.measure())]
        """The arms' controllers (one today, driving ``robot``)."""
        self.true_frame = EyeFrame(self.eye)
        """The eye frame at the globe's true pose (scores and records: ground truth)."""
        self.commands = CommandApi(config.files)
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
        self.light_tick = True
        """This tick reads no sensors (or every tick does): the bus's 500 Hz work goes in it."""
        self.summary = (0.0, 0.0, 0.0, 0.0)
        self._snapshot_lock = threading.Lock()
        for arm in self.arms:  # Calibrate each FBG tool in a jig, then tare it at rest.
            port = arm.ik.rcm_task.p_world_port
            jig = arm.sensing.tool_geometry(None, port).checked()
            calibration = lab_calibration(FbgSimulator(config.fbg), jig)
            arm.sensing.calibrate(calibration, self.robot.tare(config.loop.tare_samples))
        self.reset_state()

    @property
    def arm(self) -> ArmController:
        """The first (today the only) arm's controller."""
        return self.arms[0]

    def reset_state(self) -> None:
        self.t = 0.0
        self.tick_count = 0
        q0 = np.zeros(7)
        self.robot.reset(q0)
        for arm in self.arms:
            arm.reset(q0, self.robot.measure(), self.clock())
        self.truth: PlantTruth = self.robot.truth()
        self._snapshot = make_snapshot(self)

    # --- public ------------------------------------------------------------------------
    @property
    def sim(self) -> Simulation:
        """The simulated plant's MuJoCo simulation (tests and experiments; not control)."""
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
        return self.arm.teleop_input.offer(payload, self.clock())

    def offer_liveliness(self, alive: bool, session: str = "") -> None:
        """A bridge token of ``session`` (``""``: a session-less bridge) came or went."""
        self.arm.teleop_input.set_alive(alive, session)

    def offer_scripted(self, alive: bool, session: str) -> None:
        """The scripted-device token of ``session``'s bridge came or went."""
        self.arm.teleop_input.set_scripted(alive, session)

    def apply(self, name: str, args: dict[str, Any]) -> Reply:
        """Apply one validated command now (the tick's thread only)."""
        return apply_command(self, name, args)

    def set_realtime(self, stats: LoopMsg) -> None:
        """The real-time driver reports rate, real-time factor, lag and misses."""
        self.realtime = stats

    # --- the tick --------------------------------------------------------------------
    def tick(self) -> None:
        times, clock, arms = self.times, self.stage_clock, self.arms
        times.begin(clock())
        every = self.arm.sensing.every
        sensing = self.arm.estimate is None or self.tick_count % every == 0
        self.light_tick = every == 1 or not sensing
        if self.io is not None:
            self.io.poll()
        drain_commands(self)
        now = self.clock()
        for arm in arms:
            arm.request(now)
        times.mark(0, clock())
        for arm in arms:
            arm.shape()
        times.mark(1, clock())
        ik = [arm.solve() for arm in arms]
        times.mark(2, clock())
        self.robot.command(self.arm.q_cmd, self.arm.qd_cmd)
        measured = self.robot.measure()
        for arm in arms:
            arm.measure(measured)
        self.truth = self.robot.truth()
        self.t += self.dt
        self.tick_count += 1
        times.mark(3, clock())
        for arm in arms:
            arm.sense()
        times.mark(4, clock())
        now = self.clock()
        for arm in arms:
            arm.monitor(self.t, now)
        score_task(self)
        times.mark(5, clock())
        if self.io is not None:
            for arm in arms:
                if (force := arm.haptic_feedback()) is not None:
                    self.io.feedback(*force)
        if self.records is not None:
            self.records.append(make_record(self))
        # A change of the input's health is published at once: a lost bridge shows in a tick.
        changed = any(arm.input_status.changed for arm in arms)
        if self.tick_count % self.config.loop.snapshot_every == 0 or changed:
            for arm in arms:
                if arm.trajectory.active:
                    arm.trajectory.update_done(arm.tip_eye()[0])
            snap = make_snapshot(self)
            with self._snapshot_lock:
                self._snapshot = snap
            if self.io is not None:
                self.io.publish(snap)
        if self.tick_count % SUMMARY_EVERY == SUMMARY_PHASE:
            self.summary = times.summary()
        times.mark(6, clock())
        times.end(ik[0].solve_s if ik[0] is not None else 0.0)


__all__ = ["ControlLoop", "LoopIO"]
