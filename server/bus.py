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
import json
import logging
import math
import os
import queue
import sys
import threading
import time
from collections import OrderedDict, deque
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import zenoh

from server.commands import needs_files, prepare
from server.config import ZenohConfig, config_payload
from server.loop import ControlLoop, Snapshot, to_state
from server.loop.stats import HIST_BIN_MS, Histogram
from server.parse_helper import ParseHelper
from server.protocol import CommandError, Keys, encode_force, encode_state, parse_args
from server.protocol.certs import SecureError, server_acl
from server.protocol.commands import (
    MAX_COMMAND_BYTES,
    REGISTRY,
    parse_command,
    parse_fail_safe,
)
from server.protocol.query import MAX_REQUEST_ID_CHARS
from server.protocol.realtime import thread_nice
from server.protocol.session import session_config
from server.recorder import TOPIC_EVENTS, TOPIC_POSE, TOPIC_STATE
from server.trajectories import PathPoint

log = logging.getLogger("server.bus")

POSE_RING = 1024
"""Pose samples buffered between two control ticks. A tick drains up to
``POSES_DRAINED_PER_TICK`` and counts what it does not validate (``POSES_PER_TICK``) as
shed, so Zenoh itself sheds (a full ring drops its oldest, and zenoh-python does not count
them) only when a sender outruns 256 poses a tick for several ticks: a flood, not a burst (a
hostile sender's bursts of 20,000 poses a second reached 359 in one tick; a ring of 64 shed
15,719 of 100,000, uncounted). Each can hold a payload of any size until a tick drains it (a
ring of 256 held up to 25 MB of 100 kB hostile payloads during a stall)."""
BATCH_BYTES = 8192
"""Zenoh's batch size on the server's links (``zenoh_config``)."""
TX_QUEUE_BATCHES = 4
"""Batches queued per link for the force (real time) and state (data high) priorities."""
POSES_DRAINED_PER_TICK = 256
"""Pose samples one tick takes from the ring (~1.2 µs each, 0.3 ms at most); a burst beyond
waits in the ring for the next tick. Draining the whole ring (1024) each tick under a
saturating flood cost the loop twice the deadline misses and the bridge's input 5 % of its
``ok`` time."""
QUERY_RING = 64
"""Command queries buffered between two ticks; a flood beyond drops the oldest (its sender
times out), and never blocks Zenoh's threads."""
MAX_TICK_COMMAND_BYTES = 4096
"""Command payloads parsed in the tick are at most this big (a goal is ~60 bytes). A larger
``trajectory/start`` (inline points, up to ``MAX_COMMAND_BYTES``) is parsed by the parse
helper process off the tick; any other command that large is refused by its size at once."""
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
POINTS_PER_SLICE = 500
"""Validated points turned into path points between two yields of the GIL (``sleep(0)``)."""
ANSWERS_KEPT = 256
"""Answers kept by request id: a client re-sends within its timeout (2-15 s), when a few
commands a second at most come from people and scripts."""
FILE_COMMAND_TIMEOUT_S = 5.0
"""How long a file command's thread waits for the loop to apply it."""
MAX_FILE_COMMANDS = 2
"""File commands in flight at once; more are refused as busy."""
WORKERS = MAX_FILE_COMMANDS + 1
"""The bus's worker threads: one per file command in flight and one for a stats reply, so a
queued job never waits for a worker. Started with the bus: starting a thread from the tick
blocks it until the new thread has run (2-70 ms measured on a loaded 2-core machine)."""


class BusError(RuntimeError):
    """The Zenoh session could not be opened or declared."""


@dataclass
class BusStats:
    """Counters of one bus (``<prefix>/bus/stats`` replies with these)."""

    poses_received: int = 0
    poses_accepted: int = 0
    liveliness_events: int = 0
    forces_sent: int = 0
    states_sent: int = 0
    events_recorded: int = 0
    commands: int = 0
    commands_failed: int = 0
    commands_repeated: int = 0
    """Queries with the request id of one already run (a client sent it again after a query
    that ended with no reply): answered with the first answer, not run again."""
    args_dropped: int = 0
    """Fail-safe commands (the E-STOP) applied with arguments dropped because they did not
    fit (each reply names them in ``dropped``)."""
    callback_errors: int = 0
    poses_shed: int = 0
    """Poses drained but not validated: older than the newest ``POSES_PER_TICK`` of their
    tick (also ``input.shed`` in the state; of the locked stream, also in ``input.missed``)."""
    poses_drained_max: int = 0
    """The most poses one tick drained."""
    pose_drain_capped: int = 0
    """Ticks that drained their ``POSES_DRAINED_PER_TICK`` and left poses in the ring. A run
    of them (more than 1024 poses waiting) lets Zenoh shed the ring's oldest; how many,
    zenoh-python's ring does not say: of the locked stream they are counted by their ``seq``
    (``input.missed``), of any other stream not at all."""


def _request_id(query: zenoh.Query) -> bytes | None:
    """The query's request id (its attachment, ``server/protocol/query.py``), if it has a
    usable one; anything else runs as a command without one."""
    attachment = query.attachment
    if attachment is None or not 0 < len(attachment) <= MAX_REQUEST_ID_CHARS:
        return None  # Sized first: a hostile 1 MB attachment is not copied in the tick.
    return attachment.to_bytes()


def dumps(obj: Any) -> bytes:
    """Compact JSON; NaN/inf (not JSON) become ``null`` instead of invalid tokens."""
    try:
        return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()
    except ValueError:
        return json.dumps(_finite_only(obj), separators=(",", ":"), allow_nan=False).encode()
    except TypeError:
        return json.dumps(obj, separators=(",", ":"), default=str).encode()


def _finite_only(obj: Any) -> Any:
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite_only(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite_only(v) for v in obj]
    return obj


def _reply_info(query: zenoh.Query, payload: bytes) -> None:
    try:
        query.reply(query.key_expr, payload)
    except zenoh.ZError:  # The asker went away; nothing to answer.
        pass


def zenoh_config(config: ZenohConfig) -> zenoh.Config:
    """The server's session config: the file if given, else a loopback peer; in secure mode
    (``secure_dir``) mutual TLS on every endpoint and the access-control list of
    ``server.protocol.certs.server_acl``.

    Raises:
        SecureError: If the secure directory lacks a file, or secure mode meets a config
            file (which would replace its TLS and ACL settings).
    """
    if config.config_file:  # The file as it is (its own endpoints).
        return session_config(
            "server", config_file=config.config_file, secure_dir=config.secure_dir or None
        )
    zc = session_config(
        "server",
        connect=config.connect,
        listen=config.listen,
        secure_dir=config.secure_dir or None,
        lease_ms=config.lease_ms,
    )
    if config.secure_dir:
        acl = server_acl(config.secure_dir, config.prefix)
        zc.insert_json5("access_control", json.dumps(acl))
    # No shared memory with local peers (session_config): Zenoh would map a sender's 16 MB
    # pool for any message over 3 KB (a flood of large payloads added its pages to the
    # server's RSS), and the server reads outside data only as copies.
    # Batches of 8 KB (a state is ~3 kB; larger messages go in fragments): a received sample
    # holds its whole batch's buffer until the tick drains it, so a stall that fills the pose
    # ring of 1024 holds 8 MB, not 64 MB of Zenoh's default 64 KB batches (measured: 10.8
    # against 51 MB of RSS with 1024 held poses, which stays after the drain). Each link
    # takes the smaller of its two ends' batch sizes.
    zc.insert_json5("transport/link/tx/batch_size", str(BATCH_BYTES))
    # A put never waits for a free batch: with Zenoh's default (wait up to 1 ms for one, per
    # message and link) the tick's publish blocked 2-14 ms whenever Zenoh's own tx thread
    # (normal priority) was kept off the CPU on a loaded machine, the slowest ticks of a soak
    # minute; 4 batches a priority (default 2) before a sample is dropped.
    drop = "transport/link/tx/queue/congestion_control/drop"
    zc.insert_json5(f"{drop}/wait_before_drop", "0")
    zc.insert_json5(f"{drop}/max_wait_before_drop_fragments", "0")  # Default 50 ms.
    for priority in ("real_time", "data_high"):
        zc.insert_json5(f"transport/link/tx/queue/size/{priority}", str(TX_QUEUE_BATCHES))
    return zc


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
        self.parser = ParseHelper()
        self._answers: OrderedDict[bytes, dict[str, Any]] = OrderedDict()
        """The newest ``ANSWERS_KEPT`` answers by request id (``server/protocol/query.py``)."""
        self._running: dict[bytes, list[zenoh.Query]] = {}
        """Request ids of off-tick commands in flight, with the queries waiting for them."""
        self._answers_lock = threading.Lock()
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
        self._file_commands = 0
        self._file_lock = threading.Lock()
        self._stats_busy = threading.Event()
        self._jobs: queue.SimpleQueue[Callable[[], None] | None] = queue.SimpleQueue()
        self._workers: list[threading.Thread] = []
        self._sched_matched = False
        self._closed = False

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
        for k in range(WORKERS):
            worker = threading.Thread(target=self._work, name=f"bus-worker-{k}", daemon=True)
            worker.start()
            self._workers.append(worker)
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
        for _ in self._workers:
            self._jobs.put(None)
        self.parser.close()
        if self._on_gc in gc.callbacks:
            gc.callbacks.remove(self._on_gc)

    def _work(self) -> None:
        """A worker thread: run queued jobs until a None."""
        while True:
            job = self._jobs.get()
            if job is None:
                return
            try:
                job()
            except Exception:
                self._callback_error("worker")
            # Let go of the job (and the query it holds) now, not when the next job comes:
            # a query is final only once dropped, and a client's get (consolidated) shows
            # the reply only then.
            del job

    def _match_sched(self) -> None:
        """Once, from the tick's thread: the workers take its real-time policy one priority
        below it (or stay normal when the tick runs normally)."""
        self._sched_matched = True
        try:
            policy = os.sched_getscheduler(0)
            if policy not in (os.SCHED_FIFO, os.SCHED_RR):
                return
            prio = max(1, os.sched_getparam(0).sched_priority - 1)
            for worker in self._workers:
                if worker.native_id is not None:
                    os.sched_setscheduler(worker.native_id, policy, os.sched_param(prio))
            log.info("bus workers: real-time priority %d", prio)
        except (OSError, AttributeError) as e:
            log.warning("bus workers keep normal scheduling: %s", e)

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
        if not self._sched_matched:
            self._match_sched()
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
                    self.loop.teleop_input.note_shed(shed)
                if drained >= POSES_DRAINED_PER_TICK:
                    stats.pose_drain_capped += 1
                stats.poses_drained_max = max(stats.poses_drained_max, drained)
                try:
                    for sample in window:
                        accepted |= self._on_pose(sample)
                finally:
                    window.clear()
            if accepted and self.pose_to_tick_ms is not None:
                newest = self.loop.teleop_input.newest()
                if newest is not None:
                    self.pose_to_tick_ms.add((time.monotonic_ns() - newest.t_ns) * 1e-6)
            if not light:
                return  # Liveliness and queries wait for the next light tick (≤ 1 ms).
            for _ in range(QUERIES_PER_TICK):
                if (query := self._queries.try_recv()) is None:
                    break
                self._on_command(query)
            if (info := self._info_queries.try_recv()) is not None:
                # The reply is ready-made, but sending it is the workers' (as every reply).
                self._jobs.put(lambda: _reply_info(info, self._info_payload))
            if not self._stats_busy.is_set() and (q := self._stats_queries.try_recv()) is not None:
                # Building the reply (histograms to JSON, ~1.5 ms) is not the tick's work; one
                # reply at a time, the rest wait in their ring.
                self._stats_busy.set()
                self._jobs.put(lambda: self._reply_stats(q))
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

    def _on_command(self, query: zenoh.Query) -> None:
        key = str(query.key_expr)
        if any(c in key for c in "*$"):
            return  # Wildcard queries (e.g. a `get sher/**`) run no command.
        self.stats.commands += 1
        rid = _request_id(query)
        if rid is not None and self._repeat(query, rid):
            return
        name = key[len(self.keys.prefix) + len("/cmd/") :]
        payload = query.payload
        size = 0 if payload is None else len(payload)  # No copy: the size is known.
        spec = REGISTRY.get(name)
        if spec is not None and spec.fail_safe:
            self._answer(query, rid, self._fail_safe(name, payload, size))
            return
        try:
            if size > MAX_TICK_COMMAND_BYTES:
                if name not in REGISTRY:
                    parse_command(name, {})  # Unknown: its reason.
                big = name == "trajectory/start"
                if not big or size > MAX_COMMAND_BYTES:
                    limit = MAX_COMMAND_BYTES if big else MAX_TICK_COMMAND_BYTES
                    raise CommandError(f"{name}: payload of {size} bytes > {limit}")
                self._off_tick(query, rid, name, payload)
                return
            args = parse_command(name, parse_args(None if payload is None else payload.to_bytes()))
        except CommandError as e:
            self._answer(query, rid, {"ok": False, "error": str(e)})
            return
        if needs_files(name, args):
            self._off_tick(query, rid, name, payload if name == "trajectory/start" else args)
            return
        self._answer(query, rid, self.loop.apply(name, args))

    def _fail_safe(self, name: str, payload: zenoh.ZBytes | None, size: int) -> dict[str, Any]:
        """Apply a fail-safe command (the E-STOP) whatever its payload: what does not fit
        is dropped, counted (``args_dropped``) and named in the reply's ``dropped``."""
        raw: Any = {}
        why = ""
        if size > MAX_TICK_COMMAND_BYTES:
            why = f"a payload of {size} bytes > {MAX_TICK_COMMAND_BYTES}, not read"
        elif payload is not None and size:
            try:
                raw = parse_args(payload.to_bytes())
            except CommandError as e:
                why = str(e)
        args, dropped = parse_fail_safe(name, raw)
        reply = self.loop.apply(name, args)
        dropped = "; ".join(x for x in (why, dropped) if x)
        if not dropped:
            return reply
        self.stats.args_dropped += 1
        return {**reply, "dropped": dropped}

    def _off_tick(self, query: zenoh.Query, rid: bytes | None, name: str, work_on: Any) -> None:
        """Do a command's heavy part in a worker thread, reply once the loop applied it.

        ``trajectory/start`` (a large payload, or a path file): the parse helper process
        parses and validates it, so no JSON parse holds this process's GIL; the thread turns
        the validated points into path points a slice at a time. ``record/start``: the
        recording is opened here (``work_on`` is then the parsed arguments).
        """
        with self._file_lock:
            if self._file_commands >= MAX_FILE_COMMANDS:
                self._answer(query, rid, {"ok": False, "error": "busy: another file command runs"})
                return
            self._file_commands += 1
        if rid is not None:
            with self._answers_lock:
                self._running[rid] = []  # Repeats arriving meanwhile wait for this answer.

        def work() -> None:
            reply: dict[str, Any]
            try:
                if name == "trajectory/start":
                    data = b"" if work_on is None else work_on.to_bytes()
                    ready = self._trajectory_args(data)
                else:
                    ready = prepare(name, work_on, self.loop.config.files)
                ticket = self.loop.commands.queue_parsed(name, ready)
                reply = ticket.result(timeout=FILE_COMMAND_TIMEOUT_S)
            except CommandError as e:
                reply = {"ok": False, "error": str(e)}
            except Exception as e:  # Answered all the same: the asker never waits it out.
                self._callback_error("off-tick command")
                reply = {"ok": False, "error": f"{name} failed: {type(e).__name__}"}
            finally:
                with self._file_lock:
                    self._file_commands -= 1
            self._answer(query, rid, reply)

        self._jobs.put(work)

    def _trajectory_args(self, payload: bytes) -> dict[str, Any]:
        """A ``trajectory/start`` payload → arguments the loop applies as they are."""
        points, label = self.parser.trajectory(payload, self.loop.config.files.path_dirs)
        p_m = points[:, :3] * 1e-3
        d = points[:, 3:].copy()
        path: list[PathPoint] = []
        for i in range(0, len(points), POINTS_PER_SLICE):
            path += [PathPoint(p_m[j], d[j]) for j in range(i, min(i + POINTS_PER_SLICE, len(d)))]
            time.sleep(0)  # Let the tick have the GIL.
        return {"path": None, "points": None, "path_points": path, "label": label or "points"}

    def _repeat(self, query: zenoh.Query, rid: bytes) -> bool:
        """A query whose request id ran already (answered with that answer) or runs now
        (answered with it when it ends): True; a new id: False."""
        with self._answers_lock:
            answer = self._answers.get(rid)
            if answer is None and (waiting := self._running.get(rid)) is not None:
                waiting.append(query)
                self.stats.commands_repeated += 1
                return True
        if answer is None:
            return False
        self.stats.commands_repeated += 1
        self._reply(query, answer)
        return True

    def _answer(self, query: zenoh.Query, rid: bytes | None, reply: dict[str, Any]) -> None:
        """Reply, and keep the answer under the query's request id (if any) for repeats.

        The reply carries ``tick``, the loop's tick count when it was answered: the command
        was applied at that tick or before, so a state of a later tick reflects it (what a
        client's waits check; a state published before may still arrive after the reply)."""
        reply = {**reply, "tick": self.loop.tick_count}
        waiting: list[zenoh.Query] = []
        if rid is not None:
            with self._answers_lock:
                self._answers[rid] = reply
                while len(self._answers) > ANSWERS_KEPT:
                    self._answers.popitem(last=False)
                waiting = self._running.pop(rid, [])
        for q in (query, *waiting):
            self._reply(q, reply)

    def _reply(self, query: zenoh.Query, reply: dict[str, Any]) -> None:
        if not reply.get("ok"):
            self.stats.commands_failed += 1
        try:
            query.reply(query.key_expr, dumps(reply))
        except Exception:
            self._callback_error("reply")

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
        """Counters; the loop's stage medians; run-long histograms (bins of ``hist_bin_ms``)
        of whole-tick time, lag and, with timing on, pose -> tick latency."""
        loop = self.loop
        out: dict[str, Any] = {"v": 1, **asdict(self.stats)}
        # With the counters: the cut a client compares its own count of sent poses with (the
        # ring keeps each sender's order, so every pose up to it was drained, shed or missed).
        newest = loop.teleop_input.newest()
        out["pose_seq"] = None if newest is None else newest.seq
        out["tick"] = loop.tick_count
        # The bus's workers are there from the start (idle ones wait in a queue, no GIL).
        out["python_threads"] = sorted(t.name for t in threading.enumerate())
        out["t"] = loop.t
        out["stages_us_p50"] = loop.times.stage_p50_us()
        out["hist_bin_ms"] = HIST_BIN_MS
        out["tick_ms_hist"] = loop.times.tick_hist.sparse()
        if self.driver is not None:
            out["lag_ms_hist"] = self.driver.lag_hist.sparse()
            out["deadline_misses"] = self.driver.misses
            out["dropped_ticks"] = self.driver.dropped
            out["driver_ticks"] = self.driver.ticks
        if self.pose_to_tick_ms is not None:
            out["pose_to_tick_ms_hist"] = self.pose_to_tick_ms.sparse()
        out["poll_ms_hist"] = self.poll_ms.sparse()
        out["poll_cpu_ms_hist"] = self.poll_cpu_ms.sparse()
        out["tick_cpu_ms_hist"] = loop.times.tick_cpu_hist.sparse()
        out["tick_wait_ms_hist"] = loop.times.tick_wait_hist.sparse()
        out["slow_ticks"] = list(loop.times.slow)
        out["gc_ms_hist"] = self.gc_ms.sparse()
        return out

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
            self.loop.teleop_input.on_force_sent(self._force_seq, self.loop.clock())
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
                        recorder.write(TOPIC_EVENTS, dumps(_event_json(e)), now_ns)
                        self.stats.events_recorded += 1
            if events:
                self._event_seq = events[-1].seq
        except Exception:
            self._callback_error("publish")


def _event_json(e: Any) -> dict[str, Any]:
    return {
        "seq": e.seq,
        "t": e.t,
        "from": e.from_state.name,
        "to": e.to_state.name,
        "cause": e.cause,
        "values": dict(e.values),
    }


__all__ = ["BusError", "BusStats", "ZenohBus", "dumps", "zenoh_config"]
