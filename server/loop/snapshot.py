"""What the loop shows of itself: immutable snapshots, per-tick records, the wire state.

``Snapshot`` is the in-process view (numpy arrays, SI units) that tests and the evaluation
read; ``to_state`` turns one into the typed ``sher/state`` message of
:mod:`server.protocol.state` (mm, mN, JSON-ready) that every other process reads.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import msgspec
import mujoco
import numpy as np

from server.ik import ShapedGoal
from server.plant.tissue import ContactTruth
from server.protocol.state import (
    STATE_VERSION,
    Alarm,
    EyeMsg,
    ForcesMsg,
    GoalMsg,
    InputMsg,
    LoopMsg,
    SafetyEventMsg,
    SafetyMsg,
    State,
    TaskMsg,
    TipMsg,
    TrajectoryMsg,
)
from server.safety import SafetyEvent, SafetyStatus
from server.sensing import ForceEstimate

EVENTS_IN_STATE = 8
"""Newest safety events carried in each state message (a reader keeps the last seq)."""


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
    requested_dir: np.ndarray | None = None
    shaping: ShapedGoal | None = None
    """This tick's goal shaping: requested, shaped (clamped) and active goal, modifications."""
    ik_guard: str | None = None
    mode: str = ""
    engaged: bool = False
    input_state: str = ""
    eye_R: np.ndarray | None = None
    """The globe's true rotation from its registered pose (world, about its centre)."""
    eye_R_est: np.ndarray | None = None
    """The rotation the RCM policy believes (what goals and eye constraints used)."""
    rcm_target_world: np.ndarray | None = None


IDLE_LOOP = LoopMsg(
    rate_hz=0.0,
    realtime_factor=0.0,
    lag_ms=0.0,
    tick_ms_p50=0.0,
    tick_ms_p99=0.0,
    ik_ms_p50=0.0,
    ik_ms_p99=0.0,
    deadline_misses=0,
    dropped_ticks=0,
    rt_sched=False,
)
"""The loop's timing before a real-time driver reports (headless: stays so)."""


@dataclass(frozen=True)
class Snapshot:
    """Immutable state, taken every ``loop.snapshot_every`` ticks."""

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
    shaped: ShapedGoal | None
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
    stats: LoopMsg
    trajectory: str | None
    trajectory_phase: str
    trajectory_progress: float
    trajectory_index: int
    trajectory_count: int
    recording: str | None
    max_speed_mm_s: float
    motion_scale: float
    feedback_N: np.ndarray
    input_rtt_ms: float | None = None
    """Force -> pose round trip (v2 bridges, omni mode), ms."""
    input_session: str | None = None
    """The locked input stream (``"-"``: session-less), None when none is locked."""
    input_foreign: int = 0
    input_missed: int = 0
    input_shed: int = 0
    input_disengaged: str | None = None
    input_clutch_wanted: bool = False
    input_scripted: bool = False
    input_engage_requested: bool = False
    """Pose payloads of other streams, ignored."""
    eye_R: np.ndarray | None = None
    """The globe's true rotation from its registered pose (world, about its centre)."""
    eye_R_est: np.ndarray | None = None
    eye_motion: str = "still"
    rcm_policy: str = "registered"
    rcm_offset_m: np.ndarray | None = None
    task: dict | None = None
    """The vessel task's score (``VesselTask.summary``) once it has scored a tick."""
    task_active: bool = False
    task_lateral_now_m: float = math.nan
    task_height_now_m: float = math.nan
    recording_error: str | None = None
    """Why the last recording stopped by itself (``State.recording_error``)."""

    @property
    def modifications(self) -> tuple[str, ...]:
        return self.shaped.modifications if self.shaped is not None else ()

    @property
    def rate_hz(self) -> float:
        return self.stats.rate_hz

    @property
    def deadline_misses(self) -> int:
        return self.stats.deadline_misses


def _v3(v: np.ndarray, scale: float = 1.0) -> tuple[float, float, float]:
    a, b, c = v.tolist()
    return (a * scale, b * scale, c * scale)


def _opt(x: float) -> float | None:
    return x if math.isfinite(x) else None


def _opt3(v: np.ndarray, scale: float) -> tuple[float | None, float | None, float | None]:
    a, b, c = v.tolist()
    return (_opt(a * scale), _opt(b * scale), _opt(c * scale))


def _event(e: SafetyEvent) -> SafetyEventMsg:
    return SafetyEventMsg(
        seq=e.seq,
        t=e.t,
        from_state=e.from_state.name,
        to_state=e.to_state.name,
        cause=e.cause,
        values={k: _opt(v) for k, v in e.values.items()},
    )


def event_dict(e: SafetyEvent) -> dict:
    """One safety event as JSON-ready data (the wire's field names)."""
    return msgspec.to_builtins(_event(e))


def to_state(s: Snapshot) -> State:
    """The ``sher/state`` message of one snapshot (schema in ``server/protocol/state.py``)."""
    safety = s.safety
    events = safety.events[-EVENTS_IN_STATE:]
    shaped = s.shaped
    target = shaped.target_p_eye if shaped is not None else s.goal_p_eye
    return State(
        v=STATE_VERSION,
        t=s.t,
        tick=s.tick,
        mode=s.mode,
        engaged=s.engaged,
        safety=SafetyMsg(
            state=safety.state.name,
            alarms=tuple(Alarm(a.name, a.message) for a in safety.alarms),
            warnings=tuple(Alarm(w.name, w.message) for w in safety.warnings),
            latched=tuple(Alarm(a.name, a.message) for a in safety.latched),
            events=tuple(_event(e) for e in events),
            event_seq=events[-1].seq if events else 0,
        ),
        q=tuple(s.q.tolist()),
        q_cmd=tuple(s.q_cmd.tolist()),
        tip=TipMsg(_v3(s.tip_p_eye, 1e3), _v3(s.tip_dir)),
        goal=GoalMsg(
            p_eye_mm=_v3(s.goal_p_eye, 1e3),
            dir=_v3(s.goal_dir),
            target_p_eye_mm=_v3(target, 1e3),
            requested_p_eye_mm=_v3(s.requested_p_eye, 1e3),
            requested_dir=_v3(s.requested_dir),
            modifications=s.modifications,
            speed_cap_mm_s=shaped.speed_cap_mm_s if shaped is not None else s.max_speed_mm_s,
        ),
        forces=ForcesMsg(
            tip_mN=_opt(s.tip_force_mN),
            sclera_mN=_opt(s.sclera_force_mN),
            true_tip_mN=s.true_tip_force_mN,
            true_sclera_mN=s.true_sclera_force_mN,
            f_world_tip_mN=_opt3(s.f_world_tip, 1e3),
            f_world_sclera_mN=_opt3(s.f_world_sclera, 1e3),
            p_world_sclera_mm=None if s.p_world_sclera is None else _v3(s.p_world_sclera, 1e3),
        ),
        rcm_err_mm=s.rcm_err_mm,
        retina_dist_mm=s.retina_dist_mm,
        ik_guard=s.ik_guard,
        input=InputMsg(
            source=s.input_source,
            age_ms=s.input_age_ms,
            rejected=s.input_rejected,
            state=s.input_state,
            bridge_alive=s.bridge_alive,
            rtt_ms=s.input_rtt_ms,
            session=s.input_session,
            foreign=s.input_foreign,
            missed=s.input_missed,
            shed=s.input_shed,
            disengaged=s.input_disengaged,
            clutch_wanted=s.input_clutch_wanted,
            scripted=s.input_scripted,
            engage_requested=s.input_engage_requested,
        ),
        loop=s.stats,
        trajectory=TrajectoryMsg(
            name=s.trajectory,
            phase=s.trajectory_phase,
            progress=s.trajectory_progress,
            index=s.trajectory_index,
            count=s.trajectory_count,
        ),
        recording=s.recording,
        max_speed_mm_s=s.max_speed_mm_s,
        motion_scale=s.motion_scale,
        feedback_N=_v3(s.feedback_N),
        eye=_eye_msg(s),
        task=_task_msg(s),
        recording_error=s.recording_error,
    )


def _quat(R: np.ndarray | None) -> tuple[float, float, float, float]:
    if R is None:
        return (1.0, 0.0, 0.0, 0.0)
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R).reshape(9))
    w, x, y, z = q.tolist()
    return (w, x, y, z)


def _angle_deg(R: np.ndarray | None) -> float:
    if R is None:
        return 0.0
    return math.degrees(math.acos(max(-1.0, min(1.0, 0.5 * (float(np.trace(R)) - 1.0)))))


def _eye_msg(s: Snapshot) -> EyeMsg:
    return EyeMsg(
        quat=_quat(s.eye_R),
        est_quat=_quat(s.eye_R_est),
        angle_deg=_angle_deg(s.eye_R),
        est_angle_deg=_angle_deg(s.eye_R_est),
        motion=s.eye_motion,
        rcm_policy=s.rcm_policy,
        rcm_offset_mm=(0.0, 0.0, 0.0) if s.rcm_offset_m is None else _v3(s.rcm_offset_m, 1e3),
    )


def _task_msg(s: Snapshot) -> TaskMsg | None:
    t = s.task
    if t is None:
        return None
    return TaskMsg(
        active=s.task_active,
        vessel=t["vessel"],
        fixture=t["fixture"],
        lateral_mm=_opt(s.task_lateral_now_m * 1e3),
        height_mm=_opt(s.task_height_now_m * 1e3),
        lateral_mean_mm=t["lateral_mean_mm"],
        lateral_max_mm=t["lateral_max_mm"],
        height_mean_mm=t["height_mean_mm"],
        progress=t["progress"],
        elapsed_s=t["duration_s"],
        peak_tip_force_mN=t["peak_tip_force_mN"],
        peak_sclera_force_mN=t["peak_sclera_force_mN"],
        alarms=t["alarms"],
    )
