"""Pacing and real-time set-up (server/protocol/realtime.py), and the driver that uses them."""

from __future__ import annotations

import os
import threading
import time

import pytest

from server.config import ServerConfig, merge
from server.loop import ControlLoop, RealtimeDriver
from server.protocol.realtime import Pacer, request_realtime
from tests.conftest import cannot_test_here


class FakeClock:
    """Time that moves when the pacer sleeps, the test does work, and 1 µs per reading."""

    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        self.t += 1e-6
        return self.t

    def sleep(self, s: float) -> None:
        self.t += s + 1e-6


def test_a_late_period_is_caught_up_without_dropping() -> None:
    clock = FakeClock()
    pacer = Pacer(0.001, max_backlog_s=0.020, clock=clock, sleep=clock.sleep)
    clock.t += 0.008  # Eight periods of work in the first one.
    assert pacer.wait() == 0 and pacer.misses == 1
    assert pacer.lag_s == pytest.approx(0.007, abs=1e-5)
    caught_up = 0
    while pacer.lag_s > 0:  # Periods of 0.2 ms of work, back to back until on schedule.
        clock.t += 0.0002
        pacer.wait()
        caught_up += 1
    assert caught_up == 9  # 7 ms of lag, made up at 0.8 ms a period.
    assert pacer.dropped == 0 and pacer.misses == 9
    assert clock.t <= pacer.next_t + 1e-5  # Waiting on schedule again.


def test_a_stall_past_the_backlog_is_dropped_and_counted() -> None:
    clock = FakeClock()
    pacer = Pacer(0.001, max_backlog_s=0.020, clock=clock, sleep=clock.sleep)
    clock.t += 0.1005
    lost = pacer.wait()
    assert lost == 99 and pacer.dropped == 99 and pacer.misses == 1
    clock.t += 0.0002
    pacer.wait()
    assert pacer.lag_s == 0.0  # On schedule again at once: no burst of 100 periods.


def test_bad_periods_are_refused() -> None:
    with pytest.raises(ValueError):
        Pacer(0.0, max_backlog_s=0.02)


def test_realtime_request_reports_what_it_got() -> None:
    off = request_realtime(0)
    assert not off.sched_fifo and "not requested" in off.detail
    result: list = []
    t = threading.Thread(target=lambda: result.append(request_realtime(5)))
    t.start()
    t.join()
    got = result[0]
    assert got.sched_fifo or "SCHED_FIFO refused" in got.detail


def test_driver_keeps_simulated_time_on_the_wall_clock() -> None:
    loop = ControlLoop(merge(ServerConfig(), {"loop": {"rate_hz": 200.0, "rt_priority": 0}}))
    driver = RealtimeDriver(loop)
    driver.run(duration_s=1.5)
    wall = time.perf_counter() - driver.started_s
    # Nothing is silently absorbed: simulated time plus the dropped backlog is the wall
    # time, to within the backlog bound and one tick, however loaded the machine is.
    accounted = loop.t + driver.dropped * loop.dt
    assert abs(accounted - wall) < 0.020 + 2 * loop.dt, (loop.t, driver.dropped, wall)
    stats = loop.realtime
    assert stats.rate_hz > 0 and 0.0 < stats.realtime_factor <= 1.01
    assert not stats.rt_sched and driver.ticks == loop.tick_count


def test_the_miss_rate_is_the_last_seconds_while_the_count_only_grows() -> None:
    """A tick slowed past its period for the first second misses nearly every deadline;
    once it is quick again the next seconds' miss rate falls, while the count stays."""
    loop = ControlLoop(merge(ServerConfig(), {"loop": {"rate_hz": 100.0, "rt_priority": 0}}))
    tick, reports = loop.tick, []
    t_slow = time.perf_counter() + 1.0

    def slow_then_quick() -> None:
        tick()
        if time.perf_counter() < t_slow:
            time.sleep(1.5 * loop.dt)

    set_realtime = loop.set_realtime
    loop.tick = slow_then_quick  # type: ignore[method-assign]
    loop.set_realtime = lambda stats: (reports.append(stats), set_realtime(stats))  # type: ignore[method-assign]
    RealtimeDriver(loop).run(duration_s=3.5)
    assert len(reports) >= 3
    first, last = reports[0], reports[-1]
    assert first.miss_pct > 50.0 and first.deadline_misses > 0
    assert last.miss_pct < 0.5 * first.miss_pct and last.deadline_misses >= first.deadline_misses
    assert loop.realtime.miss_pct == last.miss_pct


def test_a_histogram_read_while_the_tick_adds_never_fails() -> None:
    """The bus's stats reply reads the run-long histograms from a worker thread while the
    tick adds to them; ``np.nonzero`` releases the GIL between its count and its fill, and
    read in place it raised "number of non-zero array elements changed" (no reply at all)."""
    import sys

    import numpy as np

    from server.loop.stats import Histogram

    h = Histogram(0.01)
    stop = threading.Event()
    values = (np.random.default_rng(0).random(100_000) * 49.0).tolist()

    def add() -> None:
        i = 0
        while not stop.is_set():
            h.add(values[i % len(values)])
            i += 1

    old = sys.getswitchinterval()
    sys.setswitchinterval(0.0002)  # The real-time driver's switch interval.
    adder = threading.Thread(target=add)
    adder.start()
    try:
        end = time.monotonic() + 3.0
        reads = 0
        while time.monotonic() < end:
            table = h.sparse()
            assert all(v > 0 for v in table.values())
            reads += 1
    finally:
        stop.set()
        adder.join()
        sys.setswitchinterval(old)
    assert reads > 100 and sum(h.sparse().values()) > 0


_ZENOH_NICE = """
import os, sys
from server.app.bus import ZenohBus
from server.config import ServerConfig, ZenohConfig, merge
from server.loop import ControlLoop

rt = int(sys.argv[2])
loop = ControlLoop(merge(ServerConfig(), {"loop": {"rt_priority": rt, "io_nice": -7}}))
bus = ZenohBus(loop, ZenohConfig(listen=(sys.argv[1],))).start()
for tid in os.listdir("/proc/self/task"):
    with open(f"/proc/self/task/{tid}/comm") as f:
        name = f.read().strip()
    print("main" if int(tid) == os.getpid() else name, os.getpriority(os.PRIO_PROCESS, int(tid)))
bus.close()
"""


@pytest.mark.parametrize("rt_priority", [0, 10])
def test_a_real_time_servers_zenoh_threads_run_at_its_io_nice(rt_priority: int) -> None:
    """The server's Zenoh threads (the open's, the first in the process) take
    ``loop.io_nice`` when the loop asks for real time; the opening thread and everything it
    starts later (the page's process, the parse helper) keep their own."""
    import subprocess
    import sys

    from server.pytest_plugin import free_port

    try:
        os.setpriority(os.PRIO_PROCESS, 0, os.getpriority(os.PRIO_PROCESS, 0) - 1)
        os.setpriority(os.PRIO_PROCESS, 0, os.getpriority(os.PRIO_PROCESS, 0) + 1)
    except OSError as e:
        cannot_test_here("a lower nice value", str(e))
    out = subprocess.run(
        [sys.executable, "-c", _ZENOH_NICE, f"tcp/127.0.0.1:{free_port()}", str(rt_priority)],
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    ).stdout
    nice = {name: int(n) for name, n in (line.rsplit(" ", 1) for line in out.splitlines())}
    zenoh_threads = [n for n in nice if n.split("-")[0] in ("app", "net", "acc", "rx", "tx")]
    assert zenoh_threads, nice
    want = -7 if rt_priority else 0
    assert all(nice[n] == want for n in zenoh_threads), nice
    assert nice["main"] == 0  # The opening thread (and the page's process it starts) is back.


def test_real_time_holds_the_cpu_latency_bound_until_released() -> None:
    """With a bound asked, idle CPUs may not sleep deeper than it (PM QoS reads back the
    machine's bound: the smallest one held), until the set-up is released."""
    import struct

    from server.protocol.realtime import CPU_LATENCY_DEVICE

    result: list = []
    t = threading.Thread(target=lambda: result.append(request_realtime(5, cpu_latency_us=0)))
    t.start()
    t.join()
    got = result[0]
    if got.cpu_latency_us is None:
        cannot_test_here("the CPU latency bound", got.detail)
    fd = got._latency_fd
    try:
        assert "CPU wake-up latency ≤ 0 µs" in got.detail
        with open(CPU_LATENCY_DEVICE, "rb") as f:
            assert struct.unpack("i", f.read(4))[0] == 0
    finally:
        got.release()
    assert fd is not None and got.cpu_latency_us is None
    with pytest.raises(OSError):
        os.fstat(fd)  # Closed: the bound is given back.
    got.release()  # Once only: a second release closes nothing.
    assert request_realtime(0, cpu_latency_us=0).cpu_latency_us is None  # Not asked for.


def test_a_loop_late_for_long_still_gives_the_cpu_up_each_period() -> None:
    """A SCHED_FIFO loop that ran back to back while late used up the kernel's real-time
    budget (95 % of a CPU a second) and was stopped for the rest of the second: a 50 ms stall
    in bench/fuzz.py's hostile phase. With ``min_sleep_s``, once the work has filled over 90 %
    of the recent periods, every wait sleeps at least that long, late or on time; a short
    catch-up still runs back to back, and a loop with room to spare is paced as before."""
    clock = FakeClock()
    slept: list[float] = []

    def sleep(s: float) -> None:
        slept.append(s)
        clock.sleep(s)

    pacer = Pacer(
        0.001, max_backlog_s=0.020, clock=clock, sleep=sleep, spin_s=0.0, min_sleep_s=6e-5
    )
    clock.t += 0.008  # Eight periods of work in the first one: a short catch-up...
    pacer.wait()
    caught_up = 0
    while pacer.lag_s > 0:
        clock.t += 0.0002
        pacer.wait()
        caught_up += 1
    assert caught_up == 9 and 6e-5 not in slept  # ...at 0.8 ms a period, back to back.
    for _ in range(200):  # Work of 0.7 ms a period: paced as before, one sleep each.
        slept.clear()
        clock.t = pacer.next_t + 0.0007
        pacer.wait()
        assert len(slept) == 1 and slept[0] == pytest.approx(0.0003, abs=1e-5)
    assert pacer.busy < 0.75
    late = 0
    for _ in range(400):  # Work of 1.05 ms a period, for long: behind and busy.
        slept.clear()
        clock.t += 0.00105
        pacer.wait()
        late += 6e-5 in slept
    assert pacer.busy > 0.9
    assert late > 300  # Each wait sleeps 60 µs once the average passes 90 %.
    assert pacer.dropped > 0  # The lag grows past the backlog instead: dropped, counted.
    with pytest.raises(ValueError):
        Pacer(0.001, max_backlog_s=0.02, min_sleep_s=0.001)
