"""The machine's parallel floor: how much faster two independent runs go side by side than
one after the other, for the work a campaign's run does.

A campaign's speed-up (``bench/campaign_speedup.py``) can be no better than what this
machine gives two independent CPU-bound processes. This measures it without Ray, files or
a campaign: each process builds a headless ``ControlLoop`` (the evaluation's loop, with the
moving eye and the vessel task off) and steps it ``--ticks`` times, timing the steps alone
(imports and the model's build left out). One process alone, then two at once; the speed-up
is ``2 * t_alone / t_slower_of_the_two``. ``--pairs`` alternates which comes first.

The same is measured for a pure-Python loop (no numpy, no MuJoCo, no memory traffic): if it
too is far under 2, the two vCPUs share a physical core or the host takes them away, and
no code change reaches the target.

Prints one JSON object a pair, then ``{"loop_speedup_median", "python_speedup_median",
"loop_speedups", "python_speedups", "cpus"}``.
Run: ``python bench/parallel_floor.py [--pairs 3] [--ticks 3000]``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

LOOP_WORK = """
import sys, time
sys.path.insert(0, {root!r})
from server.config import ServerConfig
from server.loop import ControlLoop
loop = ControlLoop(ServerConfig())
loop.commands.set_goal([0.0, 1.0, -5.0])
loop.step(200)
t0 = time.perf_counter()
loop.step({ticks})
print(time.perf_counter() - t0)
"""

PYTHON_WORK = """
import time
t0 = time.perf_counter()
x = 0
for i in range({n}):
    x = (x * 31 + i) % 1000003
print(time.perf_counter() - t0)
"""


def timed(code: str, copies: int) -> list[float]:
    """Start ``copies`` processes of ``code`` at once; each one's own timing (s)."""
    procs = [
        subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
        for _ in range(copies)
    ]
    out = []
    for p in procs:
        stdout, _ = p.communicate()
        if p.returncode != 0:
            raise SystemExit(f"a worker exited with {p.returncode}")
        out.append(float(stdout.strip().splitlines()[-1]))
    return out


def speedup(code: str, alone_first: bool) -> dict[str, float]:
    if alone_first:
        alone = timed(code, 1)[0]
        both = timed(code, 2)
    else:
        both = timed(code, 2)
        alone = timed(code, 1)[0]
    return {"alone_s": alone, "both_s": max(both), "speedup": 2.0 * alone / max(both)}


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    ap.add_argument("--pairs", type=int, default=3)
    ap.add_argument("--ticks", type=int, default=3000)
    ap.add_argument("--python-iters", type=int, default=20_000_000)
    args = ap.parse_args()
    loop_code = LOOP_WORK.format(root=str(ROOT), ticks=args.ticks)
    py_code = PYTHON_WORK.format(n=args.python_iters)
    loops, pys = [], []
    for k in range(args.pairs):
        first = k % 2 == 0
        lp = speedup(loop_code, first)
        py = speedup(py_code, first)
        loops.append(lp["speedup"])
        pys.append(py["speedup"])
        print(json.dumps({"pair": k + 1, "loop": lp, "python": py}), flush=True)
    print(
        json.dumps(
            {
                "loop_speedup_median": round(statistics.median(loops), 3),
                "python_speedup_median": round(statistics.median(pys), 3),
                "loop_speedups": [round(x, 3) for x in loops],
                "python_speedups": [round(x, 3) for x in pys],
                "cpus": os.cpu_count(),
                "at": time.strftime("%Y-%m-%d %H:%M:%S"),
            }
        )
    )


if __name__ == "__main__":
    main()
