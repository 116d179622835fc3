"""Real time: pace the loop by the wall clock, in one thread, with a bounded catch-up.

Simulated time tracks the wall clock. A tick that starts late is followed by the next at
once (no sleep) until the loop is back on schedule; a backlog longer than
``loop.max_backlog_ms`` cannot be made up without a burst, so it is dropped, counted
(``dropped_ticks``) and shows as a real-time factor below 1. Nothing is silently absorbed:
every second the driver reports the tick rate, simulated seconds per wall second, the
largest lag behind schedule in that second, and the deadline misses (ticks that ended
after their slot).

Where the OS allows it the loop's thread runs under SCHED_FIFO at ``loop.rt_priority`` with
memory locked, and says in its log and state when it could not (it works either way).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import logging
import math
import os
import sys
import threading
import time
from dataclasses import dataclass

from server.loop.control import ControlLoop
from server.loop.snapshot import LoopStats
from server.loop.stats import HIST_BIN_MS, Histogram

log = logging.getLogger("server.loop")

SPIN_S = 1.5e-4
"""The last part of a wait is spun, not slept: a sleep wakes up to ~0.1 ms late."""


def tune_gc(threshold0: int) -> None:
    """Process-wide GC policy for a running loop (``loop.gc_threshold0``; 0: no change).

    Start-up objects (models, configuration, meshes) move to the permanent generation, so
    no collection traverses them again, and the youngest generation is collected after
    ``threshold0`` allocations instead of 700. A tick frees what it allocates by reference
    counting; the collector only has to find cycles, which the tick does not make.
    """
    if threshold0 <= 0:
        return
    gc.collect()
    gc.freeze()
    _, t1, t2 = gc.get_threshold()
    gc.set_threshold(threshold0, max(t1, 20), max(t2, 20))


@dataclass(frozen=True)
class RtSetup:
    """What real-time set-up the calling thread got."""

    sched_fifo: bool
    memory_locked: bool
    detail: str


def request_realtime(priority: int) -> RtSetup:
    """SCHED_FIFO for the calling thread and mlockall, where allowed (0: do not ask)."""
    if priority <= 0:
        return RtSetup(False, False, "real-time scheduling not requested (loop.rt_priority 0)")
    notes = []
    fifo = False
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        fifo = True
    except (OSError, AttributeError) as e:
        notes.append(f"SCHED_FIFO refused ({e}); needs CAP_SYS_NICE or an rtprio limit")
    locked = False
    libc_name = ctypes.util.find_library("c")
    if libc_name:
        libc = ctypes.CDLL(libc_name, use_errno=True)
        mcl_current, mcl_future = 1, 2
        if libc.mlockall(mcl_current | mcl_future) == 0:
            locked = True
        else:
            notes.append(f"mlockall refused (errno {ctypes.get_errno()})")
    detail = "; ".join(notes) or f"SCHED_FIFO priority {priority}, memory locked"
    return RtSetup(fifo, locked, detail)


class RealtimeDriver:
    """Runs the loop at its rate: ``run()`` in the calling thread, or ``start()`` a thread."""

    def __init__(self, loop: ControlLoop):
        self.loop = loop
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._t0 = time.monotonic()
        loop.clock = lambda: time.monotonic() - self._t0
        self.misses = 0
        self.dropped = 0
        self.ticks = 0
        self.rt = RtSetup(False, False, "not started")
        self.lag_hist = Histogram(HIST_BIN_MS)
        """How late each tick ended against its slot, ms (0 when on time), whole run."""

    def start(self) -> RealtimeDriver:
        """Run in a daemon thread (tests, benchmarks with other work in the process)."""
        self._thread = threading.Thread(target=self.run, name="control-loop", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)

    def run(self, stop: threading.Event | None = None, *, duration_s: float | None = None) -> None:
        """Tick until ``stop()``, ``stop`` is set or ``duration_s`` has passed; the loop's one
        thread in steady state."""
        cfg = self.loop.config.loop
        sys.setswitchinterval(cfg.gil_switch_interval_s)
        tune_gc(cfg.gc_threshold0)
        self.rt = request_realtime(cfg.rt_priority)
        (log.info if self.rt.sched_fifo else log.warning)("control loop: %s", self.rt.detail)
        stop = stop or self._stop
        loop = self.loop
        dt = loop.dt
        max_backlog = cfg.max_backlog_ms * 1e-3
        clock = time.perf_counter
        next_t = clock()
        window_start, window_ticks, lag_max = next_t, 0, 0.0
        end_t = math.inf if duration_s is None else next_t + duration_s
        while not stop.is_set() and not self._stop.is_set() and next_t < end_t:
            loop.tick()
            self.ticks += 1
            window_ticks += 1
            next_t += dt
            now = clock()
            if now > next_t:
                self.misses += 1
                lag = now - next_t
                self.lag_hist.add(lag * 1e3)
                lag_max = max(lag_max, lag)
                if lag > max_backlog:
                    lost = int(lag / dt)
                    self.dropped += lost
                    next_t += lost * dt
            else:
                self.lag_hist.add(0.0)
                while (remaining := next_t - clock()) > 0:
                    if remaining > SPIN_S:
                        time.sleep(remaining - SPIN_S)
            if now - window_start >= 1.0:
                span = now - window_start
                loop.set_realtime(
                    LoopStats(
                        rate_hz=window_ticks / span,
                        realtime_factor=window_ticks * dt / span,
                        lag_ms=lag_max * 1e3,
                        deadline_misses=self.misses,
                        dropped_ticks=self.dropped,
                        rt_sched=self.rt.sched_fifo,
                    )
                )
                window_start, window_ticks, lag_max = now, 0, 0.0
