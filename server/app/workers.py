"""The bus's worker threads: what a reply or a file command needs off the tick.

Started with the bus: starting a thread from the tick blocks it until the new thread has run
(2-70 ms measured on a loaded 2-core machine). Under real-time scheduling the workers run at
the loop's policy one priority below it: a worker holding the GIL is never preempted by
another process while the tick waits for it (a priority inversion through the GIL).
"""

from __future__ import annotations

import logging
import os
import queue
import threading
from collections.abc import Callable

log = logging.getLogger("server.app.bus")


class Workers:
    """``n`` threads that run queued jobs in order of arrival.

    Args:
        n: How many.
        on_error: Called with ``"worker"`` from the worker whose job raised (it goes on).
    """

    def __init__(self, n: int, on_error: Callable[[str], None]):
        self.n = n
        self._on_error = on_error
        self._jobs: queue.SimpleQueue[Callable[[], None] | None] = queue.SimpleQueue()
        self._threads: list[threading.Thread] = []
        self.sched_matched = False
        """The tick's scheduling was taken (``match_sched``)."""

    def start(self) -> None:
        for k in range(self.n):
            worker = threading.Thread(target=self._work, name=f"bus-worker-{k}", daemon=True)
            worker.start()
            self._threads.append(worker)

    def put(self, job: Callable[[], None]) -> None:
        """Queue a job (never blocks: the tick calls it)."""
        self._jobs.put(job)

    def close(self) -> None:
        """Each worker ends after the jobs queued before."""
        for _ in self._threads:
            self._jobs.put(None)

    def _work(self) -> None:
        """A worker thread: run queued jobs until a None."""
        while True:
            job = self._jobs.get()
            if job is None:
                return
            try:
                job()
            except Exception:
                self._on_error("worker")
            # Let go of the job (and the query it holds) now, not when the next job comes:
            # a query is final only once dropped, and a client's get (consolidated) shows
            # the reply only then.
            del job

    def match_sched(self) -> None:
        """Once, from the tick's thread: the workers take its real-time policy one priority
        below it (or stay normal when the tick runs normally)."""
        self.sched_matched = True
        try:
            policy = os.sched_getscheduler(0)
            if policy not in (os.SCHED_FIFO, os.SCHED_RR):
                return
            prio = max(1, os.sched_getparam(0).sched_priority - 1)
            for worker in self._threads:
                if worker.native_id is not None:
                    os.sched_setscheduler(worker.native_id, policy, os.sched_param(prio))
            log.info("bus workers: real-time priority %d", prio)
        except (OSError, AttributeError) as e:
            log.warning("bus workers keep normal scheduling: %s", e)


__all__ = ["Workers"]
