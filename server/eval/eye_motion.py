"""The moving eye and the vessel task, headless: ``--scenario eye-motion`` and ``--task vessel``.

eye-motion: the patient's scripted motion (``PatientMotionConfig``: a 3° drift over 8 s, a
1° oscillation at 0.25 Hz, a 5° saccade-like step at 9 s) runs under each RCM policy,
twice: while the tip holds a point 1.5 mm above the posterior pole, and while it follows
the shipped vessel 0.3 mm above the retina. Every figure is ground truth: the true sclera
force, the tip against its goal in the *true* eye frame, the true retina margin, and the
HALTs.

vessel: a scripted follower traces the shipped vessel (trunk, back to the branch point,
the branch) 0.3 mm above the retina at 1 mm/s with the eye still, with a small lateral
unsteadiness of its own (15 µm, a hand after the tremor filter), once without and once with
the guidance fixture.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from server.config import ServerConfig, load_config, merge
from server.control.vessel_task import Vessel
from server.eval.runner import EvalError
from server.eval.samples import write_samples
from server.loop import TickRecord
from server.loop.control import ControlLoop
from server.model.eye import EyeFrame
from server.protocol.commands import RCM_POLICIES
from server.safety import SafetyState

HOLD_ABOVE_RETINA_M = 1.5e-3
VESSEL_HEIGHT_M = 0.3e-3
VESSEL_SPEED_MM_S = 1.0
MOTION_S = 12.0
"""The scripted program: drift to 8 s, the saccade at 9 s, 3 s to settle after it."""
WOBBLE_M = 15e-6
"""The scripted follower's own lateral unsteadiness (amplitude)."""
WOBBLE_PERIOD_M = 1e-3
SPACING_M = 5e-5


def _settle(loop: ControlLoop, p_eye: np.ndarray, d: np.ndarray, max_s: float = 30.0) -> None:
    loop.apply("goal", {"p_eye_mm": tuple(p_eye * 1e3), "dir": tuple(d)})
    for _ in range(int(max_s / loop.dt / 100)):
        loop.step(100)
        tip = loop.snapshot.tip_p_eye
        if np.linalg.norm(tip - p_eye) < 2e-6:
            break
    loop.step(200)
    if np.linalg.norm(loop.snapshot.tip_p_eye - p_eye) > 1e-5:
        raise EvalError(f"the tip did not reach the start {np.round(p_eye * 1e3, 3)} mm")


def _lifted(
    loop: ControlLoop, p_surface: np.ndarray, height: float
) -> tuple[np.ndarray, np.ndarray]:
    """A retina point lifted ``height`` toward the centre; the tool pointing at the retina."""
    c = loop.eye.center_eye
    rel = p_surface - c
    u = rel / np.linalg.norm(rel)
    return c + u * (loop.eye.retina_radius - height), u


def follower_points(
    loop: ControlLoop, vessel: Vessel, *, wobble_m: float = WOBBLE_M, back_and_forth: bool = False
) -> list[tuple[tuple[float, ...], tuple[float, ...]]]:
    """The scripted follower's path (mm, unit direction) along the vessel, 0.3 mm up.

    With branches: the trunk to its end, back along it to where the first branch leaves,
    then the branch. ``back_and_forth``: the trunk out and back (the eye-motion run).
    """
    trunk = vessel.branches[0]
    if back_and_forth:
        route = np.vstack([trunk, trunk[::-1][1:]])
    elif len(vessel.branches) > 1:
        branch = vessel.branches[1]
        k = int(np.argmin(np.linalg.norm(trunk - branch[0], axis=1)))
        route = np.vstack([trunk, trunk[::-1][1 : len(trunk) - k], branch[1:]])
    else:
        route = trunk
    seg = np.linalg.norm(np.diff(route, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    u = np.arange(0.0, s[-1] + 1e-12, SPACING_M)
    pts = np.column_stack([np.interp(u, s, route[:, k]) for k in range(3)])
    out = []
    c = loop.eye.center_eye
    for i, p in enumerate(pts):
        tangent = pts[min(i + 1, len(pts) - 1)] - pts[max(i - 1, 0)]
        normal = (p - c) / np.linalg.norm(p - c)
        side = np.cross(normal, tangent)
        side /= max(np.linalg.norm(side), 1e-12)
        p_w = p + wobble_m * math.sin(2.0 * math.pi * u[i] / WOBBLE_PERIOD_M) * side
        p_goal, d = _lifted(
            loop,
            c + (p_w - c) * (loop.eye.retina_radius / np.linalg.norm(p_w - c)),
            VESSEL_HEIGHT_M,
        )
        out.append((tuple(p_goal * 1e3), tuple(d)))
    return out


def _halts(loop: ControlLoop, t0: float) -> int:
    return sum(
        1
        for e in loop.arm.safety.status.events
        if e.t >= t0 and e.to_state == SafetyState.HALT and e.from_state < SafetyState.HALT
    )


def _metrics(loop: ControlLoop, R: list[TickRecord], t0: float) -> dict[str, Any]:
    frame = EyeFrame(loop.eye)
    f_scl = np.array([np.linalg.norm(r.truth.f_world_sclera) for r in R]) * 1e3
    f_tip = np.array([np.linalg.norm(r.truth.f_world_tip) for r in R]) * 1e3
    err = []
    for r in R:
        assert r.eye_R is not None
        frame.set_rotation(r.eye_R)
        # The tip in the true eye frame (tip_p_eye is in the believed one) vs its goal.
        err.append(np.linalg.norm(frame.to_eye(_believed_to_world(loop, r)) - r.goal_p_eye))
    margin = loop.config.ik.eye_margin_m
    depth = np.array([min(r.retina_depth_m, r.min_snake_depth_m) for r in R])
    angles = [
        math.degrees(math.acos(max(-1.0, min(1.0, 0.5 * (np.trace(r.eye_R) - 1.0)))))
        for r in R
        if r.eye_R is not None
    ]
    e = np.array(err) * 1e3
    return {
        "sclera_force_max_mN": float(f_scl.max()),
        "sclera_force_rms_mN": float(np.sqrt(np.mean(f_scl**2))),
        "tip_force_max_mN": float(f_tip.max()),
        "halts": _halts(loop, t0),
        "tip_err_eye_rms_mm": float(np.sqrt(np.mean(e**2))),
        "tip_err_eye_max_mm": float(e.max()),
        "retina_violations": int(np.sum(depth < margin - 1e-6)),
        "eye_angle_max_deg": float(max(angles)),
        "rcm_offset_max_mm": float(
            max(
                np.linalg.norm(r.rcm_target_world - loop.eye.port_world)
                for r in R
                if r.rcm_target_world is not None
            )
            * 1e3
        ),
        "ticks": len(R),
    }


def _believed_to_world(loop: ControlLoop, r: TickRecord) -> np.ndarray:
    assert r.eye_R_est is not None
    return EyeFrame(loop.eye, r.eye_R_est).to_world(r.tip_p_eye)


def _series(R: list[TickRecord], loop: ControlLoop) -> dict[str, np.ndarray]:
    frame = EyeFrame(loop.eye)
    t = np.array([r.t for r in R])
    f = np.array([np.linalg.norm(r.truth.f_world_sclera) for r in R]) * 1e3
    e = []
    ang = []
    for r in R:
        assert r.eye_R is not None
        frame.set_rotation(r.eye_R)
        e.append(np.linalg.norm(frame.to_eye(_believed_to_world(loop, r)) - r.goal_p_eye) * 1e3)
        ang.append(math.degrees(math.acos(max(-1.0, min(1.0, 0.5 * (np.trace(r.eye_R) - 1.0))))))
    return {"t": t, "sclera_mN": f, "tip_err_mm": np.array(e), "eye_deg": np.array(ang)}


def hold_run(
    config: ServerConfig, policy: str, samples: Path | None = None
) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    loop = ControlLoop(merge(config, {"rcm": {"policy": policy}}))
    target = loop.eye.center_eye + np.array(
        [0.0, 0.0, -(loop.eye.retina_radius - HOLD_ABOVE_RETINA_M)]
    )
    _settle(loop, target, np.array([0.0, 0.0, -1.0]))
    loop.records = []
    t0 = loop.t
    loop.apply("eye/motion", {"motion": "scripted", "keep_policy": True})
    loop.step(int(MOTION_S / loop.dt))
    if samples is not None:
        write_samples(loop.records, samples, loop.dt)
    return _metrics(loop, loop.records, t0), _series(loop.records, loop)


def vessel_motion_run(
    config: ServerConfig, policy: str, samples: Path | None = None
) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    loop = _vessel_loop(merge(config, {"rcm": {"policy": policy}}))
    pts = follower_points(loop, loop.arm.task.vessel, wobble_m=0.0, back_and_forth=True)
    _settle(loop, np.array(pts[0][0]) * 1e-3, np.array(pts[0][1]))
    loop.records = []
    t0 = loop.t
    loop.apply("eye/motion", {"motion": "scripted", "keep_policy": True})
    loop.apply("task/start", {"fixture": None})
    loop.apply("trajectory/start", {"points": pts, "path": None, "label": "vessel"})
    loop.step(int(MOTION_S / loop.dt))
    if samples is not None:
        write_samples(loop.records, samples, loop.dt)
    m = _metrics(loop, loop.records, t0)
    task = loop.arm.task.summary()
    m["lateral_mean_mm"], m["lateral_max_mm"] = task["lateral_mean_mm"], task["lateral_max_mm"]
    return m, _series(loop.records, loop)


def _vessel_loop(config: ServerConfig) -> ControlLoop:
    """The vessel follower's loop: 1 mm/s, also in the slow zone near the retina (whose
    default cap, 0.5 mm/s, is for membrane peeling)."""
    v = VESSEL_SPEED_MM_S
    return ControlLoop(
        merge(config, {"ik": {"shaping": {"max_speed_mm_s": v, "near_speed_mm_s": v}}})
    )


def vessel_task_run(config: ServerConfig, fixture: bool) -> dict[str, Any]:
    """The follower along the vessel; the configured patient motion (``patient.motion``)
    starts with it, as in ``vessel_motion_run``: from the loop's start it turned the eye
    during the approach, and the tip never settled at the vessel's start."""
    motion = config.patient.motion
    loop = _vessel_loop(merge(config, {"patient": {"motion": "still"}}))
    pts = follower_points(loop, loop.arm.task.vessel)
    _settle(loop, np.array(pts[0][0]) * 1e-3, np.array(pts[0][1]))
    loop.arm.shaper.set_max_speed(VESSEL_SPEED_MM_S)
    if motion != "still":
        loop.apply("eye/motion", {"motion": motion, "keep_policy": True})
    loop.apply("task/start", {"fixture": fixture})
    loop.apply("trajectory/start", {"points": pts, "path": None, "label": "vessel"})
    limit = int(60.0 / loop.dt / 100)
    for _ in range(limit):
        loop.step(100)
        if loop.arm.trajectory.phase == "done":
            break
    else:
        raise EvalError("vessel: the follower did not finish within 60 s")
    summary = loop.arm.task.summary()
    summary["halts"] = _halts(loop, loop.arm.task.t0)
    summary["speed_mm_s"] = _path_length_mm(pts) / max(summary["duration_s"], 1e-9)
    return summary


def _path_length_mm(pts: list[tuple[tuple[float, ...], tuple[float, ...]]]) -> float:
    p = np.array([a for a, _ in pts])
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


# --- reports -------------------------------------------------------------------------------

EYE_KEYS = (
    "sclera_force_max_mN",
    "sclera_force_rms_mN",
    "halts",
    "tip_err_eye_rms_mm",
    "retina_violations",
)


def run_eye_motion_eval(args: argparse.Namespace) -> dict[str, Any]:
    config = load_config(args.config, args.set)
    policies: dict[str, Any] = {}
    series: dict[str, dict[str, dict[str, np.ndarray]]] = {}
    args.out.mkdir(parents=True, exist_ok=True)
    for policy in RCM_POLICIES:
        hold, s_hold = hold_run(config, policy, args.out / f"samples_{policy}_hold.csv")
        vessel, s_vessel = vessel_motion_run(
            config, policy, args.out / f"samples_{policy}_vessel.csv"
        )
        series[policy] = {"hold": s_hold, "vessel": s_vessel}
        n_h, n_v = hold["ticks"], vessel["ticks"]
        policies[policy] = {
            "sclera_force_max_mN": max(hold["sclera_force_max_mN"], vessel["sclera_force_max_mN"]),
            "sclera_force_rms_mN": math.sqrt(
                (hold["sclera_force_rms_mN"] ** 2 * n_h + vessel["sclera_force_rms_mN"] ** 2 * n_v)
                / (n_h + n_v)
            ),
            "halts": hold["halts"] + vessel["halts"],
            "tip_err_eye_rms_mm": hold["tip_err_eye_rms_mm"],
            "retina_violations": hold["retina_violations"] + vessel["retina_violations"],
            "hold": hold,
            "vessel": vessel,
        }
    alarm = config.safety.sclera_force_mN.alarm
    a = policies["adaptive"]
    summary = {
        "scenario": "eye-motion",
        "motion": {
            "drift_deg": config.patient.drift_deg,
            "oscillation_deg": config.patient.oscillation_deg,
            "oscillation_hz": config.patient.oscillation_hz,
            "saccade_deg": config.patient.saccade_deg,
            "duration_s": MOTION_S,
        },
        "sclera_alarm_mN": alarm,
        "policies": policies,
        "targets": {
            "registered_passes_alarm": policies["registered"]["sclera_force_max_mN"] > alarm,
            "adaptive_max_below_60_mN": a["sclera_force_max_mN"] < 60.0,
            "adaptive_rms_below_25_mN": a["sclera_force_rms_mN"] < 25.0,
            "adaptive_no_halt": a["halts"] == 0,
            "adaptive_no_retina_violation": a["retina_violations"] == 0,
            "adaptive_hold_tip_err_rms_le_0_05_mm": a["tip_err_eye_rms_mm"] <= 0.05,
        },
    }
    summary["targets_met"] = all(summary["targets"].values())
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2))
    if not args.no_plots:
        _plot_eye_motion(series, alarm, args.out)
    table = eye_motion_table(summary)
    (args.out / "report.md").write_text(
        "# Eye motion: RCM policies\n\n"
        "The patient's scripted motion under each policy; every figure from ground truth.\n\n"
        + table
        + "\n"
        + ("\n![eye motion](eye_motion.png)\n" if not args.no_plots else "")
    )
    print(table)
    return summary


def eye_motion_table(s: dict[str, Any]) -> str:
    head = (
        "| policy | run | sclera max (mN) | sclera rms (mN) | tip err eye rms (mm) | HALTs "
        "| retina violations | eye max (°) |"
    )
    lines = [head, "|---|---|---|---|---|---|---|---|"]
    for p, m in s["policies"].items():
        for run in ("hold", "vessel"):
            r = m[run]
            lines.append(
                f"| {p} | {run} | {r['sclera_force_max_mN']:.1f} "
                f"| {r['sclera_force_rms_mN']:.1f} | "
                f"{r['tip_err_eye_rms_mm']:.4f} | {r['halts']} | {r['retina_violations']} | "
                f"{r['eye_angle_max_deg']:.2f} |"
            )
    return "\n".join(lines)


def _plot_eye_motion(series: dict, alarm: float, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 2, figsize=(11, 8), sharex=True)
    for col, run in enumerate(("hold", "vessel")):
        for p, runs in series.items():
            s = runs[run]
            t = s["t"] - s["t"][0]
            axes[0, col].plot(t, s["sclera_mN"], lw=1, label=p)
            axes[1, col].plot(t, s["tip_err_mm"], lw=1, label=p)
            axes[2, col].plot(t, s["eye_deg"], lw=1, label=p)
        axes[0, col].axhline(alarm, color="red", ls="--", lw=0.8)
        axes[0, col].axhline(60.0, color="green", ls=":", lw=0.8)
        axes[0, col].set_title(f"{run}: true sclera force (mN)")
        axes[1, col].set_title("tip error in the true eye frame (mm)")
        axes[1, col].set_yscale("log")
        axes[2, col].set_title("eye rotation (°)")
        axes[2, col].set_xlabel("time (s)")
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "eye_motion.png", dpi=110)
    plt.close(fig)


def run_vessel_task_eval(args: argparse.Namespace) -> dict[str, Any]:
    config = load_config(args.config, args.set)
    no_fix = vessel_task_run(config, fixture=False)
    fix = vessel_task_run(config, fixture=True)
    keys = (
        "lateral_mean_mm",
        "lateral_max_mm",
        "height_mean_mm",
        "peak_tip_force_mN",
        "peak_sclera_force_mN",
        "alarms",
        "duration_s",
    )
    summary: dict[str, Any] = {"task": "vessel", **{k: no_fix[k] for k in keys}}
    summary["progress"] = no_fix["progress"]
    summary["follower"] = {
        "speed_mm_s": VESSEL_SPEED_MM_S,
        "height_mm": VESSEL_HEIGHT_M * 1e3,
        "wobble_mm": WOBBLE_M * 1e3,
        "eye_motion": config.patient.motion,
        "rcm_policy": config.rcm.policy,
    }
    summary["no_fixture"] = no_fix
    summary["fixture"] = fix
    summary["targets"] = {
        "lateral_mean_le_0_02_mm": no_fix["lateral_mean_mm"] <= 0.02,
        "lateral_max_le_0_05_mm": no_fix["lateral_max_mm"] <= 0.05,
        "peak_tip_force_le_1_mN": no_fix["peak_tip_force_mN"] <= 1.0,
        "no_alarms": no_fix["alarms"] == 0,
    }
    summary["targets_met"] = all(summary["targets"].values())
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2))
    lines = [
        "| run | lateral mean / max (mm) | height mean (mm) | progress "
        "| peak tip / sclera (mN) | alarms | duration (s) |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, r in (("no fixture", no_fix), ("fixture", fix)):
        lines.append(
            f"| {name} | {r['lateral_mean_mm']:.4f} / {r['lateral_max_mm']:.4f} | "
            f"{r['height_mean_mm']:.3f} | {r['progress']:.3f} | {r['peak_tip_force_mN']:.2f} / "
            f"{r['peak_sclera_force_mN']:.1f} | {r['alarms']} | {r['duration_s']:.2f} |"
        )
    table = "\n".join(lines)
    (args.out / "report.md").write_text("# Vessel task: scripted follower\n\n" + table + "\n")
    print(table)
    return summary


__all__ = ["follower_points", "run_eye_motion_eval", "run_vessel_task_eval"]
