"""``--replay``: a recorded teleoperation session fed through a headless loop, tick by tick.

An MCAP recording of the server (``/sher/omni/pose``: the pose payloads as they arrived,
``log_time`` = the server's monotonic clock when the tick polled them; ``/sher/state``:
every published state, with its tick and the tip recorded live; ``/sher/events``) is
replayed deterministically:

- the loop starts from the first recorded state (its joints, speed cap, motion scale,
  mode), at the same tick and time;
- each pose is offered before the tick that consumed it live: the states' (log_time, tick)
  pairs map the server's clock onto its ticks (linear between states, 1 tick per ms before
  the first and after the last);
- what the states show changing is applied at the tick after the previous state: the mode,
  the speed cap, the motion scale, the bridge's liveliness, E-STOP and its reset;
- the run ends at the last recorded state's tick, and the replayed tip is compared with the
  tip recorded live at every state's tick.

A JSON-lines file (pose payloads only) is replayed from the loop's start pose, each pose
at the tick of its sender's ``t_ns`` (relative to the first), alive from the first pose
and for one second after the last; there is no live tip to compare with.
Only the simulated clock is used: two replays of one file give identical samples (but for
the IK and tick timing columns, which are wall-clock measurements).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from server.config import ServerConfig, load_config
from server.eval import plots
from server.eval.path_summary import errors
from server.eval.replay_reader import TAIL_S, Recording, read_recording
from server.eval.runner import EvalError
from server.eval.samples import write_samples
from server.loop import ControlLoop, TickRecord
from server.loop.snapshot import event_dict
from server.protocol import pose_session


@dataclass(frozen=True)
class ReplayRun:
    source: str
    recording: Recording
    records: list[TickRecord]
    accepted: int
    events: list[dict]
    wall_s: float
    dt: float
    config: ServerConfig
    loop: ControlLoop


def _restore(loop: ControlLoop, s: dict) -> None:
    """Put the loop in the recorded state's pose and settings, at its tick and time."""
    q = np.array(s["q"], dtype=float)
    t, tick = float(s["t"]), int(s["tick"])
    loop.robot.reset(q, t=t, steps=tick)
    loop.arm.kin.update(loop.robot.measure())
    loop.arm.ik.reset(q)
    loop.arm.q_cmd = q.copy()
    loop.apply("reset", {})  # Safety reset; hold where the tool is.
    loop.t = t
    loop.tick_count = tick
    loop.clock = lambda: loop.t


def _changes(prev: dict | None, s: dict) -> list[tuple[str, Any]]:
    out: list[tuple[str, Any]] = []

    def changed(*keys: str) -> tuple[bool, Any]:
        def get(d: Any) -> Any:
            for k in keys:
                d = d.get(k) if isinstance(d, dict) else None
            return d

        now = get(s)
        return (prev is None or get(prev) != now), now

    for key, name in (("max_speed_mm_s", "max_speed"), ("motion_scale", "scale")):
        c, v = changed(key)
        if c and v is not None:
            out.append((name, v))
    c, v = changed("safety", "state")
    if c and prev is not None:
        if v == "ESTOP":
            out.append(("estop", None))
        elif prev["safety"]["state"] == "ESTOP":
            out.append(("reset", None))
    c, v = changed("input", "bridge_alive")
    if c and v is not None:
        out.append(("alive", bool(v)))
    c, v = changed("mode")
    if c and v is not None:
        out.append(("mode", v))
    return out


def _apply(loop: ControlLoop, name: str, v: Any, session: str = "") -> None:
    if name == "max_speed":
        loop.apply("max_speed", {"max_speed_mm_s": float(v)})
    elif name == "scale":
        loop.apply("scale", {"scale": float(v)})
    elif name == "estop":
        loop.apply("estop", {"reason": "recorded E-STOP", "by": "replay"})
    elif name == "reset":
        loop.apply("reset", {})
    elif name == "alive":
        loop.offer_liveliness(v, session)  # The recorded bridge's token.
    elif name == "mode":
        loop.apply("mode", {"mode": v})


def replay(config: ServerConfig, path: Path) -> ReplayRun:
    loop = ControlLoop(config)
    rec = read_recording(path, loop.dt)
    # The recorded stream's session (v3 bridges), so its token locks the input onto it.
    session = next((sid for _, p in rec.poses if (sid := pose_session(p))), "")
    schedule: dict[int, list[tuple[str, Any]]] = {}
    if rec.states:
        _restore(loop, rec.states[0])
        for name, v in _changes(None, rec.states[0]):
            _apply(loop, name, v, session)
        for prev, s in zip(rec.states, rec.states[1:], strict=False):
            schedule.setdefault(int(prev["tick"]) + 1, []).extend(_changes(prev, s))
    else:
        loop.apply("mode", {"mode": "omni"})
        loop.offer_liveliness(True, session)
        schedule.setdefault(rec.last_tick - int(TAIL_S / loop.dt) + 1, []).append(("alive", False))
    poses: dict[int, list[bytes]] = {}
    for k, p in rec.poses:
        poses.setdefault(k, []).append(p)
    loop.records = []
    accepted = 0
    wall0 = time.perf_counter()
    for k in range(rec.first_tick + 1, rec.last_tick + 1):
        for name, v in schedule.get(k, ()):
            _apply(loop, name, v, session)
        for p in poses.get(k, ()):
            accepted += loop.offer_pose(p)
        loop.step(1)
    wall = time.perf_counter() - wall0
    records = loop.records
    loop.records = None
    events = [event_dict(e) for e in loop.arm.safety.status.events]
    return ReplayRun(str(path), rec, records, accepted, events, wall, loop.dt, config, loop)


def live_comparison(run: ReplayRun) -> dict[str, Any]:
    """The replayed tip against the tip recorded live, at every recorded state's tick."""
    rec = run.recording
    if not rec.states:
        return {"available": False}
    first = rec.first_tick + 1
    d, t, engaged_live, engaged_replay = [], [], 0, 0
    for s in rec.states[1:]:
        i = int(s["tick"]) - first
        if not 0 <= i < len(run.records):
            continue
        r = run.records[i]
        live = np.array(s["tip"]["p_eye_mm"]) * 1e-3
        d.append(float(np.linalg.norm(r.tip_p_eye - live)))
        t.append(r.t)
        engaged_live += bool(s.get("engaged"))
        engaged_replay += r.engaged
    a = np.array(d)
    return {
        "available": bool(len(a)),
        "states": len(a),
        "t_s": t,
        "dist_m": d,
        "tip_mm": {
            "max": float(a.max()) * 1e3 if len(a) else None,
            "rms": math.sqrt(float(np.mean(a**2))) * 1e3 if len(a) else None,
            "p95": float(np.percentile(a, 95)) * 1e3 if len(a) else None,
            "end": float(a[-1]) * 1e3 if len(a) else None,
        },
        "engaged_states_live": engaged_live,
        "engaged_states_replay": engaged_replay,
    }


def summarize_replay(run: ReplayRun, tolerance_mm: float, dir_tolerance_deg: float) -> dict:
    R = run.records
    if not R:
        raise EvalError(f"{run.source}: nothing to replay (no ticks)")
    pos, dirs = errors(R)
    req = np.stack([r.requested_p_eye for r in R])
    shaped = np.stack(
        [r.shaping.target_p_eye if r.shaping is not None else r.goal_p_eye for r in R]
    )
    fixture = np.linalg.norm(shaped - req, axis=1)
    tip_est = np.array([r.estimate.tip_force_mN for r in R])
    scl_est = np.array([r.estimate.sclera_force_mN for r in R])
    tip_true = np.array([np.linalg.norm(r.truth.f_world_tip) for r in R]) * 1e3
    scl_true = np.array([np.linalg.norm(r.truth.f_world_sclera) for r in R]) * 1e3
    mods: dict[str, int] = {}
    for r in R:
        for m in r.shaping.modifications if r.shaping is not None else ():
            mods[m] = mods.get(m, 0) + 1
    live = live_comparison(run)
    pos_max, dir_max = float(pos.max()) * 1e3, float(dirs.max())
    failures = []
    if pos_max > tolerance_mm:
        failures.append(f"position error {pos_max:.6f} mm > tolerance {tolerance_mm:g} mm")
    if dir_max > dir_tolerance_deg:
        failures.append(f"direction error {dir_max:.4f}° > tolerance {dir_tolerance_deg:g}°")
    states = [r.safety_state for r in R]
    return {
        "replay": run.source,
        "kind": run.recording.kind,
        "ticks": len(R),
        "first_tick": run.recording.first_tick,
        "duration_s": round(len(R) * run.dt, 4),
        "poses": len(run.recording.poses),
        "poses_accepted": run.accepted,
        "engaged_ticks": int(sum(r.engaged for r in R)),
        "within_tolerance": not failures,
        "tolerance_mm": tolerance_mm,
        "dir_tolerance_deg": dir_tolerance_deg,
        "verdict_failures": failures,
        "pos_err_mm": {
            "max": round(pos_max, 6),
            "rms": round(math.sqrt(float(np.mean(pos**2))) * 1e3, 6),
            "p95": round(float(np.percentile(pos, 95)) * 1e3, 6),
        },
        "dir_err_deg": {
            "max": round(dir_max, 4),
            "rms": round(math.sqrt(float(np.mean(dirs**2))), 4),
        },
        "rcm_err_mm": {"max": round(max(r.rcm_err_m for r in R) * 1e3, 6)},
        "shaping": {
            "requested_vs_shaped_mm_max": round(float(fixture.max()) * 1e3, 6),
            "modification_ticks": mods,
        },
        "forces_mN": {
            "tip_est_max": _r(np.nanmax(tip_est)),
            "tip_true_max": _r(tip_true.max()),
            "sclera_est_max": _r(np.nanmax(scl_est)),
            "sclera_true_max": _r(scl_true.max()),
        },
        "safety": {
            "states": {s: states.count(s) for s in sorted(set(states))},
            "events_replayed": run.events,
            "events_live": run.recording.events,
        },
        "replay_vs_live": {k: v for k, v in live.items() if k not in ("t_s", "dist_m")},
        "realtime_factor": round(len(R) * run.dt / run.wall_s, 3) if run.wall_s > 0 else None,
    }


def _r(x: float) -> float | None:
    return round(float(x), 4) if math.isfinite(float(x)) else None


def plot_replay(run: ReplayRun, s: dict, out: Path) -> None:
    import matplotlib.pyplot as plt

    title = (
        f"replay of {Path(run.source).name}: "
        + ("PASS" if s["within_tolerance"] else "FAIL")
        + f" (tolerance {s['tolerance_mm']:g} mm)"
    )
    req = np.stack([r.requested_p_eye for r in run.records]) * 1e3
    f = plots.Figure(
        title=title,
        raw=req,
        shaped=np.stack(
            [r.shaping.target_p_eye if r.shaping is not None else r.goal_p_eye for r in run.records]
        )
        * 1e3,
        tolerance_mm=s["tolerance_mm"],
        dir_tolerance_deg=s["dir_tolerance_deg"],
    )
    plots.path_3d(run.records, run.loop.eye, f, out)
    plots.path_top(run.records, run.loop.eye, f, out)
    plots.axes_plot(run.records, f, out)
    plots.errors_plot(run.records, f, out)
    live = live_comparison(run)
    if not live["available"]:
        return
    t = np.array(live["t_s"]) - run.records[0].t
    fig, ax = plt.subplots(figsize=(8, 3.2))
    ax.plot(t, np.maximum(np.array(live["dist_m"]) * 1e6, 1e-3), lw=0.9)
    ax.set_yscale("log")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("replayed − live tip (µm)")
    ax.set_title(f"Replayed tip against the tip recorded live\n{title}", fontsize=10)
    fig.tight_layout()
    fig.savefig(out / "replay_vs_live.png", dpi=120)
    plt.close(fig)


def replay_report(s: dict, no_plots: bool) -> str:
    lv = s["replay_vs_live"]
    pe, de = s["pos_err_mm"], s["dir_err_deg"]
    verdict = "PASS" if s["within_tolerance"] else "FAIL"
    lines = [
        f"# Replay of a recorded session: {Path(s['replay']).name}",
        "",
        f"**Verdict: {verdict}** (tolerance {s['tolerance_mm']:g} mm, "
        f"{s['dir_tolerance_deg']:g}°). {s['ticks']} ticks ({s['duration_s']} s) from tick "
        f"{s['first_tick']}, {s['poses_accepted']} of {s['poses']} poses accepted, engaged "
        f"{s['engaged_ticks']} ticks.",
        "",
        *[f"- {f}" for f in s["verdict_failures"]],
        "",
        "The Omni-mapped goal (requested), the goal after shaping (clamps, cones) and the "
        "rate-limited active goal the IK tracks, against the simulated tip.",
        "",
        "| quantity | value |",
        "|---|---|",
        f"| tip − active goal max / rms / p95 | {pe['max']} / {pe['rms']} / {pe['p95']} mm |",
        f"| direction error max / rms | {de['max']}° / {de['rms']}° |",
        f"| RCM error max | {s['rcm_err_mm']['max']} mm |",
        f"| requested − shaped goal max | {s['shaping']['requested_vs_shaped_mm_max']} mm |",
        f"| shaping (ticks) | {s['shaping']['modification_ticks']} |",
        f"| tip force max, estimate / truth | {s['forces_mN']['tip_est_max']} / "
        f"{s['forces_mN']['tip_true_max']} mN |",
        f"| sclera force max, estimate / truth | {s['forces_mN']['sclera_est_max']} / "
        f"{s['forces_mN']['sclera_true_max']} mN |",
        f"| safety states (ticks) | {s['safety']['states']} |",
    ]
    if lv.get("available"):
        tm = lv["tip_mm"]
        lines.append(
            f"| replayed − live tip max / rms / p95 / end | {tm['max']:.6f} / {tm['rms']:.6f} "
            f"/ {tm['p95']:.6f} / {tm['end']:.6f} mm ({lv['states']} states) |"
        )
        lines.append(
            f"| engaged states live / replayed | {lv['engaged_states_live']} / "
            f"{lv['engaged_states_replay']} |"
        )
    else:
        lines.append("| replayed − live tip | no live states in the file (JSON lines) |")
    lines += ["", "## Safety events", "", "| t (s) | from | to | cause |", "|---|---|---|---|"]
    lines += [
        f"| {e['t']} | {e['from']} | {e['to']} | {e['cause']} |"
        for e in s["safety"]["events_replayed"]
    ]
    if not no_plots:
        lines += ["", "## Figures", ""]
        for f in ("path_3d", "path_top", "path_axes", "tip_error", "replay_vs_live"):
            if f != "replay_vs_live" or lv.get("available"):
                lines += [f"![{f}]({f}.png)", ""]
    return "\n".join(lines)


def run_replay_eval(args: argparse.Namespace) -> dict:
    config = load_config(args.config, args.set)
    path = Path(args.replay)
    run = replay(config, path)
    s = summarize_replay(run, args.tolerance, args.dir_tolerance)
    args.out.mkdir(parents=True, exist_ok=True)
    write_samples(run.records, args.out / "samples.csv", run.dt)
    if not args.no_plots:
        plot_replay(run, s, args.out)
    (args.out / "summary.json").write_text(json.dumps(s, indent=2))
    (args.out / "report.md").write_text(replay_report(s, args.no_plots))
    lv = s["replay_vs_live"]
    print(
        f"replay {path.name}: {s['ticks']} ticks, {s['poses_accepted']}/{s['poses']} poses, "
        f"engaged {s['engaged_ticks']} ticks; tip - active goal max {s['pos_err_mm']['max']} "
        f"mm; verdict {'PASS' if s['within_tolerance'] else 'FAIL'}"
    )
    if lv.get("available"):
        print(f"replayed - live tip (mm): {lv['tip_mm']}")
    return s
