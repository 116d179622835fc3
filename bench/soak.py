"""Soak: the whole stack for N minutes, figures per minute.

``python -m server`` with its page, one headless Chromium viewer on the page, the sim bridge
with ``--motion random``; the server alternates every 20 s between omni mode (the bridge
drives; its scripted clutch click engages once per bridge start, so the bridge is restarted
for each omni phase, after the tip was driven to a working point 7 mm below the port and
the motion scale set to 0.06, see ``WORK_POINT_MM``) and a trajectory (``circle``,
``spiral``, ``line``, ``arc`` in turn).

Per minute: ``rate_hz`` (ticks per wall second, ``sher/bus/stats``), ``misses`` (deadline
misses in that minute), ``rss_mb`` (server), ``violations`` (states with the tip beyond the
retina, or closer to it than the IK's eye margin (``ik.eye_margin_m``, 0.2 mm, less 0.01 mm
of linearisation), or an RCM error over the alarm threshold of 0.05 mm; the first few are
kept in ``violation_states`` with mode, safety state, goal and input), ``retina_dist_min_mm``
(the tip's closest approach to the retina). Both outside the port's wall only: a tip within
``ik.port_exempt_m`` (1.5 mm) of the port is in the sclerotomy, where the retina's sphere
means nothing (the wall is 0.75 mm thick: a tool withdrawn to the port reads 0.75 mm "past"
the sphere) and the RCM governs; the IK exempts that zone too. ``port_zone_states`` counts
such states, ``port_zone_retina_min_mm`` their smallest sphere distance.
``halts`` (safety transitions to HALT or E-STOP, with their causes; each phase starts with
``reset`` and ``ack``), ``pose_to_tick_ms_p99`` and ``rtt_ms_p99`` (omni phases,
teleoperation engaged). A ``joint_limit`` HALT is the safety monitor doing its job when the
random hand drives a joint to within 1 % of its range end (the random motion spans
±4.6 × 3.5 × 2.3 mm in the eye at the default scale, from wherever the clutch engaged):
counted apart in ``halts_joint_limit``, not in ``halts``, which counts the others.
``ticks_p50_p99_max_ms``: the minute's tick wall time, tick CPU, time runnable but off the
CPU and lag (p50, p99, max) and its slowest tick broken down (CPU, wait, blocked, stages);
``steal_ms``: the CPU time the hypervisor took from the machine that minute (a stall of the
host shows as ``blocked``, neither the tick's CPU nor its wait). The
last line is one JSON object:
``{minutes, rate_hz_min, misses, rss_growth_mb, violations, halts, halts_joint_limit,
retina_dist_min_mm, latency_p99_ms_max, per_minute}``
(``rss_growth_mb``: last minute's RSS minus the first minute's; in a one-minute run, minus
the RSS at the start).

Run: ``python bench/soak.py --minutes 30`` (``--no-viewer`` to skip the browser; server and
bridge ask for SCHED_FIFO 10 as ``make run`` does, ``--rt-priority 0`` for none).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

from stack import (
    Proc,
    States,
    bridge_cmd,
    free_port,
    query,
    rss_mb,
    server_argv,
    session,
    wait_http,
)

from server.ik.ik_config import IkConfig
from server.loop.stats import Histogram

PATHS = ("circle", "spiral", "line", "arc")
PHASE_S = 20.0
WORK_POINT_MM = (0.0, 0.0, -7.0)
"""Each omni phase starts with the tip driven here (mid-vitreous below the port), as a
surgeon inserts before working: from the start pose (1.75 mm below the port) a lateral
move of a millimetre already tilts the tool by 30° and drives a joint to its range end."""
MOTION_SCALE = 0.06
"""Omni-to-eye scale in the omni phases: the sim's random hand (±40 × 30 × 20 mm) moves the
tip ±2.4 × 1.8 × 1.2 mm about the working point (the default 0.115 doubles that)."""
PORT_EXEMPT_MM = IkConfig().port_exempt_m * 1e3
MARGIN_MM = IkConfig().eye_margin_m * 1e3 - 0.01
"""The IK's eye margin, less 0.01 mm for its linearisation within a tick."""


def dist_mm(a: Any, b: Any) -> float:
    return sum((x - y) ** 2 for x, y in zip(a, b, strict=True)) ** 0.5


def at_work_point(s: Any) -> bool:
    return dist_mm(s.tip.p_eye_mm, WORK_POINT_MM) < 0.1


def port_dist_mm(s: Any) -> float:
    """The tip's distance from the port (the eye frame's origin), mm."""
    return sum(x * x for x in s.tip.p_eye_mm) ** 0.5


def violates(s: Any) -> bool:
    """The RCM error over its alarm, or the tip past the IK's eye margin outside the port."""
    near_retina = s.retina_dist_mm < MARGIN_MM
    return s.rcm_err_mm > 0.05 or (near_retina and port_dist_mm(s) > PORT_EXEMPT_MM)


def min_retina(states: list[Any]) -> float | None:
    return round(min(s.retina_dist_mm for s in states), 4) if states else None


def hist_diff(a: dict[str, int], b: dict[str, int]) -> dict[str, int]:
    d = {k: v - b.get(k, 0) for k, v in a.items()}
    return {k: v for k, v in d.items() if v > 0}


def steal_ms() -> float:
    """CPU time the hypervisor took from this virtual machine since boot, all CPUs
    (``/proc/stat``'s steal column, in ms): the guest sees it as neither the tick's CPU nor
    its wait, so a stall it causes shows as ``blocked``."""
    with open("/proc/stat") as f:
        fields = f.readline().split()
    return int(fields[8]) * 1000.0 / os.sysconf("SC_CLK_TCK")


def tick_figures(s0: dict[str, Any], s1: dict[str, Any], since: float) -> dict[str, Any]:
    """The minute's tick time (wall), tick thread CPU and time runnable but off the CPU
    (p50, p99, max, ms) between two ``sher/bus/stats`` replies, and its slowest tick's
    breakdown (of the last 32 over 3 ms the server keeps, those that ended after ``since``,
    ``time.monotonic()``, which the server shares): whether a minute's dropped ticks (a
    backlog over ``loop.max_backlog_ms``) came from the tick's own work, from waiting for a
    core, or from one long stall."""
    bw = s1["hist_bin_ms"]
    out: dict[str, Any] = {}
    for name in ("tick_ms", "tick_cpu_ms", "tick_wait_ms", "lag_ms"):
        d = hist_diff(s1.get(f"{name}_hist", {}), s0.get(f"{name}_hist", {}))
        if not d:
            continue
        p50, p99 = Histogram.percentiles(d, (50, 99), bw)
        top = (max(int(k) for k in d) + 1) * bw
        out[name] = [round(p50, 3), round(p99, 3), round(top, 2)]
    slow = [t for t in s1.get("slow_ticks", []) if t["t_mono"] > since]
    out["slow_ticks"] = len(slow)
    out["slowest_tick"] = max(slow, key=lambda t: t["wall_ms"], default=None)
    return out


def violation(s: Any) -> dict[str, Any]:
    """What a violating state says about how the tip got there."""
    return {
        "t": round(s.t, 3),
        "mode": s.mode,
        "engaged": s.engaged,
        "safety": s.safety.state,
        "latched": [a.name for a in s.safety.latched],
        "retina_dist_mm": round(s.retina_dist_mm, 4),
        "rcm_err_mm": round(s.rcm_err_mm, 4),
        "tip_mm": [round(x, 3) for x in s.tip.p_eye_mm],
        "goal_mm": [round(x, 3) for x in s.goal.p_eye_mm],
        "requested_mm": [round(x, 3) for x in s.goal.requested_p_eye_mm],
        "modifications": list(s.goal.modifications),
        "ik_guard": s.ik_guard,
        "input": s.input.state,
        "tip_force_mN": round(s.forces.tip_mN, 2) if hasattr(s.forces, "tip_mN") else None,
    }


def p99(values: list[float]) -> float | None:
    if not values:
        return None
    v = sorted(values)
    return v[min(len(v) - 1, int(0.99 * len(v)))]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--no-viewer", action="store_true")
    ap.add_argument(
        "--rt-priority",
        type=int,
        default=10,
        help="SCHED_FIFO priority of the server loop and the bridge (as make run; 0: none)",
    )
    ap.add_argument("--log-dir", default="artifacts/bench-soak")
    args = ap.parse_args()
    log_dir = Path(args.log_dir)
    log_dir.mkdir(parents=True, exist_ok=True)
    ep = f"tcp/127.0.0.1:{free_port()}"
    uport = None if args.no_viewer else free_port()
    server = Proc(
        server_argv(ep, "--set", f"loop.rt_priority={args.rt_priority}", ui_port=uport),
        log_dir / "server.log",
        env={"SHER_BUS_TIMING": "1"},
    )
    z = session(ep)
    states = States(z)
    bridge: Proc | None = None
    pw = None
    per_minute: list[dict[str, Any]] = []
    try:
        states.wait(lambda s: True, 90.0)
        if uport is not None:
            from playwright.sync_api import sync_playwright

            from web_ui.browser import CHROMIUM, CHROMIUM_ARGS

            pw = sync_playwright().start()
            b = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            page = b.new_context(viewport={"width": 1400, "height": 860}).new_page()
            wait_http(f"http://127.0.0.1:{uport}", 90.0)
            page.goto(f"http://127.0.0.1:{uport}", timeout=60_000)
            page.locator("#sher-banner").wait_for(timeout=60_000)
        t0 = time.monotonic()
        rss_start = rss_mb(server.pid)
        end = t0 + args.minutes * 60
        minute_start, s_prev = t0, query(z, "sher/bus/stats")
        steal_prev = steal_ms()
        phase_k = 0
        event_seq = [0]
        phase_end = t0
        while time.monotonic() < end:
            now = time.monotonic()
            if now >= phase_end:
                if bridge is not None:
                    bridge.stop()
                    bridge = None
                # A HALT latched in the last phase (counted in "halts") is acknowledged, so
                # each phase starts NORMAL.
                query(z, "sher/cmd/reset")
                query(z, "sher/cmd/ack")
                if phase_k % 2 == 0:
                    # As a surgeon does: insert to a working point first, then teleoperate.
                    t_goal = time.monotonic()
                    query(z, "sher/cmd/goal", {"p_eye_mm": list(WORK_POINT_MM)})
                    try:
                        states.wait(
                            lambda s: dist_mm(s.tip.p_eye_mm, WORK_POINT_MM) < 0.1, 8.0, t_goal
                        )
                    except TimeoutError:
                        pass
                    query(z, "sher/cmd/scale", {"scale": MOTION_SCALE})
                    query(z, "sher/cmd/mode", {"mode": "omni"})
                    argv = bridge_cmd(
                        ep,
                        "--seed",
                        str(phase_k),
                        "--rt-priority",
                        str(args.rt_priority),
                        motion="random",
                    )
                    bridge = Proc(argv, log_dir / "bridge.log")
                else:
                    path = PATHS[(phase_k // 2) % len(PATHS)]
                    query(z, "sher/cmd/trajectory/start", {"path": path})
                phase_k += 1
                phase_end = now + PHASE_S
            if now - minute_start >= 60.0 or now >= end - 0.05:
                s1 = query(z, "sher/bus/stats")
                wall = now - minute_start
                items = states.since(minute_start)
                bw = s1["hist_bin_ms"]
                p2t = hist_diff(
                    s1.get("pose_to_tick_ms_hist", {}), s_prev.get("pose_to_tick_ms_hist", {})
                )
                (p2t99,) = Histogram.percentiles(p2t, (99,), bw) if p2t else (None,)
                inside = [s for _, s in items if port_dist_mm(s) > PORT_EXEMPT_MM]
                in_port = [s for _, s in items if port_dist_mm(s) <= PORT_EXEMPT_MM]
                bad = [s for _, s in items if violates(s)]
                viol = len(bad)
                halts: list[str] = []
                for _, s in items:
                    for e in s.safety.events:
                        entered = e.to_state in ("HALT", "ESTOP") and e.from_state != e.to_state
                        if e.seq > event_seq[0] and entered:
                            halts.append(f"{e.to_state}: {e.cause} (mode {s.mode})")
                        event_seq[0] = max(event_seq[0], e.seq)
                rtts = [
                    s.input.rtt_ms
                    for _, s in items
                    if s.mode == "omni" and s.engaged and s.input.rtt_ms is not None
                ]
                per_minute.append(
                    {
                        "minute": len(per_minute) + 1,
                        "rate_hz": round((s1["driver_ticks"] - s_prev["driver_ticks"]) / wall, 1),
                        "misses": s1["deadline_misses"] - s_prev["deadline_misses"],
                        "dropped": s1["dropped_ticks"] - s_prev["dropped_ticks"],
                        "rss_mb": round(rss_mb(server.pid), 1),
                        "violations": viol,
                        "violation_states": [violation(s) for s in bad[:3]],
                        "retina_dist_min_mm": min_retina(inside),
                        "port_zone_states": len(in_port),
                        "port_zone_retina_min_mm": min_retina(in_port),
                        "halts": sum("joint_limit" not in h for h in halts),
                        "halts_joint_limit": sum("joint_limit" in h for h in halts),
                        "halt_causes": sorted(set(halts))[:5],
                        "pose_to_tick_ms_p99": None if p2t99 is None else round(p2t99, 3),
                        "rtt_ms_p99": None if not rtts else round(p99(rtts) or 0.0, 2),
                        "states": len(items),
                        "ticks_p50_p99_max_ms": tick_figures(s_prev, s1, minute_start),
                        "steal_ms": round(steal_ms() - steal_prev),
                    }
                )
                print(json.dumps(per_minute[-1]), flush=True)
                states.trim(2000)
                minute_start, s_prev, steal_prev = now, s1, steal_ms()
            time.sleep(0.05)
        lat = [m["pose_to_tick_ms_p99"] for m in per_minute if m["pose_to_tick_ms_p99"] is not None]
        rtt = [m["rtt_ms_p99"] for m in per_minute if m["rtt_ms_p99"] is not None]
        result = {
            "minutes": round((time.monotonic() - t0) / 60, 2),
            "viewer": uport is not None,
            "rate_hz_min": min(m["rate_hz"] for m in per_minute),
            "misses": sum(m["misses"] for m in per_minute),
            # From the end of the first minute (start-up's buffers are filled by then); a
            # one-minute run has only its start to compare with.
            "rss_growth_mb": round(
                per_minute[-1]["rss_mb"]
                - (per_minute[0]["rss_mb"] if len(per_minute) > 1 else rss_start),
                1,
            ),
            "rss_start_mb": round(rss_start, 1),
            "violations": sum(m["violations"] for m in per_minute),
            "halts": sum(m["halts"] for m in per_minute),
            "halts_joint_limit": sum(m["halts_joint_limit"] for m in per_minute),
            "retina_dist_min_mm": min(
                (
                    m["retina_dist_min_mm"]
                    for m in per_minute
                    if m["retina_dist_min_mm"] is not None
                ),
                default=None,
            ),
            "latency_p99_ms_max": max(lat) if lat else None,
            "rtt_p99_ms_max": max(rtt) if rtt else None,
            "steal_ms": sum(m["steal_ms"] for m in per_minute),
            "server_alive": server.alive(),
            "per_minute": per_minute,
        }
        print(json.dumps(result), flush=True)
        return 0
    finally:
        if pw is not None:
            pw.stop()
        if bridge is not None:
            bridge.stop()
        server.stop()
        z.close()


if __name__ == "__main__":
    sys.exit(main())
