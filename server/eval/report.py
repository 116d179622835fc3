"""Samples, plots and the markdown report of an evaluation run."""

from __future__ import annotations

import csv
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from server.eval.runner import PathRun

SEED = {
    "pos_tol_mm": 0.05,
    "dir_tol_deg": 1.5,
    "ik_ms_max": 30.0,
}
"""The seed's numbers: its IK iterated to 0.05 mm / ~1.5° and took up to ~30 ms a step."""


def write_samples(run: PathRun, path: Path) -> None:
    """time, goal, tip, errors, IK time and joints, one row per tick."""
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(
            [
                "t_s",
                "goal_x_mm",
                "goal_y_mm",
                "goal_z_mm",
                "tip_x_mm",
                "tip_y_mm",
                "tip_z_mm",
                "pos_err_mm",
                "dir_err_deg",
                "rcm_err_mm",
                "ik_ms",
                "tick_ms",
                "shaped",
                "ik_ok",
            ]
            + [f"q{i + 1}" for i in range(7)]
        )
        for r in run.records:
            err = float(np.linalg.norm(r.tip_p_eye - r.goal_p_eye))
            dir_err = float(np.degrees(np.arccos(np.clip(r.tip_dir @ r.goal_dir, -1, 1))))
            w.writerow(
                [
                    f"{r.t:.4f}",
                    *(f"{v:.6f}" for v in r.goal_p_eye * 1e3),
                    *(f"{v:.6f}" for v in r.tip_p_eye * 1e3),
                    f"{err * 1e3:.7f}",
                    f"{dir_err:.5f}",
                    f"{r.rcm_err_m * 1e3:.7f}",
                    f"{r.ik_s * 1e3:.4f}",
                    f"{r.tick_s * 1e3:.4f}",
                    int(r.shaped),
                    int(r.ik_ok),
                    *(f"{v:.7f}" for v in r.q),
                ]
            )


def plot_path_run(run: PathRun, summary: dict, out: Path) -> None:
    R = run.records
    t = np.array([r.t for r in R]) - R[0].t
    tip = np.stack([r.tip_p_eye for r in R]) * 1e3
    goal = np.stack([r.goal_p_eye for r in R]) * 1e3
    path = np.stack([p.p_eye for p in run.path]) * 1e3
    title = f"{run.path_name} at {run.max_speed_mm_s:g} mm/s"

    fig = plt.figure(figsize=(6, 5))
    ax = fig.add_subplot(projection="3d")
    ax.plot(*path.T, "k--", lw=1, label="target path")
    ax.plot(*tip.T, "r", lw=1.5, label="simulated tip")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_zlabel("z (mm)")
    ax.set_title(f"Target vs actual path: {title}")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "path_3d.png", dpi=120)
    plt.close(fig)

    fig, axes = plt.subplots(3, 1, figsize=(7, 6), sharex=True)
    for k, name in enumerate("xyz"):
        axes[k].plot(t, goal[:, k], "k--", lw=1, label="goal (shaped)")
        axes[k].plot(t, tip[:, k], "r", lw=1, label="simulated tip")
        axes[k].set_ylabel(f"{name} (mm)")
    axes[0].legend(loc="best", fontsize=8)
    axes[0].set_title(f"Per-axis tracking: {title}")
    axes[-1].set_xlabel("time (s)")
    fig.tight_layout()
    fig.savefig(out / "path_axes.png", dpi=120)
    plt.close(fig)

    err_um = np.linalg.norm(tip - goal, axis=1) * 1e3
    fig, ax = plt.subplots(figsize=(7, 3))
    ax.plot(t, err_um, lw=1)
    ax.axhline(SEED["pos_tol_mm"] * 1e3, color="gray", ls=":", label="seed tolerance 50 µm")
    ax.set_yscale("log")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("tip error (µm)")
    ax.set_title(f"Tip position error (simulated tip vs shaped goal): {title}")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "tip_error.png", dpi=120)
    plt.close(fig)

    ik_ms = np.array([r.ik_s for r in R]) * 1e3
    fig, ax = plt.subplots(figsize=(7, 3))
    ax.plot(t, ik_ms, ".", ms=1.5)
    ax.axhline(1.0, color="gray", ls=":", label="1 ms (1 kHz budget)")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("IK solve (ms)")
    ax.set_title(f"IK solve time per tick (seed: up to ~{SEED['ik_ms_max']:g} ms): {title}")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "ik_time.png", dpi=120)
    plt.close(fig)

    if "sweep" in summary:
        sw = [s for s in summary["sweep"] if s["traverse_s"] is not None]
        v = np.array([s["max_speed_mm_s"] for s in sw])
        T = np.array([s["traverse_s"] for s in sw])
        fig, ax = plt.subplots(figsize=(6, 4))
        ax.plot(v, T, "o-", label="simulated")
        vv = np.linspace(v.min(), v.max(), 200)
        ax.plot(vv, summary["path_length_mm"] / vv, "k:", label="path length / max speed")
        ax.set_xlabel("maximum speed (mm/s)")
        ax.set_ylabel("traversal time (s)")
        ax.set_title(f"Traversal time vs maximum speed ({run.path_name}), seed Fig. 20")
        ax.legend()
        fig.tight_layout()
        fig.savefig(out / "sweep.png", dpi=120)
        plt.close(fig)


def path_table(s: dict) -> str:
    rows = [
        ("path", s["path"]),
        ("max speed (mm/s)", s["max_speed_mm_s"]),
        ("traversal (s)", s["traverse_s"]),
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
    if "sweep" in s:
        lines.append(
            "speed sweep (mm/s -> s): "
            + ", ".join(f"{x['max_speed_mm_s']:g} -> {x['traverse_s']}" for x in s["sweep"])
        )
    return "\n".join(lines)


def path_report(s: dict, no_plots: bool) -> str:
    pe, de = s["pos_err_mm"], s["dir_err_deg"]
    lines = [
        f"# Path-following evaluation: {s['path']} at {s['max_speed_mm_s']:g} mm/s",
        "",
        "The simulated tip (MuJoCo, read from the physics, not from the IK's own model) "
        "against the shaped goal each 1 ms tick; the seed's numbers beside ours.",
        "",
        "| quantity | this system | seed (MATLAB + Gazebo) |",
        "|---|---|---|",
        f"| position error max / rms / p95 | {pe['max']} / {pe['rms']} / {pe['p95']} mm "
        f"| within its IK tolerance {SEED['pos_tol_mm']} mm (no numbers reported) |",
        f"| direction error max / rms | {de['max']}° / {de['rms']}° "
        f"| tolerance ~{SEED['dir_tol_deg']}° |",
        f"| RCM error max | {s['rcm_err_mm']['max']} mm | implicit in the eye-frame model |",
        f"| deviation from the path max / rms | {s['path_dev_mm']['max']} / "
        f"{s['path_dev_mm']['rms']} mm | not reported |",
        f"| IK time per tick p50 / p99 / max | {s['ik_ms']['p50']} / {s['ik_ms']['p99']} / "
        f"{s['ik_ms']['max']} ms | below ~{SEED['ik_ms_max']:g} ms |",
        f"| control tick p50 / p99 | {s['tick_ms']['p50']} / {s['tick_ms']['p99']} ms "
        "| not reported |",
        f"| limit violations (eye margin, joint range, joint speed) | "
        f"{s['violations']['eye_margin']}, {s['violations']['joint_limit']}, "
        f"{s['violations']['joint_velocity']} ticks | joint limits by clamping |",
        f"| traversal time | {s['traverse_s']} s for {s['path_length_mm']} mm | Fig. 20 |",
        f"| real-time factor (headless) | {s['realtime_factor']} | real time only |",
        "",
        f"Ticks: {s['ticks']}; ticks whose goal shaping clamped the path (retina, lens, cones): "
        f"{s['shaped_ticks']}; ticks the IK guard held: {s['ik_guard_ticks']}.",
        "",
    ]
    if "sweep" in s:
        lines += [
            "## Traversal time against maximum speed (seed Fig. 20)",
            "",
            "| max speed (mm/s) | traversal (s) | position error max (mm) | violations |",
            "|---|---|---|---|",
        ]
        lines += [
            f"| {x['max_speed_mm_s']:g} | {x['traverse_s']} | {x['pos_err_max_mm']} "
            f"| {x['violations']} |"
            for x in s["sweep"]
        ]
        lines += [
            "",
            "The time follows length/speed at low speeds and flattens once the joint speed "
            "limits (stages 100 mm/s, roll/pitch 1 rad/s, snake 2 rad/s, which the virtual RCM "
            "must share) cap the tip's speed, the shape of the seed's Fig. 20. The slower "
            "cap near the retina (0.5 mm/s within 0.5 mm, ramping up over 1.5 mm) also "
            "applies to paths close to it.",
            "",
        ]
    if not no_plots:
        lines += [
            "## Figures",
            "",
            "![path](path_3d.png)",
            "",
            "![axes](path_axes.png)",
            "",
            "![error](tip_error.png)",
            "",
            "![ik](ik_time.png)",
            "",
        ]
        if "sweep" in s:
            lines += ["![sweep](sweep.png)", ""]
    return "\n".join(lines)
