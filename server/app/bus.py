"""The server's Zenoh bus: every input a channel that the tick drains, every output from it.

One Zenoh session (peer mode) per server process. No Python callback runs during operation:
Zenoh's own (Rust) threads put poses, liveliness changes and command queries into channels,
and ``poll()``, called at the top of every control tick, drains them in the loop's thread.
Command replies, the force for the Omni and the ``sher/state`` publication are made from the
tick too. Work that touches files (a path file, a new recording) and the stats replies run
in the bus's worker threads (``WORKERS``, started with the bus; the tick only queues a job,
never starts a thread or waits for one), so a tick never waits on a disk; a file command's
reply is sent when the loop has applied it. Under real-time scheduling the workers run at
the loop's policy one priority below it: a worker holding the GIL is never preempted by
another process while the tick waits for it (a priority inversion through the GIL).

The bus is the adapter; its parts are modules of their own: the command path
(``command_router.py``: the registry's checks, run once per request id with
``answers.py``, the file work), the worker threads (``workers.py``), the counters and the
stats reply (``diagnostics.py``) and the session's config (``zenoh_session.py``).

Keys (default prefix ``sher``; see ``docs/protocol.md``):

======================  ==========  ==================================================
``sher/omni/pose``      subscriber  bridge -> server, 1 kHz, ring of ``POSE_RING``
``sher/omni/alive/**``  liveliness  bridge tokens, ``.../<session>`` (subscribed with history),
                                and ``.../<session>/scripted`` of a scripted device
``sher/omni/force``     publisher   server -> bridge, each control tick in omni mode
``sher/server/alive``   token       this server
``sher/state``          publisher   ``State`` (msgspec JSON) every ``loop.snapshot_every``
``sher/cmd/<name>``     queryable   one command per query, reply ``{ok, error?, ...}``
``sher/bus/stats``      queryable   the bus's own counters (diagnostics, bench)
``sher/info``           queryable   the configuration it runs with (``config_payload``; a worker
                                    sends the ready-made reply)
======================  ==========  ==================================================

Timing (``timing=True`` or ``SHER_BUS_TIMING=1``): pose -> tick latencies on this host's
``CLOCK_MONOTONIC`` (shared with a local bridge): the sender's ``t_ns`` of the newest pose a
tick consumed, to that tick. ``bench/realtime.py`` reads them from ``sher/bus/stats``.
"""

from __future__ import annotations

import contextlib
import gc
import logging
import math
import os
import sys
import threading
import time
from collections import deque
from typing import Any

import numpy as np
import zenoh

from server.app.answers import reply_bytes
from server.app.command_router import MAX_FILE_COMMANDS, MAX_TICK_COMMAND_BYTES, CommandRouter
from server.app.diagnostics import BusStats, dumps, event_json, stats_payload
from server.app.parse_helper import ParseHelper
from server.app.recorder import TOPIC_EVENTS, TOPIC_POSE, TOPIC_STATE
from server.app.workers import Workers
from server.app.zenoh_session import zenoh_config
from server.config import ZenohConfig, config_payload
from server.loop import ControlLoop, Snapshot, to_state
from server.loop.stats import HIST_BIN_MS, Histogram
from server.protocol import Keys, encode_force, encode_state
from server.protocol.certs import SecureError
from server.protocol.realtime import thread_nice

log = logging.getLogger("server.app.bus")

POSE_RING = 1024
"""Pose samples buffered between two control ticks. A tick drains up to
``POSES_DRAINED_PER_TICK`` and counts what it does not validate (``POSES_PER_TICK``) as
shed, so Zenoh itself sheds (a full ring drops its oldest, and zenoh-python does not count
them) only when a sender outruns 256 poses a tick for several ticks: a flood, not a burst (a
hostile sender's bursts of 20,000 poses a second reached 359 in one tick; a ring of 64 shed
15,719 of 100,000, uncounted). Each can hold a payload of any size until a tick drains it (a
ring of 256 held up to 25 MB of 100 kB hostile payloads during a stall)."""
POSES_DRAINED_PER_TICK = 256
"""Pose samples one tick takes from the ring (~1.2 µs each, 0.3 ms at most); a burst beyond
waits in the ring for the next tick. Draining the whole ring (1024) each tick under a
saturating flood cost the loop twice the deadline misses and the bridge's input 5 % of its
``ok`` time."""
QUERY_RING = 64
"""Command queries buffered between two ticks; a flood beyond drops the oldest (its sender
times out), and never blocks Zenoh's threads."""
GIL_SWITCH_S = 0.0005
"""CPython's GIL switch interval in the server process (default 5 ms): a Python thread of
the bus's (an off-tick command, a stats reply) holds the tick off for at most this long."""
POSES_PER_TICK = 64
"""Pose samples one tick validates, the newest of those it drained (each 15-35 µs of CPU
when refused, the more the busier the machine): a flood costs a tick ~2 ms at most. The
older ones it drained are shed, counted (``poses_shed``, ``input.shed``): a pose that waited
behind 64 newer ones is worth nothing to the operator (1 kHz brings one a tick)."""
QUERIES_PER_TICK = 8
"""Command queries one tick takes from the ring (at most ~0.1 ms each); the rest wait for
the next tick, so a flood of commands costs a tick well under a millisecond."""
WORKERS = MAX_FILE_COMMANDS + 1
"""The bus's worker threads (``server/app/workers.py``): one per file command in flight and
one for a stats reply, so a queued job never waits for a worker."""


class BusError(RuntimeError):
    """The Zenoh session could not be opened or declared."""


class ZenohBus:
    """Connects a ``ControlLoop`` to Zenoh (see the module docstring for the keys).

    Args:
        loop: The control loop (under ``RealtimeDriver`` or stepped).
        config: Endpoints, prefix and lease.
        timing: Measure pose -> tick latencies (default: ``SHER_BUS_TIMING``).
    """

    def __init__(self, loop: ControlLoop, config: ZenohConfig, *, timing: bool | None = None):
        self.loop = loop
        self.config = config
        self.keys = Keys(config.prefix)
        self.stats = BusStats()
        if timing is None:
            timing = os.environ.get("SHER_BUS_TIMING", "") not in ("", "0")
        self.pose_to_tick_ms: Histogram | None = Histogram(HIST_BIN_MS) if timing else None
        self.poll_ms = Histogram(HIST_BIN_MS)
        """Wall time of each tick's drain of every input (ms)."""
        self.poll_cpu_ms = Histogram(HIST_BIN_MS)
        """The same drain's thread CPU time: what the drain itself cost, without the waits
        for a core or the GIL that a loaded machine adds to the wall time."""
        self.gc_ms = Histogram(HIST_BIN_MS)
        """Garbage collections in this process, ms each (a collection runs in the thread that
        allocates: mostly the tick)."""
        self._gc_t0 = 0
        self.driver: Any = None
        """The real-time driver, if any: its lag histogram joins the stats."""
        self._session: zenoh.Session | None = None
        self._declared: list[Any] = []
        self._force_pub: zenoh.Publisher | None = None
        self._state_pub: zenoh.Publisher | None = None
        self._pose_sub: Any = None
        self._pose_window: deque[Any] = deque(maxlen=POSES_PER_TICK)
        self._alive_sub: Any = None
        self._queries: Any = None
        self._stats_queries: Any = None
        self._info_queries: Any = None
        self._info_payload = b""
        self._force_seq = 0
        self._force_last_active: bool | None = None
        self._event_seq = 0
        self._stats_busy = threading.Event()
        self._workers = Workers(WORKERS, self._callback_error)
        self._router = CommandRouter(
            loop, self.keys, self.stats, self._workers, self._callback_error
        )
        self._closed = False

    @property
    def parser(self) -> ParseHelper:
        """The parse helper process of large commands (``server/app/parse_helper.py``)."""
        return self._router.parser

    @parser.setter
    def parser(self, parser: ParseHelper) -> None:
        self._router.parser = parser

    # --- life cycle ----------------------------------------------------------------------
    def start(self) -> ZenohBus:
        """Open the session, declare everything and attach to the loop (``loop.io``).

        Raises:
            BusError: If the session cannot be opened (e.g. the listen port is taken).
        """
        cfg = self.loop.config.loop
        # Zenoh's threads (started by the open, and the links' later, by those) inherit the
        # opening thread's nice value: a real-time loop's poses in and forces out then wait
        # less behind a busy browser on the same machine.
        io = thread_nice(cfg.io_nice) if cfg.rt_priority > 0 else contextlib.nullcontext(None)
        with io as got:
            self._open()
        if got is not None:
            log.info("Zenoh threads: %s", got)
        events = self.loop.snapshot.safety.events
        self._event_seq = events[-1].seq if events else 0
        # The bus's own threads (off-tick commands, stats replies) give the GIL back to the
        # tick within this long, not CPython's default 5 ms.
        sys.setswitchinterval(GIL_SWITCH_S)
        self._workers.start()
        gc.callbacks.append(self._on_gc)
        try:
            self.parser.start()
        except Exception as e:  # Started again on the first large command.
            log.warning("parse helper not started: %s", e)
        self.loop.io = self
        return self

    def _open(self) -> None:
        """Open the session and declare the server's entities."""
        keys = self.keys
        try:
            session = zenoh.open(zenoh_config(self.config))
        except SecureError as e:
            raise BusError(str(e)) from e
        except zenoh.ZError as e:
            where = self.config.config_file or ", ".join(self.config.listen)
            raise BusError(f"cannot open the Zenoh session ({where}): {e}") from e
        self._session = session
        try:
            self._force_pub = session.declare_publisher(
                keys.force,
                congestion_control=zenoh.CongestionControl.DROP,
                priority=zenoh.Priority.REAL_TIME,
                express=True,
            )
            self._state_pub = session.declare_publisher(
                keys.state,
                congestion_control=zenoh.CongestionControl.DROP,
                priority=zenoh.Priority.DATA_HIGH,
            )
            self._pose_sub = session.declare_subscriber(
                keys.pose, zenoh.handlers.RingChannel(POSE_RING)
            )
            self._alive_sub = session.liveliness().declare_subscriber(
                keys.bridge_alive_all, zenoh.handlers.RingChannel(16), history=True
            )
            self._queries = session.declare_queryable(
                keys.cmd_all, zenoh.handlers.RingChannel(QUERY_RING)
            )
            self._stats_queries = session.declare_queryable(
                keys.bus_stats, zenoh.handlers.RingChannel(8)
            )
            self._info_payload = config_payload(self.loop.config)  # Fixed for the run.
            self._info_queries = session.declare_queryable(keys.info, zenoh.handlers.RingChannel(8))
            self._declared += [
                self._info_queries,
                self._force_pub,
                self._state_pub,
                self._pose_sub,
                self._alive_sub,
                self._queries,
                self._stats_queries,
                session.liveliness().declare_token(keys.server_alive),
            ]
        except zenoh.ZError as e:
            self.close()
            raise BusError(f"cannot declare the server's Zenoh entities: {e}") from e

    def close(self) -> None:
        """Detach from the loop, send a last zero force, undeclare, close the session.

        Call it from the loop's thread or after the loop has stopped ticking.
        """
        if self._closed:
            return
        self._closed = True
        if self.loop.io is self:
            self.loop.io = None
        publisher, self._force_pub = self._force_pub, None
        if publisher is not None:
            try:
                publisher.put(encode_force(seq=self._force_seq, f_N=(0.0, 0.0, 0.0), engaged=False))
            except Exception as e:
                log.debug("last zero force not sent: %s", e)
        self._state_pub = None
        for entity in reversed(self._declared):
            try:
                entity.undeclare()
            except Exception as e:  # ZError, or PyO3's "Already borrowed" on a busy entity.
                log.debug("undeclare of %r failed: %s", entity, e)
        self._declared.clear()
        if self._session is not None:
            try:
                self._session.close()
            except Exception as e:
                log.warning("closing the Zenoh session failed: %s", e)
            self._session = None
        self._workers.close()
        self.parser.close()
        if self._on_gc in gc.callbacks:
            gc.callbacks.remove(self._on_gc)

    def _on_gc(self, phase: str, info: dict[str, Any]) -> None:
        if phase == "start":
            self._gc_t0 = time.perf_counter_ns()
        else:
            self.gc_ms.add((time.perf_counter_ns() - self._gc_t0) * 1e-6)

    def __enter__(self) -> ZenohBus:
        return self.start()

    def __exit__(self, *_: object) -> None:
        self.close()

    # --- inputs (the tick) ------------------------------------------------------------------
    def poll(self) -> None:
        """Drain every channel; never blocks, never raises."""
        t0, c0 = time.perf_counter_ns(), time.thread_time_ns()
        if not self._workers.sched_matched:
            self._workers.match_sched()
        self._poll()
        self.poll_cpu_ms.add((time.thread_time_ns() - c0) * 1e-6)
        self.poll_ms.add((time.perf_counter_ns() - t0) * 1e-6)

    def _poll(self) -> None:
        try:
            light = self.loop.light_tick
            while light and (sample := self._alive_sub.try_recv()) is not None:
                alive = sample.kind == zenoh.SampleKind.PUT
                self.stats.liveliness_events += 1
                scripted = self.keys.scripted_session(str(sample.key_expr))
                if scripted is not None:
                    self.loop.offer_scripted(alive, scripted)
                    continue
                session = self.keys.token_session(str(sample.key_expr))
                if session is None:
                    log.warning("not a bridge token, ignored: %s", sample.key_expr)
                    continue
                self.loop.offer_liveliness(alive, session)
                log.info("bridge %s (%s)", "alive" if alive else "gone", sample.key_expr)
            accepted = False
            window = self._pose_window
            drained = 0
            try_recv = self._pose_sub.try_recv
            while drained < POSES_DRAINED_PER_TICK and (sample := try_recv()) is not None:
                window.append(sample)  # Keeps the newest POSES_PER_TICK.
                drained += 1
            if drained:
                stats = self.stats
                if (shed := drained - len(window)) > 0:
                    stats.poses_received += shed
                    stats.poses_shed += shed
                    self.loop.arm.teleop_input.note_shed(shed)
                if drained >= POSES_DRAINED_PER_TICK:
                    stats.pose_drain_capped += 1
                stats.poses_drained_max = max(stats.poses_drained_max, drained)
                try:
                    for sample in window:
                        accepted |= self._on_pose(sample)
                finally:
                    window.clear()
            if accepted and self.pose_to_tick_ms is not None:
                newest = self.loop.arm.teleop_input.newest()
                if newest is not None:
                    self.pose_to_tick_ms.add((time.monotonic_ns() - newest.t_ns) * 1e-6)
            if not light:
                return  # Liveliness and queries wait for the next light tick (≤ 1 ms).
            for _ in range(QUERIES_PER_TICK):
                if (query := self._queries.try_recv()) is None:
                    break
                self._router.on_query(query)
            if (info := self._info_queries.try_recv()) is not None:
                # The reply is ready-made, but sending it is the workers' (as every reply).
                self._workers.put(lambda: reply_bytes(info, self._info_payload))
            if not self._stats_busy.is_set() and (q := self._stats_queries.try_recv()) is not None:
                # Building the reply (histograms to JSON, ~1.5 ms) is not the tick's work; one
                # reply at a time, the rest wait in their ring.
                self._stats_busy.set()
                self._workers.put(lambda: self._reply_stats(q))
        except Exception:
            self._callback_error("poll")

    def _on_pose(self, sample: zenoh.Sample) -> bool:
        payload = sample.payload.to_bytes()
        self.stats.poses_received += 1
        if not self.loop.offer_pose(payload):
            return False
        self.stats.poses_accepted += 1
        recorder = self.loop.recorder
        if recorder is not None:
            recorder.write(TOPIC_POSE, payload, time.monotonic_ns())
        return True

    def _reply_stats(self, query: zenoh.Query) -> None:
        try:
            query.reply(query.key_expr, dumps(self.stats_payload()))
        except Exception as e:
            self._callback_error("stats reply")
            try:  # Still an answer: the asker learns why instead of waiting out its timeout.
                query.reply_err(dumps({"ok": False, "error": f"stats failed: {e}"}))
            except Exception:
                self._callback_error("stats error reply")
        finally:
            self._stats_busy.clear()

    def stats_payload(self) -> dict[str, Any]:
        """The ``<prefix>/bus/stats`` reply (``server/app/diagnostics.py``)."""
        return stats_payload(self)

    def _callback_error(self, where: str) -> None:
        self.stats.callback_errors += 1
        if self.stats.callback_errors <= 10 or self.stats.callback_errors % 1000 == 0:
            log.exception("error in the bus's %s (%d so far)", where, self.stats.callback_errors)

    # --- outputs (the tick) -----------------------------------------------------------------
    def feedback(self, f_N: np.ndarray, active: bool) -> None:
        """The force for the Omni on the loop's light ticks (500 Hz: the estimate changes at
        the sensing rate; the bridge holds the newest for its 1 kHz device loop), and at once
        when engagement changes; never raises."""
        publisher = self._force_pub
        if publisher is None:
            return
        try:
            active = bool(active)
            if active == self._force_last_active and not self.loop.light_tick:
                return
            fx, fy, fz = f_N.tolist()
            if not (math.isfinite(fx) and math.isfinite(fy) and math.isfinite(fz)):
                fx, fy, fz, active = 0.0, 0.0, 0.0, False
            publisher.put(encode_force(seq=self._force_seq, f_N=(fx, fy, fz), engaged=active))
            self.loop.arm.teleop_input.on_force_sent(self._force_seq, self.loop.clock())
            self._force_seq += 1
            self._force_last_active = active
            self.stats.forces_sent += 1
        except Exception:
            self._callback_error("feedback")

    def publish(self, snapshot: Snapshot) -> None:
        """One state message (and, when recording, the state and each new safety event)."""
        publisher = self._state_pub
        if publisher is None:
            return
        try:
            data = encode_state(to_state(snapshot))
            publisher.put(data)
            self.stats.states_sent += 1
            events = snapshot.safety.events
            recorder = self.loop.recorder
            if recorder is not None:
                now_ns = time.monotonic_ns()
                recorder.write(TOPIC_STATE, data, now_ns)
                for e in events:
                    if e.seq > self._event_seq:
                        recorder.write(TOPIC_EVENTS, dumps(event_json(e)), now_ns)
                        self.stats.events_recorded += 1
            if events:
                self._event_seq = events[-1].seq
        except Exception:
            self._callback_error("publish")


__all__ = [  # With names of the bus's parts, re-exported.
    "MAX_TICK_COMMAND_BYTES",
    "WORKERS",
    "BusError",
    "BusStats",
    "ZenohBus",
    "dumps",
    "zenoh_config",
]
