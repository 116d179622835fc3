"""Real-time helpers shared by the control loop and the haptics bridge (standard library only).

- :func:`request_realtime`: SCHED_FIFO for the calling thread, locked memory and a CPU
  wake-up latency bound (``/dev/cpu_dma_latency``), where the OS allows it (root,
  CAP_SYS_NICE or an rtprio limit); the caller reports what it got.
- :func:`thread_nice`: a context in which the calling thread runs at another nice value, so
  the threads it starts (a Zenoh session's) inherit it.
- :func:`tune_gc`: a garbage-collector policy for a loop that allocates every tick.
- :class:`Pacer`: wall-clock pacing at a fixed period with a bounded catch-up: a late
  period is followed by the next at once until back on schedule; a backlog longer than
  ``max_backlog_s`` is dropped and counted, never burst.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import gc
import os
import struct
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

SPIN_S = 1.5e-4
"""The last part of a wait is spun, not slept: a sleep wakes up to ~0.1 ms late."""


CPU_LATENCY_DEVICE = "/dev/cpu_dma_latency"
"""Linux PM QoS: while a file descriptor that wrote a bound stays open, no CPU enters an
idle state slower to leave than the bound."""


@dataclass
class RtSetup:
    """What real-time set-up the calling thread got."""

    sched_fifo: bool
    memory_locked: bool
    detail: str
    cpu_latency_us: int | None = None
    """The CPU wake-up latency bound held (None: none)."""
    _latency_fd: int | None = None

    def release(self) -> None:
        """Give the CPU latency bound back (the idle CPUs may sleep deeply again); once:
        the descriptor's number may belong to another file afterwards."""
        fd, self._latency_fd, self.cpu_latency_us = self._latency_fd, None, None
        if fd is not None:
            os.close(fd)


def hold_cpu_latency(us: int) -> tuple[int | None, str]:
    """Ask that no CPU take longer than ``us`` µs to wake from idle; (the open file
    descriptor that holds it, None if refused, and what happened).

    With 0 the idle CPUs poll instead of halting. On a virtual machine a halted vCPU is
    descheduled by its host and comes back with cold caches: the same tick then costs
    1.3-2 times its CPU time (measured here: a pose's validation 9 µs back to back, 22 µs
    after a 0.8 ms sleep, 15 µs after one with the bound held). The price is idle CPUs that
    spin, as for every real-time Linux set-up that uses it (cyclictest, LinuxCNC).
    """
    try:
        fd = os.open(CPU_LATENCY_DEVICE, os.O_WRONLY)
    except OSError as e:
        return None, f"CPU latency bound refused ({CPU_LATENCY_DEVICE}: {e.strerror})"
    try:
        os.write(fd, struct.pack("i", us))
    except OSError as e:
        os.close(fd)
        return None, f"CPU latency bound refused ({e.strerror})"
    return fd, f"CPU wake-up latency ≤ {us} µs"


def request_realtime(priority: int, cpu_latency_us: int = -1) -> RtSetup:
    """SCHED_FIFO at ``priority`` for the calling thread, mlockall (0: do not ask), and,
    with ``cpu_latency_us`` >= 0, the CPU wake-up latency bound (:func:`hold_cpu_latency`;
    hold it until :meth:`RtSetup.release` or the process ends)."""
    if priority <= 0:
        return RtSetup(False, False, "real-time scheduling not requested (priority 0)")
    notes = []
    fifo = False
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        fifo = True
    except (OSError, AttributeError) as e:
        notes.append(f"SCHED_FIFO refused ({e}); it needs CAP_SYS_NICE or an rtprio limit")
    locked = False
    libc_name = ctypes.util.find_library("c")
    if libc_name:
        libc = ctypes.CDLL(libc_name, use_errno=True)
        # Lock every page once it is touched (MCL_ONFAULT, Linux 4.4+), not every page mapped:
        # with MCL_FUTURE alone each new thread's whole stack and each arena is made
        # resident at once (the server: 516 MB resident, 162 MB with it; +18 MB over six
        # bridge reconnects, +3 MB with it). Older kernels refuse the flag: lock it all.
        mcl_current, mcl_future, mcl_onfault = 1, 2, 4
        if libc.mlockall(mcl_current | mcl_future | mcl_onfault) == 0:
            locked = True
        elif libc.mlockall(mcl_current | mcl_future) == 0:
            locked = True
        else:
            notes.append(f"mlockall refused (errno {ctypes.get_errno()})")
    got = [f"SCHED_FIFO priority {priority}"] if fifo else []
    if locked:
        got.append("memory locked")
    fd = None
    if cpu_latency_us >= 0:
        fd, what = hold_cpu_latency(cpu_latency_us)
        (got if fd is not None else notes).append(what)
    detail = ", ".join(got) + ("; " if got and notes else "") + "; ".join(notes)
    return RtSetup(fifo, locked, detail, cpu_latency_us if fd is not None else None, fd)


@contextlib.contextmanager
def thread_nice(nice: int) -> Iterator[str]:
    """Run the body with the calling thread at ``nice`` (Linux: per thread), then go back.

    Threads started inside inherit it. Yields what was done, for the log: a lower nice
    value needs root or CAP_SYS_NICE, and refused, the body runs at the old one.
    """
    old = os.getpriority(os.PRIO_PROCESS, 0)
    if nice == old:
        yield f"nice {old}"
        return
    try:
        os.setpriority(os.PRIO_PROCESS, 0, nice)
    except OSError as e:
        yield f"nice {nice} refused ({e}); it needs CAP_SYS_NICE"
        return
    try:
        yield f"nice {nice}"
    finally:
        with contextlib.suppress(OSError):  # Back down from a higher nice needs the privilege.
            os.setpriority(os.PRIO_PROCESS, 0, old)


def tune_gc(threshold0: int) -> None:
    """Process-wide GC policy for a running loop (0: no change).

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


BUSY_ALPHA = 0.02
"""Weight of each period in ``Pacer.busy`` (a time constant of ~50 periods)."""
BUSY_MAX = 0.9
"""Above this recent busy share a pacer with ``min_sleep_s`` sleeps at least that long."""


class Pacer:
    """Fixed-period pacing by ``time.perf_counter``.

    Call :meth:`wait` after each period's work. ``spin_s`` is how much of each wait is
    spun instead of slept (precision against CPU: 0 sleeps the whole wait). ``min_sleep_s``
    is the least a wait sleeps, even late, while the work has filled more than
    ``BUSY_MAX`` of the periods lately (``busy``, a moving average over ~50 periods): a
    SCHED_FIFO thread that runs back to back for most of a second uses up the kernel's
    real-time budget (95 % of a CPU) and is then stopped for the rest of the second, 50 ms.
    A short catch-up still runs back to back. Attributes count
    what happened: ``misses``
    (periods whose work ended after their deadline), ``dropped`` (periods given up because
    the backlog passed ``max_backlog_s``) and ``lag_s`` (how late the last period ended,
    0 when on time).
    """

    def __init__(
        self,
        period_s: float,
        *,
        max_backlog_s: float,
        clock: Callable[[], float] = time.perf_counter,
        sleep: Callable[[float], None] = time.sleep,
        spin_s: float = SPIN_S,
        min_sleep_s: float = 0.0,
    ):
        if not period_s > 0 or not max_backlog_s >= 0:
            raise ValueError("period_s must be > 0 and max_backlog_s >= 0")
        if not 0.0 <= min_sleep_s < period_s:
            raise ValueError("min_sleep_s must be >= 0 and below period_s")
        self.period_s = period_s
        self.max_backlog_s = max_backlog_s
        self.min_sleep_s = min_sleep_s
        self.busy = 0.0
        """The share of the recent periods (a moving average) spent in the work."""
        self._woke = clock()
        self._clock = clock
        self._sleep = sleep
        self._spin_s = spin_s
        self.next_t = clock()
        self.misses = 0
        self.dropped = 0
        self.lag_s = 0.0

    def restart(self) -> None:
        """Start the schedule from now (after a set-up pause, which is not work)."""
        self.next_t = self._woke = self._clock()

    def wait(self) -> int:
        """Wait for the next period's start; the number of periods dropped now (usually 0)."""
        self.next_t += self.period_s
        now = self._clock()
        busy = min(1.0, (now - self._woke) / self.period_s)
        self.busy += (busy - self.busy) * BUSY_ALPHA
        if self.busy > BUSY_MAX and self.next_t - now < self.min_sleep_s:
            self._sleep(self.min_sleep_s)  # Late or nearly: the next period starts later.
        if now <= self.next_t:
            self.lag_s = 0.0
            while (remaining := self.next_t - self._clock()) > 0:
                if remaining > self._spin_s:
                    self._sleep(remaining - self._spin_s)
            self._woke = self._clock()
            return 0
        self._woke = self._clock()
        self.misses += 1
        self.lag_s = lag = now - self.next_t
        if lag <= self.max_backlog_s:
            return 0  # Catch up: the next period starts at once.
        lost = int(lag / self.period_s)
        self.dropped += lost
        self.next_t += lost * self.period_s
        return lost
