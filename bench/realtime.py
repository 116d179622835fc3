"""Real time as a user runs it: the server, the sim bridge engaged in omni mode, a browser.

Starts ``python -m server`` (page on), switches it to omni mode, starts the sim bridge
(``--motion circle``; its clutch press engages teleoperation), opens one headless Chromium
page on the UI and measures for ``--seconds`` (30); then the same without the browser
(``--no-ui``). With ``--compare-rt`` (the default) both runs are repeated with real-time
scheduling off (``loop.rt_priority=0``, the bridge's ``--rt-priority 0``).

Everything is measured over the same interval, from the server's own run-long histograms
(``sher/bus/stats``: whole-tick time, lateness against the slot, pose -> tick latency) and
its state stream (simulated vs wall time, the page's frame count):

- ``rate_hz``: ticks per wall second; ``sim_over_wall``: simulated per wall second;
- ``deadline_miss_pct``: ticks that ended after their 1 ms slot;
- ``tick_ms_p50``/``p99``: first line of the tick to the last (snapshot, records and
  publishing included); ``lag_ms_p99``: how late ticks ended;
- ``pose_to_tick_ms_p99``: the bridge's ``t_ns`` of the newest pose a tick consumed, to that
  tick (one host, one ``CLOCK_MONOTONIC``);
- ``ui_hz``: frames the page's process pushed to the browser per second;
- ``engaged_pct``, ``disengages``, ``disengaged`` (the reasons given), ``rtt_ms_p99``,
  ``rtt_ms_max``: from the newest state every 50 ms (teleoperation engaged, and the
  force -> pose round trip the input watchdog checks).

First, alone on the machine, ``bench/floor.py`` for ``--floor-seconds`` (20): a bare paced
Python loop with 0.4 ms of fixed CPU work per 1 ms period under the same real-time set-up
(``"machine"``: its deadline misses and the worst wall time of its fixed work). What it
misses is the machine's (the hypervisor, other processes), the floor under the server's
``deadline_miss_pct`` and tick times.

The last line is one JSON object. Run: ``python bench/realtime.py [--seconds 30]``.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import zenoh

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from floor import machine_floor  # noqa: E402
from stack import free_port, query, session, wait_http  # noqa: E402

from server.loop.stats import Histogram  # noqa: E402
from server.protocol import decode_state  # noqa: E402
from web_ui.browser import CHROMIUM, CHROMIUM_ARGS  # noqa: E402

PY = sys.executable


def diff(after: dict[str, int], before: dict[str, int]) -> dict[str, int]:
    out = {k: v - before.get(k, 0) for k, v in after.items()}
    return {k: v for k, v in out.items() if v > 0}


def run(
    *, browser: bool, rt: bool, seconds: float, log_dir: Path, settings: tuple[str, ...] = ()
) -> dict[str, Any]:
    zport, uport = free_port(), free_port()
    endpoint = f"tcp/127.0.0.1:{zport}"
    tag = f"{'browser' if browser else 'headless'}-{'rt' if rt else 'nort'}"
    env = {**os.environ, "SHER_BUS_TIMING": "1", "PYTHONUNBUFFERED": "1"}
    argv = [PY, "-m", "server", "--zenoh-listen", endpoint, "--port", str(uport)]
    argv += ["--set", f"loop.rt_priority={10 if rt else 0}"]
    for item in settings:
        argv += ["--set", item]
    if not browser:
        argv.append("--no-ui")
    logs = [open(log_dir / f"{tag}-{n}.log", "w") for n in ("server", "bridge")]
    server = subprocess.Popen(argv, cwd=ROOT, env=env, stdout=logs[0], stderr=subprocess.STDOUT)
    procs = [server]
    z = session(connect=endpoint)
    pw = page = None
    try:
        states = z.declare_subscriber("sher/state", zenoh.handlers.RingChannel(100_000))
        deadline = time.monotonic() + 60
        while states.try_recv() is None:
            if time.monotonic() > deadline or server.poll() is not None:
                raise RuntimeError(f"server did not start: see {logs[0].name}")
            time.sleep(0.05)
        if query(z, "sher/cmd/mode", {"mode": "omni"}).get("ok") is not True:
            raise RuntimeError("mode omni refused")
        if browser:
            from playwright.sync_api import sync_playwright

            wait_http(f"http://127.0.0.1:{uport}", 120.0)
            pw = sync_playwright().start()
            b = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            page = b.new_context(viewport={"width": 1400, "height": 860}).new_page()
            page.goto(f"http://127.0.0.1:{uport}", timeout=60_000)
            page.locator("#sher-banner").wait_for(timeout=60_000)
        # The bridge starts after the page is up: a page load's CPU burst can stall the
        # stream past its lease, and the sim bridge clicks its clutch only once.
        bridge_argv = [PY, "-m", "haptics_bridge", "--device", "sim", "--motion", "circle"]
        bridge_argv += ["--connect", endpoint, "--duration", str(seconds + 30)]
        bridge_argv += ["--rt-priority", "10" if rt else "0"]  # As the server.
        bridge = subprocess.Popen(
            bridge_argv,
            cwd=ROOT,
            env=env,
            stdout=logs[1],
            stderr=subprocess.STDOUT,
        )
        procs.append(bridge)
        # Engaged (the bridge's clutch press and release), then a second to settle.
        engaged_by = time.monotonic() + 20
        engaged_at_start = False
        while time.monotonic() < engaged_by:  # Measured anyway if it never engages.
            last = None
            while (s := states.try_recv()) is not None:
                last = s
            if last is not None and decode_state(last.payload.to_bytes()).engaged:
                engaged_at_start = True
                break
            time.sleep(0.05)
        time.sleep(1.0)

        def mark() -> tuple[float, dict[str, Any], Any, dict[str, Any] | None]:
            stats = query(z, "sher/bus/stats")
            ui = query(z, f"sher/ui/{uport}/info") if browser else None
            newest = None
            deadline = time.monotonic() + 2.0
            # The newest state, waiting for one if the last drain took them all (a loaded
            # machine without real time can go 10 ms and more between states).
            while True:
                if (s := states.try_recv()) is not None:
                    newest = s
                elif newest is not None or time.monotonic() > deadline:
                    break
                else:
                    time.sleep(0.005)
            state = decode_state(newest.payload.to_bytes()) if newest is not None else None
            return time.monotonic(), stats, state, ui

        w0, s0, st0, ui0 = mark()
        engaged: list[bool] = []
        rtts: list[float] = []
        reasons: set[str] = set()
        while time.monotonic() < w0 + seconds:  # The newest state every 50 ms.
            time.sleep(0.05)
            newest = None
            while (s := states.try_recv()) is not None:
                newest = s
            if newest is not None:
                st = decode_state(newest.payload.to_bytes())
                engaged.append(st.engaged)
                if st.input.rtt_ms is not None:
                    rtts.append(st.input.rtt_ms)
                if st.input.disengaged:
                    reasons.add(st.input.disengaged)
        w1, s1, st1, ui1 = mark()
        assert st0 is not None and st1 is not None
        wall = w1 - w0
        ticks = s1["driver_ticks"] - s0["driver_ticks"]
        bw = s1["hist_bin_ms"]
        tick50, tick99 = Histogram.percentiles(
            diff(s1["tick_ms_hist"], s0["tick_ms_hist"]), (50, 99), bw
        )
        (lag99,) = Histogram.percentiles(diff(s1["lag_ms_hist"], s0["lag_ms_hist"]), (99,), bw)
        (p2t99,) = Histogram.percentiles(
            diff(s1["pose_to_tick_ms_hist"], s0["pose_to_tick_ms_hist"]), (99,), bw
        )
        out: dict[str, Any] = {
            "rate_hz": round(ticks / wall, 1),
            "sim_over_wall": round((st1.t - st0.t) / wall, 4),
            "deadline_miss_pct": round(
                100.0 * (s1["deadline_misses"] - s0["deadline_misses"]) / max(ticks, 1), 2
            ),
            "tick_ms_p50": round(tick50, 3),
            "tick_ms_p99": round(tick99, 3),
            "lag_ms_p99": round(lag99, 3),
            "pose_to_tick_ms_p99": round(p2t99, 3),
            "engaged_at_start": engaged_at_start,
            "engaged_at_end": st1.engaged,
            "engaged_pct": round(100.0 * sum(engaged) / max(len(engaged), 1), 1),
            "disengages": sum(a and not b for a, b in itertools.pairwise(engaged)),
            "disengaged": sorted(reasons)[:3],
            "rtt_ms_p99": round(sorted(rtts)[int(0.99 * (len(rtts) - 1))], 2) if rtts else None,
            "rtt_ms_max": round(max(rtts), 2) if rtts else None,
            "safety": st1.safety.state,
            "dropped_ticks": s1["dropped_ticks"] - s0["dropped_ticks"],
            "rt_sched": st1.loop.rt_sched,
            "stages_us_p50": s1["stages_us_p50"],
        }
        if ui0 is not None and ui1 is not None:
            out["ui_hz"] = round((ui1["stats"]["frames"] - ui0["stats"]["frames"]) / wall, 1)
        return out
    finally:
        if pw is not None:
            pw.stop()
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
        z.close()
        for f in logs:
            f.close()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--no-compare-rt", action="store_true", help="skip the runs without RT")
    ap.add_argument("--log-dir", default=str(ROOT / "artifacts" / "bench-realtime"))
    ap.add_argument(
        "--headless-only", action="store_true", help="only the runs without the browser"
    )
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a server setting for every run, e.g. --set loop.io_nice=0 (repeatable)",
    )
    ap.add_argument(
        "--floor-seconds",
        type=float,
        default=20.0,
        help="first run the bare loop of bench/floor.py this long (0: not at all)",
    )
    args = ap.parse_args()
    log_dir = Path(args.log_dir)
    log_dir.mkdir(parents=True, exist_ok=True)
    result: dict[str, Any] = {}
    if args.floor_seconds > 0:
        result["machine"] = machine_floor(args.floor_seconds)
        print(f"machine: {json.dumps(result['machine'])}", flush=True)
    for rt in (True,) if args.no_compare_rt else (True, False):
        runs = {}
        for browser in (False,) if args.headless_only else (True, False):
            r = run(
                browser=browser,
                rt=rt,
                seconds=args.seconds,
                log_dir=log_dir,
                settings=tuple(args.set),
            )
            name = "browser" if browser else "headless"
            print(f"{name} rt={rt}: {json.dumps(r)}", flush=True)
            runs[name] = r
        if rt:
            if "browser" in runs:
                result["browser"] = {
                    k: v for k, v in runs["browser"].items() if k != "stages_us_p50"
                }
            result["headless"] = {
                k: v for k, v in runs["headless"].items() if k not in ("stages_us_p50", "ui_hz")
            }
            result["stages_us_p50"] = runs["headless"]["stages_us_p50"]
            result["rt_sched"] = runs["headless"]["rt_sched"]
        else:
            result["without_rt"] = {
                name: {k: v for k, v in r.items() if k != "stages_us_p50"}
                for name, r in runs.items()
            }
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
