"""CPU profile of the control tick, headless, in omni mode with teleoperation engaged.

Builds ``ControlLoop`` without a bus and feeds it what the bus would: before each tick one
valid Omni pose of the sim bridge's ``circle`` motion (encoded as the bridge encodes it,
outside the timed tick, with the force sequence echoed two ticks late), liveliness, and an
IO whose ``feedback`` encodes the force and whose ``publish`` encodes ``sher/state`` as the
bus does. The clutch is pressed and released at 0.1-0.2 s, so teleoperation engages; only
engaged ticks after ``--warmup`` are measured.

Every stage boundary is stamped with the thread's CPU clock (``time.thread_time_ns``, the
loop's ``stage_clock`` hook), so preemption by other processes does not count (their load
still slows the tick through shared caches). Prints a table of per-stage and whole-tick CPU
µs (p50, p99, mean), the tick's also per kind of tick (plain, sensing, snapshot, both: so
the tail's cause is visible), then one JSON object as its last line. ``--profile`` runs the measured
ticks under cProfile and prints the top 30 by cumulative and by own time.

``--against DIR`` compares with another source tree (e.g. ``git worktree add /tmp/base
<commit>``): each tree's loop runs in its own process and the two alternate in blocks of
``--block`` ticks, so both see the same machine load; the JSON line then holds both
(``"this"``, ``"against"``) and their ratio. Run:
``python bench/tick_profile.py [--ticks 5000] [--against DIR]``.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import os
import pstats
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
ECHO_TICKS = 2
STAGES = ("input", "shaping", "ik", "sim", "sensing", "safety", "publish")
"""``server.loop.stats.STAGES`` (spelled out: a worker imports the tree it measures)."""


class Bench:
    """One engaged omni loop of the tree on ``sys.path``, ticked in blocks."""

    def __init__(self, warmup: int) -> None:
        from haptics_bridge.devices.sim import SimOmni, SimOmniConfig, parse_button_schedule
        from server.config import ServerConfig
        from server.loop import ControlLoop, to_state
        from server.loop.driver import tune_gc
        from server.protocol import encode_force, encode_pose, encode_state

        self._encode_pose = encode_pose
        loop = self.loop = ControlLoop(ServerConfig())
        # The arm's controller: ``loop.arms[0]`` since the per-arm controller (#28); an
        # older tree (``--against``) holds its parts on the loop itself.
        self.arm: Any = loop.arms[0] if hasattr(loop, "arms") else loop
        arm = self.arm
        self.sent_at_tick: dict[int, int] = {}
        self.force_seq = 0
        self.pending: bytes | None = None
        self.states = 0

        bench = self

        class BenchIO:
            """The bus's work inside the tick, without Zenoh: force and state encoded."""

            def poll(self) -> None:
                if bench.pending is not None:
                    loop.offer_pose(bench.pending)
                    bench.pending = None

            def feedback(self, f_N: np.ndarray, active: bool) -> None:
                encode_force(seq=bench.force_seq, f_N=f_N.tolist(), engaged=active)
                arm.teleop_input.on_force_sent(bench.force_seq, loop.clock())
                bench.sent_at_tick[loop.tick_count] = bench.force_seq
                bench.force_seq += 1

            def publish(self, snapshot: Any) -> None:
                encode_state(to_state(snapshot))
                bench.states += 1

        loop.io = BenchIO()
        loop.stage_clock = time.thread_time_ns
        assert loop.commands.set_mode("omni") is not None
        loop.offer_liveliness(True)
        self.device = SimOmni(
            SimOmniConfig(motion="circle", buttons=parse_button_schedule("clutch:0.1-0.2"))
        )
        tune_gc(loop.config.loop.gc_threshold0)
        self.seq = 0
        for _ in range(warmup):
            self.one()
        if not arm.mapper.engaged:
            raise SystemExit("teleoperation did not engage during the warm-up")

    def one(self) -> None:
        loop = self.loop
        p, q, b = self.device.read(loop.t)
        self.pending = self._encode_pose(
            seq=self.seq,
            t_ns=int(loop.t * 1e9),
            p_m=p.tolist(),
            q_wxyz=q.tolist(),
            clutch=b.clutch,
            grip=b.grip,
            force_seq=self.sent_at_tick.pop(loop.tick_count - ECHO_TICKS, None),
        )
        self.seq += 1
        loop.tick()

    def block(self, n: int) -> np.ndarray:
        """Run n ticks; their stage boundaries, ns of thread CPU, and each tick's kind (the
        last column, ``KINDS``), shape (n, 9)."""
        loop = self.loop
        sense_every = loop.config.loop.sense_every
        snapshot_every = loop.config.loop.snapshot_every
        rows = np.empty((n, len(STAGES) + 2), dtype=np.int64)
        for k in range(n):
            count = loop.tick_count
            sensing = count % sense_every == 0
            snapshot = (count + 1) % snapshot_every == 0
            self.one()
            rows[k, :-1] = loop.times._row
            rows[k, -1] = int(sensing) + 2 * int(snapshot)
        return rows

    def status(self) -> dict[str, Any]:
        return {
            "engaged_at_end": bool(self.arm.mapper.engaged),
            "safety": self.arm.safety.state.name,
            "states_encoded": self.states,
        }


KINDS = ("plain", "sensing", "snapshot", "sensing+snapshot")
"""A tick's kind: whether it reads the FBG and estimates (every ``loop.sense_every``-th),
whether it builds and encodes the state (every ``loop.snapshot_every``-th), both, or
neither; the periodic work should not pile onto one kind."""


def summarize(rows: np.ndarray) -> dict[str, Any]:
    kind, rows = rows[:, -1], rows[:, :-1]
    d = np.diff(rows, axis=1) * 1e-3
    tick = (rows[:, -1] - rows[:, 0]) * 1e-3

    def stats(x: np.ndarray) -> dict[str, float]:
        p50, p99 = np.percentile(x, [50, 99])
        return {
            "p50": round(float(p50), 1),
            "p99": round(float(p99), 1),
            "mean": round(float(x.mean()), 1),
        }

    return {
        "ticks": len(rows),
        "tick_cpu_us": stats(tick),
        "stages_cpu_us": {name: stats(d[:, i]) for i, name in enumerate(STAGES)},
        "tick_cpu_us_by_kind": {
            name: {"ticks": int(np.sum(kind == i)), **stats(tick[kind == i])}
            for i, name in enumerate(KINDS)
            if np.any(kind == i)
        },
    }


def table(title: str, s: dict[str, Any]) -> None:
    print(f"{title}\n{'stage':<10}{'p50 µs':>9}{'p99 µs':>9}{'mean µs':>9}")
    for name, v in [*s["stages_cpu_us"].items(), ("tick", s["tick_cpu_us"])]:
        print(f"{name:<10}{v['p50']:>9}{v['p99']:>9}{v['mean']:>9}")
    for name, v in s["tick_cpu_us_by_kind"].items():
        print(f"  {name + ' ticks':<24}{v['p50']:>9}{v['p99']:>9}{v['mean']:>9}  ({v['ticks']})")


def worker(warmup: int) -> None:
    """Serve blocks over stdin/stdout: a line ``n`` runs n ticks, answered by one JSON line."""
    bench = Bench(warmup)
    print(json.dumps({"ready": True}), flush=True)
    for line in sys.stdin:
        n = int(line)
        if n <= 0:
            print(json.dumps(bench.status()), flush=True)
            return
        print(json.dumps(bench.block(n).tolist()), flush=True)


class Worker:
    def __init__(self, tree: Path, warmup: int) -> None:
        env = dict(os.environ, PYTHONPATH=str(tree))
        self.proc = subprocess.Popen(
            [sys.executable, str(Path(__file__).resolve()), "--worker", "--tree", str(tree),
             "--warmup", str(warmup)],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env, cwd=tree,
        )  # fmt: skip
        self.rows: list[np.ndarray] = []
        assert json.loads(self._ask(None))["ready"]

    def _ask(self, n: int | None) -> str:
        assert self.proc.stdin is not None and self.proc.stdout is not None
        if n is not None:
            self.proc.stdin.write(f"{n}\n")
            self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:
            raise SystemExit(f"worker exited with {self.proc.wait()}")
        return line

    def block(self, n: int) -> None:
        self.rows.append(np.array(json.loads(self._ask(n)), dtype=np.int64))

    def finish(self) -> dict[str, Any]:
        status = json.loads(self._ask(0))
        self.proc.wait()
        return {**summarize(np.concatenate(self.rows)), **status}


def compare(ticks: int, warmup: int, block: int, against: Path) -> dict[str, Any]:
    this, other = Worker(ROOT, warmup), Worker(against.resolve(), warmup)
    for k in range(max(1, ticks // block)):
        for w in (this, other) if k % 2 == 0 else (other, this):
            w.block(block)
    a, b = this.finish(), other.finish()
    table(f"this tree ({ROOT})", a)
    table(f"against ({against})", b)
    ratio = {
        name: round(
            a["stages_cpu_us"][name]["mean"] / max(b["stages_cpu_us"][name]["mean"], 1e-9), 3
        )
        for name in STAGES
    }
    ratio["tick_p50"] = round(a["tick_cpu_us"]["p50"] / b["tick_cpu_us"]["p50"], 3)
    ratio["tick_mean"] = round(a["tick_cpu_us"]["mean"] / b["tick_cpu_us"]["mean"], 3)
    print("this / against (stage means; tick p50 and mean):", ratio)
    return {"this": a, "against": b, "ratio": ratio, "against_tree": str(against)}


def single(ticks: int, warmup: int, profile: bool) -> dict[str, Any]:
    sys.path.insert(0, str(ROOT))
    bench = Bench(warmup)
    prof = cProfile.Profile() if profile else None
    if prof is not None:
        prof.enable()
    rows = bench.block(ticks)
    if prof is not None:
        prof.disable()
        for key in ("cumulative", "tottime"):
            buf = io.StringIO()
            pstats.Stats(prof, stream=buf).sort_stats(key).print_stats(30)
            print(buf.getvalue())
    out = {**summarize(rows), **bench.status()}
    table(f"this tree ({ROOT})", out)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n")[0])
    ap.add_argument("--ticks", type=int, default=5000)
    ap.add_argument("--warmup", type=int, default=500)
    ap.add_argument("--profile", action="store_true", help="cProfile the measured ticks")
    ap.add_argument("--against", type=Path, help="another source tree to compare with")
    ap.add_argument("--block", type=int, default=250, help="ticks per alternation (--against)")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--tree", type=Path, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        sys.path.insert(0, str(args.tree))
        worker(args.warmup)
        return
    if args.against is not None:
        out = compare(args.ticks, args.warmup, args.block, args.against)
    else:
        out = single(args.ticks, args.warmup, args.profile)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
