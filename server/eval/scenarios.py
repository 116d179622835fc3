"""Force-sensing and safety scenarios: retina-press and sclera-push.

retina-press: the tip, bent so the retina normal is about 30° off the shaft (the FBG tool
sees the contact force), advances at 0.2 mm/s into the retina; the eye margin is lowered
for this experiment so that only the force alarm can stop it. After the HALT the press is
still commanded (and refused), then the operator retracts along the shaft and
acknowledges.

sclera-push: with the tool inserted, the IK's registered sclerotomy is moved sideways at
0.1 mm/s (a registration drift), so the robot, faithfully keeping its RCM at the wrong
point, loads the real eye wall; the RCM-deviation alarm is relaxed for this experiment so
the sclera-force alarm is the one exercised.
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import dataclass

import numpy as np

from server.config import ServerConfig, load_config, merge
from server.eval.runner import EvalError
from server.loop import ControlLoop, TickRecord
from server.loop.snapshot import event_dict
from server.safety import SafetyState

PRESS_SPEED_MM_S = 0.2
PUSH_SPEED_MM_S = 0.1


@dataclass(frozen=True)
class ScenarioRun:
    name: str
    records: list[TickRecord]
    events: list[dict]
    alarm_threshold_mN: float
    alarm_name: str
    press_speed_mm_s: float


def _settle(loop: ControlLoop, p_eye: np.ndarray, d: np.ndarray, timeout_s: float = 30.0) -> None:
    loop.commands.set_goal(p_eye * 1e3, d)
    for _ in range(int(timeout_s / loop.dt / 50)):
        loop.step(50)
        if np.linalg.norm(loop.snapshot.tip_p_eye - p_eye) < 2e-6:
            loop.step(300)
            return
    raise EvalError(f"scenario start {np.round(p_eye * 1e3, 3)} mm not reached")


def _press_site(loop: ControlLoop, polar_deg: float = 55.0) -> tuple[np.ndarray, np.ndarray]:
    """A retina point (eye frame) and its outward normal, toward +y at ``polar_deg``."""
    a = math.radians(polar_deg)
    n = np.array([0.0, math.sin(a), -math.cos(a)])
    return loop.eye.center_eye + loop.eye.retina_radius * n, n


def retina_press(config: ServerConfig) -> ScenarioRun:
    config = merge(
        config,
        {
            "ik": {"eye_margin_m": -0.0008, "shaping": {"goal_margin_m": -0.0008}},
            "safety": {"eye_margin_mm": {"warn": -5.0, "alarm": -6.0, "hysteresis": 0.1}},
        },
    )
    loop = ControlLoop(config)
    surface, n = _press_site(loop)
    loop.arm.shaper.set_max_speed(5.0)
    _settle(loop, surface - 0.0005 * n, n)
    loop.arm.shaper.set_max_speed(PRESS_SPEED_MM_S)
    loop.records = []
    loop.commands.set_goal((surface + 0.0008 * n) * 1e3, n)
    # Press until the HALT, then keep pressing for 1 s (refused), retract, acknowledge.
    t_halt = None
    for _ in range(int(12.0 / loop.dt)):
        loop.step(1)
        if loop.arm.safety.state >= SafetyState.HALT:
            t_halt = loop.t
            break
    if t_halt is None:
        raise EvalError("retina-press: no HALT within 12 s")
    loop.step(int(1.0 / loop.dt))
    loop.arm.shaper.set_max_speed(1.0)
    loop.commands.set_goal((surface - 0.002 * n) * 1e3, n)
    loop.step(int(2.5 / loop.dt))
    loop.commands.ack()
    loop.step(int(0.5 / loop.dt))
    return _finish(
        loop, "retina-press", "tip_force", config.safety.tip_force_mN.alarm, PRESS_SPEED_MM_S
    )


def sclera_push(config: ServerConfig) -> ScenarioRun:
    config = merge(
        config, {"safety": {"rcm_error_mm": {"warn": 5.0, "alarm": 6.0, "hysteresis": 0.1}}}
    )
    loop = ControlLoop(config)
    start = loop.eye.center_eye + np.array([0.0, 0.0, 2e-3])
    loop.arm.shaper.set_max_speed(5.0)
    _settle(loop, start, np.array([0.0, 0.0, -1.0]))
    loop.records = []
    step = np.array([0.0, PUSH_SPEED_MM_S * 1e-3 * loop.dt, 0.0])
    t_halt = None
    # The globe turns under the load (OrbitConfig), so the shaft must travel about 1.4 mm,
    # 14 s at the push speed, before the sclera force reaches its alarm.
    for _ in range(int(30.0 / loop.dt)):
        loop.arm.push_port(step)
        loop.step(1)
        if t_halt is None and loop.arm.safety.state >= SafetyState.HALT:
            t_halt = loop.t
        if t_halt is not None and loop.t > t_halt + 1.0:
            break
    if t_halt is None:
        raise EvalError("sclera-push: no HALT within 30 s")
    # Undo the drift at the same speed (allowed: it lowers the load), then acknowledge.
    while np.linalg.norm(loop.arm.port_shift) > 1e-9:
        loop.arm.push_port(
            -loop.arm.port_shift
            * min(1.0, float(np.linalg.norm(step)) / float(np.linalg.norm(loop.arm.port_shift)))
        )
        loop.step(1)
    loop.step(int(0.5 / loop.dt))
    loop.commands.ack()
    loop.step(int(0.5 / loop.dt))
    return _finish(
        loop, "sclera-push", "sclera_force", config.safety.sclera_force_mN.alarm, PUSH_SPEED_MM_S
    )


def _finish(
    loop: ControlLoop, name: str, alarm: str, threshold: float, speed: float
) -> ScenarioRun:
    assert loop.records is not None
    events = [event_dict(e) for e in loop.arm.safety.status.events]
    return ScenarioRun(name, loop.records, events, threshold, alarm, speed)


def summarize_scenario(run: ScenarioRun) -> dict:
    R = run.records
    t = np.array([r.t for r in R])
    true_tip = np.array([np.linalg.norm(r.truth.f_world_tip) for r in R]) * 1e3
    est_tip = np.array([r.estimate.tip_force_mN for r in R])
    true_scl = np.array([np.linalg.norm(r.truth.f_world_sclera) for r in R]) * 1e3
    est_scl = np.array([r.estimate.sclera_force_mN for r in R])
    tip_err = (
        np.array([np.linalg.norm(r.estimate.f_world_tip - r.truth.f_world_tip) for r in R]) * 1e3
    )
    scl_err = (
        np.array([np.linalg.norm(r.estimate.f_world_sclera - r.truth.f_world_sclera) for r in R])
        * 1e3
    )
    true = true_tip if run.alarm_name == "tip_force" else true_scl
    alarm_t = next(
        (e["t"] for e in run.events if e["to"] == "HALT" and run.alarm_name in e["cause"]), None
    )
    crossing = np.flatnonzero(true >= run.alarm_threshold_mN)
    latency_ms = None
    extrapolated = False
    true_at_alarm = None
    after = None
    if alarm_t is not None:
        k = int(np.searchsorted(t, alarm_t - 1e-9))
        k = min(k, len(t) - 1)
        true_at_alarm = float(true[k])
        if crossing.size:
            latency_ms = (alarm_t - t[crossing[0]]) * 1e3
        else:
            # Never crossed: extrapolate the crossing from the force's rate before the alarm.
            k0 = max(0, k - int(0.2 / (t[1] - t[0])))
            rate = (true[k] - true[k0]) / max(t[k] - t[k0], 1e-9)
            if rate > 0:
                latency_ms = -(run.alarm_threshold_mN - true[k]) / rate * 1e3
                extrapolated = True
        after = true[t >= alarm_t]
    finite_tip = np.isfinite(tip_err)
    finite_scl = np.isfinite(scl_err)
    return {
        "scenario": run.name,
        "press_speed_mm_s": run.press_speed_mm_s,
        "ticks": len(R),
        "tip_force_err_mN": {
            "rms": _r(math.sqrt(float(np.mean(tip_err[finite_tip] ** 2)))),
            "max": _r(float(tip_err[finite_tip].max())),
        },
        "sclera_force_err_mN": {
            "rms": _r(math.sqrt(float(np.mean(scl_err[finite_scl] ** 2)))),
            "max": _r(float(scl_err[finite_scl].max())),
        },
        "sclera_dist_err_mm": {"rms": _sclera_dist_rms(R)},
        "alarm": run.alarm_name,
        "alarm_threshold_mN": run.alarm_threshold_mN,
        "alarm_latency_ms": _r(latency_ms) if latency_ms is not None else None,
        "alarm_latency_extrapolated": extrapolated,
        "true_force_at_alarm_mN": _r(true_at_alarm) if true_at_alarm is not None else None,
        "max_tip_force_mN_after_alarm": _r(float(true_tip[t >= alarm_t].max()))
        if alarm_t is not None
        else None,
        "max_sclera_force_mN_after_alarm": _r(float(true_scl[t >= alarm_t].max()))
        if alarm_t is not None
        else None,
        "max_true_force_mN": _r(float(true.max())),
        "max_true_after_alarm_mN": _r(float(after.max())) if after is not None else None,
        "est_max_tip_mN": _r(float(np.nanmax(est_tip))),
        "est_max_sclera_mN": _r(float(np.nanmax(est_scl))),
        "nonfinite_estimates": int((~finite_tip).sum() + (~finite_scl).sum()),
        "events": run.events,
    }


def _sclera_dist_rms(R: list[TickRecord]) -> float | None:
    errs = []
    for r in R:
        d = r.estimate.sclera_distance_II_m
        p_s = r.truth.p_world_sclera
        if d is None or p_s is None or np.linalg.norm(r.truth.f_world_sclera) < 0.02:
            continue
        errs.append(d - r.fbg_II_to_sclera_m)
    if not errs:
        return None
    return _r(math.sqrt(float(np.mean(np.square(errs)))) * 1e3)


def _r(x: float | None, k: int = 4) -> float | None:
    return None if x is None or not math.isfinite(x) else round(float(x), k)


def plot_scenario(run: ScenarioRun, summary: dict, out) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    R = run.records
    t = np.array([r.t for r in R]) - R[0].t
    alarm_t = None
    for e in run.events:
        if e["to"] == "HALT" and run.alarm_name in e["cause"]:
            alarm_t = e["t"] - R[0].t
            break
    fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for ax, key, label, thr in (
        (axes[0], "tip", "tip force (mN)", (5.0, 7.5)),
        (axes[1], "sclera", "sclera force (mN)", (100.0, 120.0)),
    ):
        if key == "tip":
            true = [np.linalg.norm(r.truth.f_world_tip) * 1e3 for r in R]
            est = [r.estimate.tip_force_mN for r in R]
        else:
            true = [np.linalg.norm(r.truth.f_world_sclera) * 1e3 for r in R]
            est = [r.estimate.sclera_force_mN for r in R]
        ax.plot(t, est, lw=0.6, alpha=0.8, label="estimated (FBG)")
        ax.plot(t, true, "k", lw=1.2, label="true (simulation)")
        ax.axhline(thr[0], color="orange", ls="--", lw=1, label="warn")
        ax.axhline(thr[1], color="red", ls="--", lw=1, label="alarm")
        if alarm_t is not None:
            ax.axvline(alarm_t, color="red", lw=0.8, alpha=0.5)
        ax.set_ylabel(label)
    axes[0].legend(fontsize=8, loc="upper left")
    axes[0].set_title(f"{run.name}: estimated vs true force")
    axes[1].set_xlabel("time (s)")
    fig.tight_layout()
    fig.savefig(out / "forces.png", dpi=120)
    plt.close(fig)


def run_scenario_eval(args: argparse.Namespace) -> dict:
    config = load_config(args.config, args.set)
    run = retina_press(config) if args.scenario == "retina-press" else sclera_push(config)
    summary = summarize_scenario(run)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2))
    from server.eval.samples import write_samples

    write_samples(run.records, args.out / "samples.csv", 1.0 / config.loop.rate_hz)
    if not args.no_plots:
        plot_scenario(run, summary, args.out)
    (args.out / "report.md").write_text(scenario_report(summary))
    print(scenario_table(summary))
    return summary


_EXTRAPOLATED = " (extrapolated: the true force never reached the threshold)"


def scenario_table(s: dict) -> str:
    rows = [
        ("scenario", s["scenario"]),
        (
            "tip force error rms / max (mN)",
            f"{s['tip_force_err_mN']['rms']} / {s['tip_force_err_mN']['max']}",
        ),
        (
            "sclera force error rms / max (mN)",
            f"{s['sclera_force_err_mN']['rms']} / {s['sclera_force_err_mN']['max']}",
        ),
        ("sclera distance error rms (mm)", s["sclera_dist_err_mm"]["rms"]),
        (
            "alarm latency (ms)",
            f"{s['alarm_latency_ms']}{_EXTRAPOLATED if s['alarm_latency_extrapolated'] else ''}",
        ),
        ("true force at alarm (mN)", s["true_force_at_alarm_mN"]),
        ("max true force after alarm (mN)", s["max_true_after_alarm_mN"]),
    ]
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)


def scenario_report(s: dict) -> str:
    lines = [
        f"# Force scenario: {s['scenario']}",
        "",
        f"Press speed {s['press_speed_mm_s']} mm/s; alarm `{s['alarm']}` at "
        f"{s['alarm_threshold_mN']} mN.",
        "",
        "| quantity | value | target |",
        "|---|---|---|",
        f"| tip force error rms / max | {s['tip_force_err_mN']['rms']} / "
        f"{s['tip_force_err_mN']['max']} mN | rms ≤ 0.3 mN |",
        f"| sclera force error rms / max | {s['sclera_force_err_mN']['rms']} / "
        f"{s['sclera_force_err_mN']['max']} mN | rms ≤ 3 mN |",
        f"| sclera contact distance error rms | {s['sclera_dist_err_mm']['rms']} mm | |",
        f"| alarm latency | {s['alarm_latency_ms']} ms"
        f"{_EXTRAPOLATED if s['alarm_latency_extrapolated'] else ''} | |",
        f"| true force at the alarm | {s['true_force_at_alarm_mN']} mN "
        "| below threshold + 0.5 mN (tip) / 5 mN (sclera) |",
        f"| max true force after the alarm | {s['max_true_after_alarm_mN']} mN | same |",
        "",
        "## Events",
        "",
        "| t (s) | from | to | cause |",
        "|---|---|---|---|",
    ]
    lines += [f"| {e['t']} | {e['from']} | {e['to']} | {e['cause']} |" for e in s["events"]]
    lines += ["", "![forces](forces.png)", ""]
    return "\n".join(lines)
