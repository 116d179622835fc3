"""The plots and the markdown report of a path run."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from server.eval import plots
from server.eval.runner import PathRun

SEED = {
    "pos_tol_mm": 0.05,
    "dir_tol_deg": 1.5,
    "ik_ms_max": 30.0,
}
"""The seed's numbers: its IK iterated to 0.05 mm / ~1.5° and took up to ~30 ms a step."""


def label(path_name: str) -> str:
    """A path's name for titles: the built-in name or the file's stem (never its path)."""
    return Path(path_name).stem if path_name.endswith(".json") else path_name


def figure(run: PathRun, summary: dict) -> plots.Figure:
    stop = run.stop
    return plots.Figure(
        title=f"{label(run.path_name)} at {run.max_speed_mm_s:g} mm/s: {verdict_line(summary)}",
        raw=np.stack([s.raw_p for s in run.shaped]) * 1e3,
        shaped=np.stack([s.p for s in run.shaped]) * 1e3,
        clamped=tuple(i for i, s in enumerate(run.shaped) if s.clamped),
        stop_index=None if stop is None else stop["index"],
        stop_t=None if stop is None else stop["t_s"],
        tolerance_mm=run.tolerance_mm,
        dir_tolerance_deg=run.dir_tolerance_deg,
    )


def plot_path_run(run: PathRun, summary: dict, out: Path) -> None:
    f = figure(run, summary)
    plots.path_3d(run.records, run.eye, f, out)
    plots.path_top(run.records, run.eye, f, out)
    plots.axes_plot(run.records, f, out)
    plots.errors_plot(run.records, f, out)
    plots.ik_plot(run.records, f, out)


def verdict_line(s: dict) -> str:
    if s["within_tolerance"]:
        return f"PASS (within {s['tolerance_mm']:g} mm)"
    if s.get("stopped_early"):
        return f"FAIL (stopped at point {s['stopped_early']['index']})"
    return "FAIL (" + "; ".join(s["verdict_failures"])[:60] + ")"


def path_table(s: dict) -> str:
    rows = [
        ("path", s["path"]),
        ("max speed (mm/s)", s["max_speed_mm_s"]),
        ("verdict", verdict_line(s)),
        (
            "points reached / clamped / unreachable / not run",
            f"{s['points_reached']} / {s['points_clamped']} / {s['points_unreachable']} / "
            f"{s['points_not_run']} of {s['points']}",
        ),
        ("traversal (s)", _traverse(s)),
        (
            "time model / timeout (s)",
            f"{s['time_model']['nominal_s']} / {s['time_model']['timeout_s']}",
        ),
        (
            "position error max / rms / p95 (mm)",
            f"{s['pos_err_mm']['max']} / {s['pos_err_mm']['rms']} / {s['pos_err_mm']['p95']}",
        ),
        (
            "direction error max / rms (deg)",
            f"{s['dir_err_deg']['max']} / {s['dir_err_deg']['rms']}",
        ),
        ("RCM error max (mm)", s["rcm_err_mm"]["max"]),
        (
            "IK p50 / p99 / max (ms)",
            f"{s['ik_ms']['p50']} / {s['ik_ms']['p99']} / {s['ik_ms']['max']}",
        ),
        ("tick p50 / p99 (ms)", f"{s['tick_ms']['p50']} / {s['tick_ms']['p99']}"),
        (
            "violations (eye, joint range, joint speed)",
            f"{s['violations']['eye_margin']}, {s['violations']['joint_limit']}, "
            f"{s['violations']['joint_velocity']}",
        ),
        ("real-time factor", s["realtime_factor"]),
    ]
    width = max(len(k) for k, _ in rows)
    lines = [f"{k:<{width}}  {v}" for k, v in rows]
    for f in s["verdict_failures"]:
        lines.append(f"  - {f}")
    if s.get("stopped_early"):
        lines.append(f"  stopped: {s['stopped_early']['reason']}")
    for key, name in (("sweep", s["path"]), ("sweep_two_point", "two-point line")):
        if key in s:
            lines.append(
                f"speed sweep, {name} (mm/s -> s): "
                + ", ".join(f"{x['max_speed_mm_s']:g} -> {x['traverse_s']}" for x in s[key])
            )
    return "\n".join(lines)


def _traverse(s: dict) -> str:
    if s["traverse_s"] is not None:
        return f"{s['traverse_s']}"
    stop = s.get("stopped_early") or {}
    return f"did not complete (stopped at point {stop.get('index')} after {stop.get('t_s')} s)"


SWEEP_EXPLANATION = """\
Why the curves flatten. Goal shaping moves the active goal a P step toward the head of the
path queue (gain {gain:g}/s, so a fifth of the remaining distance per 1 ms tick), capped at
the maximum speed, and the head is popped only once the active goal is within one tick's
travel of it. On the built-in line the points are {spacing:g} mm apart: the active goal
never gets further than one spacing ahead, so at every point it slows down along the P
loop's exponential tail before the next point is popped (at least two ticks per point).
The dense line therefore runs below the commanded speed at every speed (about 70 % of it
at 5 mm/s) and its mean speed grows ever more slowly with the maximum speed: that
flattening is the queue's pacing (points every {spacing:g} mm and the P loop's tail), not
the robot; its tracking error stays small. The two-point line has no such tail (one
segment, the P loop saturates at the cap) and follows length / speed until the joints
cannot keep up: across the shaft, roll and pitch about the RCM ({w:g} rad/s times the
RCM-to-tip distance) and the snake's bend rate give about 20 mm/s. Past that knee (as in
the seed's Fig. 20) the traversal time stops falling, the tip lags the active goal by
up to millimetres and the verdict fails. That knee is the robot's. The "time model"
points are the evaluation's own prediction (the P step, the slow zone near the retina,
the joint speeds), from which the timeout is 3 × the model + 5 s. The slower cap near the
retina (0.5 mm/s within 0.5 mm, ramping up over 1.5 mm) also applies to paths close to
it."""


def _sweep_table(rows: list[dict]) -> list[str]:
    lines = [
        "| max speed (mm/s) | traversal (s) | time model (s) | mean speed (mm/s) "
        "| position error max (mm) | within tolerance | violations |",
        "|---|---|---|---|---|---|---|",
    ]
    for x in rows:
        mean = round(x["length_mm"] / x["traverse_s"], 3) if x["traverse_s"] is not None else None
        lines.append(
            f"| {x['max_speed_mm_s']:g} | {x['traverse_s']} | {x['model_s']} | {mean} "
            f"| {x['pos_err_max_mm']} | {x['within_tolerance']} | {x['violations']} |"
        )
    return lines


def path_report(s: dict, no_plots: bool, *, gain: float = 200.0, w_rot: float = 1.0) -> str:
    pe, de = s["pos_err_mm"], s["dir_err_deg"]
    lines = [
        f"# Path-following evaluation: {label(s['path'])} at {s['max_speed_mm_s']:g} mm/s",
        "",
        f"**Verdict: {verdict_line(s)}.** Tolerance {s['tolerance_mm']:g} mm and "
        f"{s['dir_tolerance_deg']:g}° (the seed's); points reached {s['points_reached']}, "
        f"clamped {s['points_clamped']}, unreachable {s['points_unreachable']}, not run "
        f"{s['points_not_run']}, of {s['points']}.",
        "",
    ]
    if s["verdict_failures"]:
        lines += [f"- {f}" for f in s["verdict_failures"]] + [""]
    if s.get("stopped_early"):
        st = s["stopped_early"]
        lines += [f"Stopped early at point {st['index']} after {st['t_s']} s: {st['reason']}.", ""]
    ap = s["approach"]
    if ap.get("clamped"):
        lines += [
            f"The path starts outside the allowed region: its first point {ap['requested_mm']} "
            f"mm was approached through its shaped goal {ap['shaped_mm']} mm "
            f"({', '.join(ap['modifications'])}, {ap['distance_mm']:.4f} mm away).",
            "",
        ]
    lines += [
        "The simulated tip (MuJoCo, read from the physics, not from the IK's own model) "
        "against the active goal each 1 ms tick; the seed's numbers beside ours.",
        "",
        "| quantity | this system | seed (MATLAB + Gazebo) |",
        "|---|---|---|",
        f"| position error max / rms / p95 | {pe['max']} / {pe['rms']} / {pe['p95']} mm "
        f"| within its IK tolerance {SEED['pos_tol_mm']} mm (no numbers reported) |",
        f"| direction error max / rms | {de['max']}° / {de['rms']}° "
        f"| tolerance ~{SEED['dir_tol_deg']}° |",
        f"| RCM error max | {s['rcm_err_mm']['max']} mm | implicit in the eye-frame model |",
        f"| deviation from the shaped path max / rms | {s['path_dev_mm']['max']} / "
        f"{s['path_dev_mm']['rms']} mm | not reported |",
        f"| IK time per tick p50 / p99 / max | {s['ik_ms']['p50']} / {s['ik_ms']['p99']} / "
        f"{s['ik_ms']['max']} ms | below ~{SEED['ik_ms_max']:g} ms |",
        f"| control tick p50 / p99 | {s['tick_ms']['p50']} / {s['tick_ms']['p99']} ms "
        "| not reported |",
        f"| limit violations (eye margin, joint range, joint speed) | "
        f"{s['violations']['eye_margin']}, {s['violations']['joint_limit']}, "
        f"{s['violations']['joint_velocity']} ticks | joint limits by clamping |",
        f"| traversal time | {_traverse(s)} s for {s['path_length_mm']} mm "
        f"(time model {s['time_model']['nominal_s']} s, timeout "
        f"{s['time_model']['timeout_s']} s) | Fig. 20 |",
        f"| real-time factor (headless) | {s['realtime_factor']} | real time only |",
        "",
        f"Ticks: {s['ticks']}; ticks whose goal shaping clamped the goal (retina, lens, cones): "
        f"{s['shaped_ticks']}; ticks the IK guard held: {s['ik_guard_ticks']}.",
        "",
    ]
    if s["clamped"]:
        lines += [
            "## Clamped points",
            "",
            "| point | reason | requested (mm) | shaped (mm) | distance (mm) "
            "| direction change (°) |",
            "|---|---|---|---|---|---|",
        ]
        lines += [
            f"| {c['index']} | {', '.join(c['reason'])} | {c['requested_mm']} | "
            f"{c['shaped_mm']} | {c['distance_mm']:.6f} | {c['dir_change_deg']:.4f} |"
            for c in s["clamped"][:50]
        ]
        if s["points_clamped"] > 50:
            lines.append(f"| … | {s['points_clamped'] - 50} more in summary.json | | | | |")
        lines.append("")
    if s["unreachable"]:
        lines += ["## Unreachable points", "", "| point | closest approach (mm) |", "|---|---|"]
        lines += [f"| {u['index']} | {u['closest_mm']:.6f} |" for u in s["unreachable"][:50]]
        lines.append("")
    if "sweep" in s:
        lines += [
            "## Traversal time against maximum speed (seed Fig. 20)",
            "",
            f"### {label(s['path'])} ({s['points']} points)",
            "",
            *_sweep_table(s["sweep"]),
            "",
        ]
        if "sweep_two_point" in s:
            lines += [
                "### Two-point line between the same end points",
                "",
                *_sweep_table(s["sweep_two_point"]),
                "",
            ]
        lines += [
            SWEEP_EXPLANATION.format(gain=gain, spacing=0.05, w=w_rot),
            "",
            "Samples of every sweep run: `sweep/samples_<path>_<speed>.csv`.",
            "",
        ]
    if not no_plots:
        lines += ["## Figures", ""]
        for f in ("path_3d", "path_top", "path_axes", "tip_error", "ik_time"):
            lines += [f"![{f}]({f}.png)", ""]
        if "sweep" in s:
            lines += ["![sweep](sweep.png)", ""]
    return "\n".join(lines)
