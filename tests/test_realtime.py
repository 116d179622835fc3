"""Pacing and real-time set-up (server/realtime.py), and the driver that uses them."""

from __future__ import annotations

import threading
import time

import pytest

from server.config import ServerConfig, merge
from server.loop import ControlLoop, RealtimeDriver
from server.realtime import Pacer, request_realtime


def test_a_late_period_is_caught_up_without_dropping() -> None:
    pacer = Pacer(0.001, max_backlog_s=0.020)
    time.sleep(0.008)  # Eight periods of work in the first one.
    assert pacer.wait() == 0 and pacer.misses == 1 and pacer.lag_s > 0.005
    caught_up = 0
    while pacer.lag_s > 0:  # Back to back until on schedule again.
        pacer.wait()
        caught_up += 1
    assert 5 <= caught_up <= 9
    assert pacer.dropped == 0


def test_a_stall_past_the_backlog_is_dropped_and_counted() -> None:
    pacer = Pacer(0.001, max_backlog_s=0.020)
    time.sleep(0.100)
    lost = pacer.wait()
    assert 80 <= lost <= 110 and pacer.dropped == lost
    assert pacer.lag_s > 0.020
    pacer.wait()
    assert pacer.lag_s < 0.002  # On schedule again at once: no burst of 100 periods.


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
    t0 = time.monotonic()
    driver.run(duration_s=1.5)
    wall = time.monotonic() - t0
    assert abs(loop.t - wall) < 0.1, (loop.t, wall)
    stats = loop.realtime
    assert stats.rate_hz > 150 and 0.75 < stats.realtime_factor < 1.05
    assert not stats.rt_sched and driver.ticks == loop.tick_count
