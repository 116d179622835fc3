"""CPU profile of the control tick, headless, in omni mode with teleoperation engaged.

Builds ``ControlLoop`` without a bus and feeds it what the bus would: before each tick one
valid Omni pose of the sim bridge's ``circle`` motion (encoded as the bridge encodes it,
outside the timed tick, with the force sequence echoed two ticks late), liveliness, and an
IO whose ``feedback`` encodes the force and whose ``publish`` encodes ``sher/state`` as the
bus does. The clutch is pressed and released at 0.1-0.2 s, so teleoperation engages; only
engaged ticks after ``--warmup`` are measured.

Every stage boundary is stamped with the thread's CPU clock (``time.thread_time_ns``, the
loop's ``stage_clock`` hook), so preemption by other processes does not count. Prints a
table of per-stage and whole-tick CPU µs (p50, p99, mean), then one JSON object as its last
line. ``--profile`` runs the measured ticks under cProfile and prints the top 30 by
cumulative and by own time. Run: ``python bench/tick_profile.py [--ticks 5000]``.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import pstats
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from haptics_bridge.devices.sim import SimOmni, SimOmniConfig, parse_button_schedule  # noqa: E402
from server.config import ServerConfig  # noqa: E402
from server.loop import STAGES, ControlLoop, to_state  # noqa: E402
from server.loop.driver import tune_gc  # noqa: E402
from server.protocol import encode_force, encode_pose, encode_state  # noqa: E402

ECHO_TICKS = 2


class BenchIO:
    """The bus's work inside the tick, without Zenoh: force and state are encoded, not sent."""

    def __init__(self, loop: ControlLoop) -> None:
        self.loop = loop
        self.pending: bytes | None = None
        self.force_seq = 0
        self.sent_at_tick: dict[int, int] = {}
        self.states = 0

    def poll(self) -> None:
        if self.pending is not None:
            self.loop.offer_pose(self.pending)
            self.pending = None

    def feedback(self, f_N: np.ndarray, active: bool) -> None:
        encode_force(seq=self.force_seq, f_N=f_N.tolist(), engaged=active)
        self.loop.teleop_input.on_force_sent(self.force_seq, self.loop.clock())
        self.sent_at_tick[self.loop.tick_count] = self.force_seq
        self.force_seq += 1

    def publish(self, snapshot: Any) -> None:
        encode_state(to_state(snapshot))
        self.states += 1


def pose_for(loop: ControlLoop, bio: BenchIO, device: SimOmni, seq: int) -> bytes:
    p, q, b = device.read(loop.t)
    return encode_pose(
        seq=seq,
        t_ns=int(loop.t * 1e9),
        p_m=p.tolist(),
        q_wxyz=q.tolist(),
        clutch=b.clutch,
        grip=b.grip,
        force_seq=bio.sent_at_tick.pop(loop.tick_count - ECHO_TICKS, None),
    )


def run(ticks: int, warmup: int, profile: bool) -> dict[str, Any]:
    loop = ControlLoop(ServerConfig())
    bio = BenchIO(loop)
    loop.io = bio
    loop.stage_clock = time.thread_time_ns
    assert loop.commands.set_mode("omni") is not None
    loop.offer_liveliness(True)
    device = SimOmni(
        SimOmniConfig(motion="circle", buttons=parse_button_schedule("clutch:0.1-0.2"))
    )
    tune_gc(loop.config.loop.gc_threshold0)
    seq = 0

    def one() -> None:
        nonlocal seq
        bio.pending = pose_for(loop, bio, device, seq)
        seq += 1
        loop.tick()

    for _ in range(warmup):
        one()
    if not loop.mapper.engaged:
        raise SystemExit("teleoperation did not engage during the warm-up")
    n = min(ticks, len(loop.times.stamps))
    rows = []
    tick_cpu = np.empty(ticks)
    prof = cProfile.Profile() if profile else None
    if prof is not None:
        prof.enable()
    t0 = time.thread_time()
    for k in range(ticks):
        one()
        tick_cpu[k] = (loop.times._row[-1] - loop.times._row[0]) * 1e-3
        if ticks - k <= n:
            rows.append(loop.times._row.copy())
    cpu_s = time.thread_time() - t0
    if prof is not None:
        prof.disable()
    engaged = loop.mapper.engaged and loop.safety.state.name == "NORMAL"
    d = np.diff(np.array(rows), axis=1) * 1e-3
    stages = {
        name: {
            "p50": round(float(np.percentile(d[:, i], 50)), 1),
            "p99": round(float(np.percentile(d[:, i], 99)), 1),
            "mean": round(float(d[:, i].mean()), 1),
        }
        for i, name in enumerate(STAGES)
    }
    out = {
        "ticks": ticks,
        "engaged_at_end": bool(engaged),
        "safety": loop.safety.state.name,
        "tick_cpu_us": {
            "p50": round(float(np.percentile(tick_cpu, 50)), 1),
            "p99": round(float(np.percentile(tick_cpu, 99)), 1),
            "mean": round(float(tick_cpu.mean()), 1),
        },
        "loop_cpu_us_per_tick": round(cpu_s / ticks * 1e6, 1),
        "stages_cpu_us": stages,
        "states_encoded": bio.states,
    }
    if prof is not None:
        for key in ("cumulative", "tottime"):
            buf = io.StringIO()
            pstats.Stats(prof, stream=buf).sort_stats(key).print_stats(30)
            print(buf.getvalue())
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--ticks", type=int, default=5000)
    ap.add_argument("--warmup", type=int, default=500)
    ap.add_argument("--profile", action="store_true", help="cProfile the measured ticks")
    args = ap.parse_args()
    out = run(args.ticks, args.warmup, args.profile)
    print(f"{'stage':<10}{'p50 µs':>9}{'p99 µs':>9}{'mean µs':>9}")
    for name, s in out["stages_cpu_us"].items():
        print(f"{name:<10}{s['p50']:>9}{s['p99']:>9}{s['mean']:>9}")
    t = out["tick_cpu_us"]
    print(f"{'tick':<10}{t['p50']:>9}{t['p99']:>9}{t['mean']:>9}")
    print(json.dumps(out))


if __name__ == "__main__":
    main()
