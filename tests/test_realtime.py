"""Pacing and real-time set-up (server/realtime.py), and the driver that uses them."""

from __future__ import annotations

import json
import os
import threading
import time

import pytest
import zenoh

from server.config import ServerConfig, merge
from server.loop import ControlLoop, RealtimeDriver
from server.pytest_plugin import free_port
from server.realtime import IO_THREAD_PREFIXES, IoThreads, Pacer, request_realtime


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


def _open(endpoint: str, *, listen: bool) -> zenoh.Session:
    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("listen/endpoints" if listen else "connect/endpoints", json.dumps([endpoint]))
    c.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(c)


def _thread_names() -> dict[int, str]:
    names = {}
    for tid in os.listdir("/proc/self/task"):
        with open(f"/proc/self/task/{tid}/comm") as f:
            names[int(tid)] = f.read().strip()
    return names


def test_zenoh_link_threads_are_raised_below_the_loop() -> None:
    """A real loopback link: its rx/tx threads get SCHED_FIFO, no other thread does."""
    port = free_port()
    listener = _open(f"tcp/127.0.0.1:{port}", listen=True)
    peer = _open(f"tcp/127.0.0.1:{port}", listen=False)
    try:
        deadline = time.monotonic() + 10
        while not any(n.startswith(IO_THREAD_PREFIXES) for n in _thread_names().values()):
            assert time.monotonic() < deadline, "no Zenoh link thread appeared"
            time.sleep(0.05)
        io = IoThreads(3)
        io.refresh()
        if io.refused and not io.raised:
            pytest.skip(f"SCHED_FIFO not allowed here: {io.refused}")
        names = _thread_names()
        links = {t for t, n in names.items() if n.startswith(IO_THREAD_PREFIXES)}
        assert io.raised == links
        for tid in names:
            policy = os.sched_getscheduler(tid)
            assert (policy == os.SCHED_FIFO) == (tid in links), names[tid]
        assert all(os.sched_getparam(t).sched_priority == 3 for t in links)
        for tid in links:  # Back to normal for the rest of the test session.
            os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
        IoThreads(0).refresh()  # Priority 0: asks for nothing.
        assert all(os.sched_getscheduler(t) == os.SCHED_OTHER for t in links)
    finally:
        peer.close()
        listener.close()
