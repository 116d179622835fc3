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

import logging
import math
import sys
import threading
import time

import msgspec

from server.loop.control import ControlLoop
from server.loop.snapshot import IDLE_LOOP
from server.loop.stats import HIST_BIN_MS, Histogram
from server.protocol.realtime import SPIN_S, Pacer, RtSetup, request_realtime, tune_gc

log = logging.getLogger("server.loop")

__all__ = ["RealtimeDriver", "request_realtime", "tune_gc"]


MIN_IDLE_FRACTION = 0.06
"""Under SCHED_FIFO, once its ticks have filled over 90 % of the recent periods
(``Pacer.busy``), the loop sleeps at least this share of a period between ticks (60 µs at
1 kHz), so that it alone never reaches the kernel's real-time budget
(``sched_rt_runtime_us``, 95 % of each second). With room to spare it is paced as before."""


class RealtimeDriver:
    """Runs the loop at its rate: ``run()`` in the calling thread, or ``start()`` a thread."""

    def __init__(self, loop: ControlLoop):
        self.loop = loop
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._t0 = time.monotonic()
        loop.clock = lambda: time.monotonic() - self._t0
        self.ticks = 0
        self.pacer = Pacer(loop.dt, max_backlog_s=loop.config.loop.max_backlog_ms * 1e-3)
        self.rt = RtSetup(False, False, "not started")
        self.started_s = math.nan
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
        self.rt = request_realtime(cfg.rt_priority, cfg.cpu_latency_us)
        (log.info if self.rt.sched_fifo else log.warning)("control loop: %s", self.rt.detail)
        try:
            self._run(stop, duration_s)
        finally:
            self.rt.release()

    def _run(self, stop: threading.Event | None, duration_s: float | None) -> None:
        cfg = self.loop.config.loop
        stop = stop or self._stop
        loop = self.loop
        # Under SCHED_FIFO a sleep wakes on time (no timer slack for real-time threads), and a
        # spin would only burn the real-time budget the kernel throttles at 95 % of a CPU.
        spin_s = 0.0 if self.rt.sched_fifo else SPIN_S
        # Nor may it run back to back for long: past that budget the kernel stops every
        # real-time thread of the CPU for the rest of its second (a 50 ms stall under a
        # hostile pose flood, and in soak minutes); a busy loop's waits sleep at least this.
        min_sleep_s = MIN_IDLE_FRACTION * loop.dt if self.rt.sched_fifo else 0.0
        pacer = Pacer(
            loop.dt,
            max_backlog_s=cfg.max_backlog_ms * 1e-3,
            spin_s=spin_s,
            min_sleep_s=min_sleep_s,
        )
        self.pacer = pacer
        self.started_s = pacer.next_t
        """``time.perf_counter()`` when the schedule started (after the set-up above)."""
        window_start, window_ticks, lag_max = pacer.next_t, 0, 0.0
        window_misses = 0
        end_t = math.inf if duration_s is None else pacer.next_t + duration_s
        while not stop.is_set() and not self._stop.is_set() and pacer.next_t < end_t:
            loop.tick()
            self.ticks += 1
            window_ticks += 1
            pacer.wait()
            self.lag_hist.add(pacer.lag_s * 1e3)
            lag_max = max(lag_max, pacer.lag_s)
            now = time.perf_counter()
            if now - window_start >= 1.0:
                span = now - window_start
                loop.set_realtime(
                    msgspec.structs.replace(
                        IDLE_LOOP,
                        rate_hz=window_ticks / span,
                        realtime_factor=window_ticks * loop.dt / span,
                        lag_ms=lag_max * 1e3,
                        deadline_misses=pacer.misses,
                        dropped_ticks=pacer.dropped,
                        rt_sched=self.rt.sched_fifo,
                        miss_pct=100.0 * (pacer.misses - window_misses) / window_ticks,
                    )
                )
                window_start, window_ticks, lag_max = now, 0, 0.0
                window_misses = pacer.misses

    @property
    def misses(self) -> int:
        return self.pacer.misses

    @property
    def dropped(self) -> int:
        return self.pacer.dropped
