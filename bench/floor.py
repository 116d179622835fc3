"""The machine's floor: a bare 1 kHz Python loop, paced and scheduled as the server's loop is.

No MuJoCo, no Zenoh, no other thread: each period burns ``--work-us`` of the thread's own CPU
(``time.thread_time``) and waits with the server's ``Pacer``, under ``request_realtime`` at
``--rt-priority`` with the CPU latency bound held (``loop.cpu_latency_us`` 0), as
``python -m server --set loop.rt_priority=10`` runs its tick. Whatever this loop misses, or
how long its fixed work takes in wall time at worst, is the machine's (the hypervisor taking
the vCPU away, other processes), not the server's: the real-time benchmarks report it beside
their own figures (``bench/realtime.py``, ``bench/fuzz.py``: ``"machine"``).

Prints one JSON object: ``{"seconds", "work_us", "rt_sched", "deadline_miss_pct",
"work_ms_p50", "work_ms_p99", "work_ms_max", "stalls_over_5ms", "lag_ms_p99", "lag_ms_max"}``
(``work_ms``: the wall time of the fixed work; ``lag_ms``: how late periods ended).
Run: ``python bench/floor.py [--seconds 20] [--work-us 400]``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from server.protocol.realtime import Pacer, request_realtime  # noqa: E402

STALL_MS = 5.0
"""A period whose fixed work took longer than this (wall) counts as a stall (the fuzz
benchmark's target for the server's tick, ``bench/fuzz.py``)."""


def bare_loop(seconds: float, work_us: float, rt_priority: int) -> dict[str, Any]:
    """Run the bare loop in this thread; its figures."""
    rt = request_realtime(rt_priority, 0)
    try:
        pacer = Pacer(1e-3, max_backlog_s=0.02, spin_s=0.0 if rt.sched_fifo else 2e-4)
        n = int(seconds * 1000)
        work = np.empty(n)
        lag = np.empty(n)
        work_s = work_us * 1e-6
        for k in range(n):
            t0 = time.perf_counter()
            c_end = time.thread_time() + work_s
            while time.thread_time() < c_end:
                pass
            work[k] = time.perf_counter() - t0
            pacer.wait()
            lag[k] = pacer.lag_s
        misses = pacer.misses
    finally:
        rt.release()
    work_ms, lag_ms = work * 1e3, lag * 1e3
    return {
        "seconds": seconds,
        "work_us": work_us,
        "rt_sched": rt.sched_fifo,
        "deadline_miss_pct": round(100.0 * misses / n, 2),
        "work_ms_p50": round(float(np.percentile(work_ms, 50)), 3),
        "work_ms_p99": round(float(np.percentile(work_ms, 99)), 3),
        "work_ms_max": round(float(work_ms.max()), 2),
        "stalls_over_5ms": int((work_ms > STALL_MS).sum()),
        "lag_ms_p99": round(float(np.percentile(lag_ms, 99)), 3),
        "lag_ms_max": round(float(lag_ms.max()), 2),
    }


def machine_floor(seconds: float, work_us: float = 400.0, rt_priority: int = 10) -> dict[str, Any]:
    """``bare_loop`` in a process of its own (its scheduling and latency bound end with it)."""
    out = subprocess.run(
        [sys.executable, str(Path(__file__).resolve()), "--seconds", str(seconds),
         "--work-us", str(work_us), "--rt-priority", str(rt_priority)],
        capture_output=True, text=True, check=True, cwd=ROOT,
    )  # fmt: skip
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--work-us", type=float, default=400.0, help="CPU work per period")
    ap.add_argument("--rt-priority", type=int, default=10, help="SCHED_FIFO priority (0: none)")
    args = ap.parse_args()
    print(json.dumps(bare_loop(args.seconds, args.work_us, args.rt_priority)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
