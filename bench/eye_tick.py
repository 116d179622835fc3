"""The tick's CPU cost with the moving eye and the adaptive RCM policy, in-process.

    python bench/eye_tick.py [--ticks 4000] [--rounds 3]

Holds the tip 1.5 mm above the posterior pole and times ``ControlLoop.step`` in thread CPU
time (``time.thread_time``: what the tick costs, not what the loaded machine lets it have)
for: the registered policy with a still eye (the old behaviour), the adaptive policy under
the scripted patient motion, and the same with the vessel task scoring. Rounds interleave
the variants so that a change in machine load touches them alike; the table gives the
median over rounds of the mean per tick, and the ratio to the first variant. Another tree
(e.g. 89c5687): ``PYTHONPATH=<tree> python bench/eye_tick.py`` from inside it.
"""

from __future__ import annotations

import argparse
import statistics
import time
from typing import Any

import numpy as np

from server.config import ServerConfig, merge
from server.loop.control import ControlLoop

VARIANTS: dict[str, dict] = {
    "registered, still eye": {},
    "adaptive, scripted motion": {"rcm": {"policy": "adaptive"}, "patient": {"motion": "scripted"}},
    "adaptive, motion, task": {"rcm": {"policy": "adaptive"}, "patient": {"motion": "scripted"}},
}


def _loop(overrides: dict, task: bool) -> ControlLoop:
    loop = ControlLoop(merge(ServerConfig(), overrides))
    target = loop.eye.center_eye + np.array([0.0, 0.0, -(loop.eye.retina_radius - 1.5e-3)])
    # The patient is the plant's (loop.robot) since the plant seam; a tree from before it
    # (e.g. 89c5687, run with PYTHONPATH=<tree>) holds it on the loop.
    robot: Any = getattr(loop, "robot", None)
    if robot is not None:
        motion, start = robot.motion, robot.start_motion
    else:
        patient: Any = getattr(loop, "patient")  # noqa: B009 (absent from this tree's type)
        motion, start = patient.motion, lambda m: patient.start(m, loop.t)
    start("still")
    loop.apply("goal", {"p_eye_mm": tuple(target * 1e3), "dir": (0.0, 0.0, -1.0)})
    loop.step(5000)
    start(motion)
    if task:
        loop.apply("task/start", {"fixture": True})
    return loop


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--ticks", type=int, default=4000)
    p.add_argument("--rounds", type=int, default=3)
    args = p.parse_args()
    loops = {name: _loop(o, task=name.endswith("task")) for name, o in VARIANTS.items()}
    per_tick: dict[str, list[float]] = {name: [] for name in loops}
    for _ in range(args.rounds):
        for name, loop in loops.items():
            t0 = time.thread_time()
            loop.step(args.ticks)
            per_tick[name].append((time.thread_time() - t0) / args.ticks * 1e3)
    base = statistics.median(per_tick[next(iter(loops))])
    print(f"{'variant':<28} {'ms/tick (CPU)':>14} {'ratio':>7} {'added µs':>9}")
    for name, values in per_tick.items():
        m = statistics.median(values)
        print(f"{name:<28} {m:>14.3f} {m / base:>7.3f} {(m - base) * 1e3:>9.1f}")


if __name__ == "__main__":
    main()
