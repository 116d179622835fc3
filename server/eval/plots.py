"""The evaluation's figures: the path in the eye (3D and top-down, equal aspect, with the
retina, the lens keep-out and the port), per-axis requested / shaped / tip, and the
position, direction and RCM errors over time."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from server.eval.path_summary import errors
from server.loop import TickRecord
from server.model.eye import EyeGeometry

TIP: dict[str, Any] = dict(color="tab:red", lw=1.2, label="simulated tip")
TARGET: dict[str, Any] = dict(color="black", lw=1.6, ls=(0, (4, 3)), label="target (shaped goals)")
RAW: dict[str, Any] = dict(color="tab:blue", lw=0.9, ls=":", label="requested")


@dataclass(frozen=True)
class Figure:
    """What a figure shows besides the ticks: the path (if any) and its marks."""

    title: str
    raw: np.ndarray | None = None
    """Requested path points (mm)."""
    shaped: np.ndarray | None = None
    """Shaped goals of the points (mm)."""
    clamped: tuple[int, ...] = ()
    stop_index: int | None = None
    stop_t: float | None = None
    tolerance_mm: float = 0.05
    dir_tolerance_deg: float = 1.5


def _eye_outlines(eye: EyeGeometry):
    """Retina sphere, lens keep-out ellipsoid (with its margin) and port, eye frame, mm."""
    c = eye.center_eye * 1e3
    r = eye.retina_radius * 1e3
    lens_c = (eye.lens_center_world - eye.port_world) * 1e3
    axes = (np.asarray(eye.config.lens_semi_axes_m) + eye.config.lens_margin_m) * 1e3
    return c, r, lens_c, eye.R_world_anat, axes


def _ellipsoid(center, R, axes, n=24):
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, n), np.linspace(0, np.pi, n // 2))
    pts = np.stack([np.cos(u) * np.sin(v), np.sin(u) * np.sin(v), np.cos(v)], axis=-1) * axes
    pts = pts @ R.T + center
    return pts[..., 0], pts[..., 1], pts[..., 2]


def _set_equal_3d(ax, pts: np.ndarray) -> None:
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    mid, half = (lo + hi) / 2, max(float((hi - lo).max()) / 2, 1e-3)
    ax.set_xlim(mid[0] - half, mid[0] + half)
    ax.set_ylim(mid[1] - half, mid[1] + half)
    ax.set_zlim(mid[2] - half, mid[2] + half)
    ax.set_box_aspect((1, 1, 1))


def path_3d(records: list[TickRecord], eye: EyeGeometry, fig_: Figure, out: Path) -> None:
    tip = np.stack([r.tip_p_eye for r in records]) * 1e3
    c, r, lens_c, R, axes = _eye_outlines(eye)
    fig = plt.figure(figsize=(7, 6.5))
    ax = fig.add_subplot(projection="3d")
    xs, ys, zs = _ellipsoid(c, np.eye(3), np.array([r, r, r]), 36)
    ax.plot_wireframe(xs, ys, zs, color="tab:pink", lw=0.3, alpha=0.35)
    xs, ys, zs = _ellipsoid(lens_c, R, axes, 24)
    ax.plot_wireframe(xs, ys, zs, color="tab:cyan", lw=0.4, alpha=0.5)
    ax.plot(tip[:, 0], tip[:, 1], tip[:, 2], **TIP)
    _draw_path_3d(ax, fig_)
    ax.scatter([0], [0], 0, color="tab:green", s=40, marker="^", label="port (RCM)")
    ax.plot([], [], color="tab:pink", lw=0.8, label="retina")
    ax.plot([], [], color="tab:cyan", lw=0.8, label="lens keep-out")
    _set_equal_3d(ax, np.stack([c - r, c + r, np.zeros(3)]))
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_zlabel("z (mm)")
    ax.view_init(elev=20, azim=-60)
    ax.set_title(f"Path in the eye (eye frame, equal axes)\n{fig_.title}", fontsize=10)
    ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(out / "path_3d.png", dpi=120)
    plt.close(fig)


def _draw_path_3d(ax, f: Figure) -> None:
    if f.raw is not None and f.shaped is not None and f.clamped:
        ax.plot(*f.raw.T, **RAW)
    if f.shaped is not None:
        ax.plot(*f.shaped.T, **TARGET)
        if len(f.shaped) == 1:
            ax.scatter(*f.shaped.T, color="black", s=20)
    if f.clamped and f.shaped is not None:
        k = np.array(f.clamped)
        ax.scatter(*f.shaped[k].T, color="tab:orange", marker="x", s=25, label="clamped point")


def path_top(records: list[TickRecord], eye: EyeGeometry, f: Figure, out: Path) -> None:
    """Top-down (x-y): the whole eye, and the path's neighbourhood, both equal aspect."""
    tip = np.stack([r.tip_p_eye for r in records]) * 1e3
    c, r, lens_c, R, axes = _eye_outlines(eye)
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 5.2))
    for ax in (a, b):
        th = np.linspace(0, 2 * np.pi, 361)
        ax.plot(
            c[0] + r * np.cos(th),
            c[1] + r * np.sin(th),
            color="tab:pink",
            lw=1,
            label="retina (equator)",
        )
        xs, ys, _ = _ellipsoid(lens_c, R, axes, 48)
        ax.fill(*_hull(xs.ravel(), ys.ravel()), color="tab:cyan", alpha=0.25, label="lens keep-out")
        ax.plot(0, 0, "^", color="tab:green", ms=8, label="port (RCM)")
        ax.plot(tip[:, 0], tip[:, 1], zorder=3, **TIP)
        if f.raw is not None and f.clamped:
            ax.plot(f.raw[:, 0], f.raw[:, 1], zorder=4, **RAW)
        if f.shaped is not None:
            ax.plot(f.shaped[:, 0], f.shaped[:, 1], zorder=5, **TARGET)
            if f.clamped:
                k = np.array(f.clamped)
                ax.plot(
                    f.shaped[k, 0],
                    f.shaped[k, 1],
                    "x",
                    color="tab:orange",
                    ms=5,
                    zorder=6,
                    label="clamped point",
                )
            if f.stop_index is not None:
                p = f.shaped[min(f.stop_index, len(f.shaped) - 1)]
                ax.plot(
                    p[0], p[1], "o", mfc="none", mec="purple", ms=12, zorder=7, label="stopped here"
                )
        ax.set_aspect("equal")
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
    a.set_title("whole eye", fontsize=10)
    pts = tip if f.shaped is None else np.concatenate([tip, f.shaped])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    mid, half = (lo + hi) / 2, max(float((hi - lo)[:2].max()) / 2 * 1.15, 0.05)
    b.set_xlim(mid[0] - half, mid[0] + half)
    b.set_ylim(mid[1] - half, mid[1] + half)
    b.set_title("around the path", fontsize=10)
    b.legend(fontsize=7, loc="best")
    fig.suptitle(f"Top-down view (eye frame): {f.title}", fontsize=11)
    fig.tight_layout()
    fig.savefig(out / "path_top.png", dpi=120)
    plt.close(fig)


def _hull(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Outline of a projected ellipsoid: the points' convex hull (monotone chain)."""
    pts = sorted(set(zip(np.round(x, 9), np.round(y, 9), strict=True)))

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower: list = []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    upper: list = []
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    hull = np.array(lower[:-1] + upper[:-1])
    return hull[:, 0], hull[:, 1]


def _t(records: list[TickRecord]) -> np.ndarray:
    return np.array([r.t for r in records]) - records[0].t


def axes_plot(records: list[TickRecord], f: Figure, out: Path, name: str = "path_axes.png") -> None:
    t = _t(records)
    req = np.stack([r.requested_p_eye for r in records]) * 1e3
    shaped = (
        np.stack(
            [r.shaping.target_p_eye if r.shaping is not None else r.goal_p_eye for r in records]
        )
        * 1e3
    )
    tip = np.stack([r.tip_p_eye for r in records]) * 1e3
    clamped = np.array(
        [
            r.shaping is not None and bool(set(r.shaping.modifications) & {"retina_margin", "lens"})
            for r in records
        ]
    )
    fig, axs = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    for k, nm in enumerate("xyz"):
        ax = axs[k]
        ax.plot(t, tip[:, k], color="tab:red", lw=1.0, label="simulated tip", zorder=2)
        ax.plot(
            t, shaped[:, k], color="black", lw=1.4, ls=(0, (4, 3)), label="shaped goal", zorder=3
        )
        ax.plot(t, req[:, k], color="tab:blue", lw=0.9, ls=":", label="requested", zorder=4)
        if clamped.any():
            lo, hi = ax.get_ylim()
            ax.fill_between(
                t, lo, hi, where=clamped, color="tab:orange", alpha=0.15, lw=0, label="clamped"
            )
            ax.set_ylim(lo, hi)
        if f.stop_t is not None:
            ax.axvline(f.stop_t, color="purple", lw=1, ls="--", label="stopped")
        ax.set_ylabel(f"{nm} (mm)")
        ax.ticklabel_format(axis="y", useOffset=False)
    axs[0].legend(fontsize=7, loc="best", ncol=3)
    axs[0].set_title(f"Per axis: requested, shaped goal, tip\n{f.title}", fontsize=10)
    axs[-1].set_xlabel("time (s)")
    fig.tight_layout()
    fig.savefig(out / name, dpi=120)
    plt.close(fig)


def errors_plot(
    records: list[TickRecord], f: Figure, out: Path, name: str = "tip_error.png"
) -> None:
    t = _t(records)
    pos_m, dir_deg = errors(records)
    err_um = pos_m * 1e6
    rcm_um = np.array([r.rcm_err_m for r in records]) * 1e6
    fig, axs = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    axs[0].plot(t, np.maximum(err_um, 1e-3), lw=0.8)
    axs[0].axhline(
        f.tolerance_mm * 1e3, color="gray", ls=":", label=f"tolerance {f.tolerance_mm * 1e3:g} µm"
    )
    axs[0].set_yscale("log")
    axs[0].set_ylabel("tip − active goal (µm)")
    axs[1].plot(t, dir_deg, lw=0.8, color="tab:green")
    axs[1].axhline(
        f.dir_tolerance_deg, color="gray", ls=":", label=f"tolerance {f.dir_tolerance_deg:g}°"
    )
    axs[1].set_ylabel("direction error (°)")
    axs[2].plot(t, rcm_um, lw=0.8, color="tab:purple")
    axs[2].set_ylabel("RCM error (µm)")
    for ax in axs:
        if f.stop_t is not None:
            ax.axvline(f.stop_t, color="purple", lw=1, ls="--", label="stopped")
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7, loc="upper right")
    axs[0].set_title(f"Tracking errors against the active goal\n{f.title}", fontsize=10)
    axs[-1].set_xlabel("time (s)")
    fig.tight_layout()
    fig.savefig(out / name, dpi=120)
    plt.close(fig)


def ik_plot(records: list[TickRecord], f: Figure, out: Path) -> None:
    t = _t(records)
    ik_ms = np.array([r.ik_s for r in records]) * 1e3
    fig, ax = plt.subplots(figsize=(8, 3))
    ax.plot(t, ik_ms, ".", ms=1.5)
    ax.axhline(1.0, color="gray", ls=":", label="1 ms (1 kHz budget)")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("IK solve (ms)")
    ax.set_title(f"IK solve time per tick (seed: up to ~30 ms)\n{f.title}", fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "ik_time.png", dpi=120)
    plt.close(fig)


def sweep_plot(sweeps: dict[str, list[dict]], lengths: dict[str, float], out: Path) -> None:
    """Traversal time against maximum speed, one curve per path, with length/speed."""
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.2))
    for (label, sw), color in zip(
        sweeps.items(), ("tab:blue", "tab:red", "tab:green"), strict=False
    ):
        done = [s for s in sw if s["traverse_s"] is not None]
        v = np.array([s["max_speed_mm_s"] for s in done])
        T = np.array([s["traverse_s"] for s in done])
        M = np.array([s["model_s"] for s in done])
        a.plot(v, T, "o-", color=color, label=f"{label}: simulated")
        a.plot(v, M, "x:", color=color, alpha=0.7, label=f"{label}: time model")
        b.plot(v, lengths[label] / T, "o-", color=color, label=label)
    allv = np.array([s["max_speed_mm_s"] for sw in sweeps.values() for s in sw])
    vv = np.linspace(allv.min(), allv.max(), 200)
    L = next(iter(lengths.values()))
    a.plot(vv, L / vv, "k--", lw=0.8, label="length / max speed")
    b.plot(vv, vv, "k--", lw=0.8, label="= max speed")
    a.set_xscale("log")
    a.set_yscale("log")
    a.set_xlabel("maximum speed (mm/s)")
    a.set_ylabel("traversal time (s)")
    a.set_title("Traversal time (seed Fig. 20)", fontsize=10)
    a.legend(fontsize=7)
    b.set_xscale("log")
    b.set_yscale("log")
    b.set_xlabel("maximum speed (mm/s)")
    b.set_ylabel("mean tip speed (mm/s)")
    b.set_title("Mean speed along the path", fontsize=10)
    b.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "sweep.png", dpi=120)
    plt.close(fig)
