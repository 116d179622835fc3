"""The tick's outputs: the ``Snapshot`` everyone reads, and the per-tick ``TickRecord`` of an
evaluation (the controller's stages' results beside the plant's truth)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import msgspec
import numpy as np

from server.loop.appliers import check_recording
from server.loop.snapshot import Snapshot, TickRecord
from server.safety import SafetyState
from server.teleop.watchdog import InputState

if TYPE_CHECKING:
    from server.loop.control import ControlLoop

GEOMETRIC_SKIP = ("rate_limited", "slow_zone", "lens_path")
"""Shaping modifications that only slow a goal: a record's ``shaped`` leaves them out."""


def make_snapshot(loop: ControlLoop) -> Snapshot:
    """The state now: arm 0's stages, the plant's truth, the loop's timing."""
    arm = loop.arm
    p_tip, d_tip = arm.kin.tip()
    goal = arm.current_goal()
    est = arm.estimate
    truth = loop.truth.contact
    ik = arm.ik_result
    status = arm.input_status
    teleop = arm.teleop_input
    mapper = arm.mapper
    session = teleop.session
    t50, t99, i50, i99 = loop.summary
    traj = arm.trajectory
    omni = arm.mode == "omni"
    wanted = (
        omni
        and not mapper.engaged
        and session is not None
        and status.state == InputState.OK
        and arm.safety.state < SafetyState.HALT
    )
    task = arm.task
    return Snapshot(
        t=loop.t,
        tick=loop.tick_count,
        mode=arm.mode,
        engaged=omni and mapper.engaged,
        safety=arm.safety.status,
        q=arm.kin.measured.q.copy(),
        q_cmd=arm.q_cmd.copy(),
        tip_p_eye=arm.eye_frame.to_eye(p_tip),
        tip_dir=arm.eye_frame.dir_to_eye(d_tip),
        goal_p_eye=np.array(goal[0]),
        goal_dir=np.array(goal[1]),
        requested_p_eye=np.array(arm.requested[0]),
        requested_dir=np.array(arm.requested[1]),
        shaped=arm.shaped,
        tip_force_mN=est.tip_force_mN if est is not None else 0.0,
        sclera_force_mN=est.sclera_force_mN if est is not None else 0.0,
        # np.linalg.norm of a 1-D vector is sqrt(x·x): the same float, without its checks.
        true_tip_force_mN=math.sqrt(truth.f_world_tip.dot(truth.f_world_tip)) * 1e3,
        true_sclera_force_mN=math.sqrt(truth.f_world_sclera.dot(truth.f_world_sclera)) * 1e3,
        f_world_tip=est.f_world_tip if est is not None else np.full(3, math.nan),
        f_world_sclera=est.f_world_sclera if est is not None else np.full(3, math.nan),
        p_world_sclera=truth.p_world_sclera,
        rcm_err_mm=truth.port_offset_m * 1e3,
        retina_dist_mm=loop.eye.retina_depth(p_tip) * 1e3,
        ik_guard=None if ik is None else ik.guard,
        input_source=arm.mode,
        input_age_ms=None if status.input_age_s is None else status.input_age_s * 1e3,
        input_rejected=teleop.rejected(),
        input_state=status.state.value,
        bridge_alive=teleop.alive,
        input_rtt_ms=None if status.rtt_s is None else status.rtt_s * 1e3,
        input_session=None if session is None else session or "-",
        input_foreign=teleop.foreign,
        input_missed=teleop.missed,
        input_shed=teleop.shed,
        input_disengaged=mapper.disengage_reason if omni and not mapper.engaged else None,
        input_clutch_wanted=wanted,
        input_scripted=teleop.scripted,
        input_engage_requested=wanted and loop.t < arm.engage_until_s,
        stats=msgspec.structs.replace(
            loop.realtime, tick_ms_p50=t50, tick_ms_p99=t99, ik_ms_p50=i50, ik_ms_p99=i99
        ),
        trajectory=traj.name,
        trajectory_phase=traj.phase,
        trajectory_progress=traj.progress,
        trajectory_index=traj.index,
        trajectory_count=len(traj.points),
        recording=check_recording(loop),
        recording_error=loop.recording_error,
        max_speed_mm_s=arm.shaper.max_speed_mm_s,
        motion_scale=mapper.motion_scale,
        feedback_N=arm.feedback_N.copy(),
        eye_R=loop.truth.R_eye,
        eye_R_est=arm.rcm_policy.R_est.copy(),
        eye_motion=loop.robot.motion,
        rcm_policy=arm.rcm_policy.policy,
        rcm_offset_m=arm.rcm_policy.offset_m.copy(),
        task=task.summary() if task.active or task.n else None,
        task_active=task.active,
        task_lateral_now_m=task.lateral_now,
        task_height_now_m=task.height_now,
    )


def make_record(loop: ControlLoop) -> TickRecord:
    """This tick's numbers for an evaluation: arm 0's stages beside the plant's truth."""
    arm = loop.arm
    ik = arm.ik_tick
    p_tip, d_tip = arm.kin.tip()
    shaped = arm.shaped
    assert shaped is not None or ik is None
    truth = loop.truth.contact
    goal = arm.current_goal()
    est = arm.estimate
    assert est is not None
    mods = shaped.modifications if shaped is not None else ()
    geometric = [m for m in mods if m not in GEOMETRIC_SKIP]
    tick_s = (loop.stage_clock() - int(loop.times._row[0])) * 1e-9
    return TickRecord(
        t=loop.t,
        requested_p_eye=np.array(arm.requested[0]),
        goal_p_eye=np.array(goal[0]),
        goal_dir=np.array(goal[1]),
        tip_p_eye=arm.eye_frame.to_eye(p_tip),
        tip_dir=arm.eye_frame.dir_to_eye(d_tip),
        q=arm.kin.measured.q.copy(),
        q_cmd=arm.q_cmd.copy(),
        ik_s=ik.solve_s if ik is not None else 0.0,
        tick_s=tick_s,
        ik_ok=ik.ok if ik is not None else True,
        shaped=bool(geometric),
        rcm_err_m=truth.port_offset_m,
        retina_depth_m=loop.eye.retina_depth(p_tip),
        min_snake_depth_m=ik.min_retina_depth_m if ik is not None else math.inf,
        truth=truth,
        estimate=est,
        safety_state=arm.safety.state.name,
        trajectory_index=arm.trajectory.index,
        fbg_II_to_sclera_m=math.nan
        if truth.p_world_sclera is None
        else float(np.linalg.norm(arm.kin.site_pose("fbg_II")[0] - truth.p_world_sclera)),
        requested_dir=np.array(arm.requested[1]),
        shaping=shaped,
        ik_guard=None if ik is None else ik.guard,
        mode=arm.mode,
        engaged=arm.mode == "omni" and arm.mapper.engaged,
        input_state=arm.input_status.state.value,
        eye_R=loop.true_frame.R.copy(),
        eye_R_est=arm.rcm_policy.R_est.copy(),
        rcm_target_world=arm.ik.rcm_task.p_world_port.copy(),
    )


def score_task(loop: ControlLoop) -> None:
    """The vessel task's score, from the plant's truth (ground truth, not control)."""
    task = loop.arm.task
    if task.active or loop.records is not None:
        loop.true_frame.set_rotation(loop.truth.R_eye)
    if not task.active:
        return
    truth = loop.truth.contact
    latched = loop.arm.safety.status.latched
    task.update(
        loop.t,
        loop.true_frame.to_eye(loop.truth.p_world_tip),
        tip_force_mN=float(np.linalg.norm(truth.f_world_tip)) * 1e3,
        sclera_force_mN=float(np.linalg.norm(truth.f_world_sclera)) * 1e3,
        latched=tuple((a.name, a.t) for a in latched) if latched else (),
    )


__all__ = ["make_record", "make_snapshot", "score_task"]
