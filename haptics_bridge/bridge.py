"""The bridge: a device backend on one side, Zenoh on the other.

Each tick (1 kHz by default, scheduled on absolute ``time.perf_counter``
deadlines so the rate does not drift) the bridge reads the device, drains the
force subscriber, publishes one pose payload (schema v3: it names the bridge's
random session, which its liveliness token ``<prefix>/omni/alive/<session>`` carries
too, so the server locks onto this one stream; and it echoes the newest force ``seq``
received, so the server can time the round trip) and renders the newest force.

Outside data never ends the loop: every exception from a force payload (or a
Zenoh sample) is a counted rejection in ``force_rejected``; Zenoh's thread only queues the
payloads (``FORCE_QUEUE``), and a flood that overflows the queue is counted in
``force_dropped``, so every payload that reached the bridge is accounted for. The session
reconnects to the server within ``RECONNECT_PERIOD_MS`` of it coming back.

Safety on the force path: a force is rendered only while the newest valid
force message is younger than ``force_timeout_s``, says ``engaged``, and the
server's liveliness token has not gone away; its magnitude is clamped to
``max_force_N``. Anything else renders zero.

Status lines go to stdout as ``status {json}`` every ``stats_period_s`` and
``stats {json}`` once at shutdown; human-readable logs go to stderr.
"""

from __future__ import annotations

import collections
import json
import logging
import math
import sys
import threading
import time
from dataclasses import asdict, dataclass
from typing import Any, TextIO

import numpy as np
import zenoh

from server.protocol import (
    DEFAULT_CONNECT,
    DEFAULT_PREFIX,
    Keys,
    PayloadError,
    decode_force,
    encode_pose,
    new_session,
)
from server.protocol.realtime import Pacer, request_realtime
from server.protocol.session import session_config

from .auto_clutch import AutoClutch
from .devices.base import DeviceReading, HapticDevice

log = logging.getLogger("haptics_bridge")

FORCE_QUEUE = 256
"""Force payloads kept between two device ticks. Beyond it (a flood, or a stalled device
loop) the oldest are dropped unread and counted in ``force_dropped``, never lost silently:
a Zenoh ring channel would drop them without a count."""

RECONNECT_PERIOD_MS = 100
"""Zenoh ``connect/retry``: the bridge tries the server's endpoint this often while it is
away (Zenoh's default starts at 1 s and backs off to 4 s)."""


@dataclass(frozen=True)
class BridgeConfig:
    """Bridge settings.

    Attributes:
        connect: Zenoh endpoints to connect to (the server listens there).
        zenoh_config_file: A Zenoh JSON5 config used as is instead of the
            loopback defaults (multi-host setups); ``connect`` is inserted
            into it only when given explicitly (non-empty).
        prefix: Key prefix.
        rate_hz: Pose publishing rate.
        lease_ms: Zenoh ``transport/link/tx/lease``: a stopped peer is
            noticed after about this long (default Zenoh: 10 s).
        duration_s: Stop after this long; None runs until a signal.
        stats_period_s: Period of the ``status`` lines on stdout.
        max_force_N: Force magnitude clamp before the device.
        force_timeout_s: Render zero when no valid force arrived for this long (20 ms: the
            server sends one a tick; its own watchdog holds the goal after 20 ms without a
            pose, and a force that old is stale for the hand. The bridge's only other sign of
            a killed server, the link closing, waits for the kernel to tear the dead
            process's memory down first: 12-61 ms measured on a loaded machine).
        wait_server_s: Before starting the device clock, wait up to this long
            for the server's liveliness token (0: start at once). Useful with
            the sim's scripted clutch click when the server starts later.
        rt_priority: SCHED_FIFO priority the device loop asks for (0: do not ask);
            refused, it runs normally and logs so.
        cpu_latency_us: With ``rt_priority`` > 0, the CPU wake-up latency bound it holds
            while it runs (``server/protocol/realtime.py: hold_cpu_latency``; -1: none).
        max_backlog_s: A late loop catches up at most this far; a longer stall
            (machine stalled, SIGSTOP) skips device ticks instead of bursting.
        secure_dir: Secure mode (``--secure DIR``): mutual TLS with DIR's bridge
            certificate, the only one the server lets put poses (``server/protocol/certs.py``).
        auto_clutch: Click the clutch whenever the server's state says it waits for one from
            this bridge (``haptics_bridge/auto_clutch.py``); for scripted devices only.
        scripted: The device is scripted (sim, replay): the bridge declares its
            scripted-device token and clicks when the page's operator asks
            (``input/engage``), with or without ``auto_clutch``. Never for a real Omni.
    """

    connect: tuple[str, ...] = (DEFAULT_CONNECT,)
    zenoh_config_file: str | None = None
    prefix: str = DEFAULT_PREFIX
    rate_hz: float = 1000.0
    lease_ms: int = 1000
    duration_s: float | None = None
    stats_period_s: float = 1.0
    max_force_N: float = 3.3
    force_timeout_s: float = 0.02
    wait_server_s: float = 0.0
    rt_priority: int = 0
    cpu_latency_us: int = 0
    max_backlog_s: float = 0.020
    secure_dir: str | None = None
    auto_clutch: bool = False
    scripted: bool = False

    def __post_init__(self) -> None:
        # One setting per message, with the value it got (a CLI user sees which flag to fix).
        checks = (
            (0 < self.rate_hz < math.inf, "rate_hz", "must be > 0 (Hz, finite)", self.rate_hz),
            (self.max_force_N >= 0, "max_force_N", "must be >= 0", self.max_force_N),
            (
                self.duration_s is None or 0 < self.duration_s < math.inf,
                "duration",
                "must be a number of seconds > 0",
                self.duration_s,
            ),
            (
                0 < self.stats_period_s < math.inf,
                "stats_period",
                "must be a number of seconds > 0",
                self.stats_period_s,
            ),
            (
                0 <= self.wait_server_s < math.inf,
                "wait_server",
                "must be seconds >= 0",
                self.wait_server_s,
            ),
            (
                0 <= self.max_backlog_s < math.inf,
                "max_backlog",
                "must be seconds >= 0",
                self.max_backlog_s,
            ),
            (
                0 < self.force_timeout_s < math.inf,
                "force_timeout",
                "must be seconds > 0",
                self.force_timeout_s,
            ),
            (
                0 <= self.rt_priority <= 99,
                "rt_priority",
                "must be 0 (none) to 99",
                self.rt_priority,
            ),
            (self.lease_ms >= 1, "lease_ms", "must be >= 1", self.lease_ms),
            (
                self.cpu_latency_us >= -1,
                "cpu_latency_us",
                "must be >= 0 (or -1: leave it)",
                self.cpu_latency_us,
            ),
        )
        for ok, name, rule, value in checks:
            if not ok:
                raise ValueError(f"{name} {rule}, got {value!r}")
        Keys(self.prefix)


def zenoh_config(config: BridgeConfig) -> zenoh.Config:
    """Build the bridge's Zenoh session config.

    Without a config file: a peer that connects to ``config.connect``,
    listens nowhere, has multicast scouting off and a short link lease; in secure mode
    its endpoints are mutual TLS with the bridge certificate.

    Raises:
        SecureError: If the secure directory lacks a file.
    """
    zc = session_config(
        "bridge",
        connect=config.connect,
        config_file=config.zenoh_config_file,
        secure_dir=config.secure_dir,
        lease_ms=config.lease_ms,
    )
    if config.zenoh_config_file is not None:
        return zc
    zc.insert_json5(
        "connect/retry",
        json.dumps(
            {
                "period_init_ms": RECONNECT_PERIOD_MS,
                "period_max_ms": RECONNECT_PERIOD_MS,
                "period_increase_factor": 1.0,
            }
        ),
    )
    return zc


@dataclass
class BridgeStats:
    """Counters reported in the status lines.

    Attributes:
        elapsed_s: Device clock at the last tick.
        poses_sent: Pose payloads published.
        rate_hz: Publishing rate over the last status period (wall clock).
        skipped_ticks: Ticks skipped after falling more than 20 ms behind.
        max_lateness_ms: Worst lag behind the schedule at the end of a tick.
        force_received: Valid force payloads received.
        force_rejected: Force payloads refused (schema or sequence).
        force_dropped: Force payloads dropped unread because more than ``FORCE_QUEUE``
            arrived between two device ticks (the oldest go; the newest is what counts).
        force_last_N: Magnitude of the newest valid force command.
        force_max_N: Largest valid force command magnitude.
        force_rendered_N: Magnitude last sent to the device (after the gates).
        server_alive: Server liveliness (None until first seen or lost).
        force_fresh: The newest valid force is younger than ``force_timeout_s``.
        rt_sched: The device loop runs under SCHED_FIFO (``rt_priority`` asked and granted).
        rt_detail: What real-time set-up the device loop asked for and got, or why not.
        auto_clicks: Clutch clicks made for the server (``auto_clutch``).
        state_refused: State payloads the automatic clutch could not read (or too big).
    """

    elapsed_s: float = 0.0
    poses_sent: int = 0
    rate_hz: float = 0.0
    skipped_ticks: int = 0
    max_lateness_ms: float = 0.0
    force_received: int = 0
    force_rejected: int = 0
    force_dropped: int = 0
    force_last_N: float = 0.0
    force_max_N: float = 0.0
    force_rendered_N: float = 0.0
    server_alive: bool | None = None
    force_fresh: bool = False
    rt_sched: bool = False
    rt_detail: str = "not started"
    auto_clicks: int = 0
    state_refused: int = 0


class Bridge:
    """Publishes a device's pose over Zenoh and renders the server's force.

    Args:
        device: The device backend.
        config: Bridge settings.
        out: Stream for the ``status``/``stats`` lines.
    """

    def __init__(
        self, device: HapticDevice, config: BridgeConfig, *, out: TextIO = sys.stdout
    ) -> None:
        self.device = device
        self.config = config
        self.keys = Keys(config.prefix)
        self.stats = BridgeStats()
        self._out = out
        self._seq = 0
        self._force_N = np.zeros(3)
        self._force_engaged = False
        self._force_seq: int | None = None
        self._force_t = -math.inf
        self._server_seen = threading.Event()
        self._forces: collections.deque[bytes] = collections.deque()
        self._forces_lock = threading.Lock()
        self.session = new_session()
        """This bridge's random session id (in its token and every pose)."""
        self.scripted = config.scripted or config.auto_clutch
        """Declares the scripted-device token; clicks when asked (or always, auto_clutch)."""
        self.auto_clutch = (
            AutoClutch(self.session, always=config.auto_clutch) if self.scripted else None
        )

    def _on_server_liveliness(self, sample: zenoh.Sample) -> None:
        try:
            alive = sample.kind == zenoh.SampleKind.PUT
            self.stats.server_alive = alive
            if alive:
                self._server_seen.set()
            log.info("server %s (%s)", "alive" if alive else "gone", sample.key_expr)
        except Exception:
            log.exception("server liveliness sample not understood")

    def _on_state(self, sample: zenoh.Sample) -> None:
        try:
            assert self.auto_clutch is not None
            self.auto_clutch.on_state(sample.payload.to_bytes())
        except Exception:
            log.exception("state sample not understood")

    def _reject_force(self, e: Exception) -> None:
        self.stats.force_rejected += 1
        if self.stats.force_rejected <= 10 or self.stats.force_rejected % 1000 == 0:
            log.warning(
                "force payload refused (%d so far): %s", self.stats.force_rejected, str(e)[:200]
            )

    def _on_force_arrival(self, sample: zenoh.Sample) -> None:
        """Zenoh's thread: queue the payload for the device loop (no parsing here); a full
        queue drops its oldest entry and counts it."""
        try:
            payload = sample.payload.to_bytes()
        except Exception as e:
            self._reject_force(e)
            return
        with self._forces_lock:
            if len(self._forces) >= FORCE_QUEUE:
                self._forces.popleft()
                self.stats.force_dropped += 1
            self._forces.append(payload)

    def _drain_forces(self, now: float) -> None:
        with self._forces_lock:
            payloads, self._forces = self._forces, collections.deque()
        for payload in payloads:
            self._on_force_payload(payload, now)

    def _on_force_payload(self, payload: bytes, now: float) -> None:
        """One force payload; every failure (of the payload or of anything it makes us do)
        is a counted rejection, never an exception out of the loop."""
        try:
            self._handle_force(payload, now)
        except Exception as e:
            self._reject_force(e)

    def _handle_force(self, payload: bytes, now: float) -> None:
        try:
            msg = decode_force(payload)
        except PayloadError as e:
            self._reject_force(e)
            return
        # A restarted server starts its sequence again: accept it once the old stream is stale.
        stale = now - self._force_t > self.config.force_timeout_s
        if self._force_seq is not None and msg.seq <= self._force_seq and not stale:
            self.stats.force_rejected += 1
            return
        f = np.array(msg.f_N)
        norm = float(np.linalg.norm(f))
        if norm > self.config.max_force_N:
            f *= self.config.max_force_N / norm
        self._force_seq, self._force_t = msg.seq, now
        self._force_N, self._force_engaged = f, msg.engaged
        self.stats.force_received += 1
        self.stats.force_last_N = norm
        self.stats.force_max_N = max(self.stats.force_max_N, norm)

    def _force_to_render(self, now: float) -> np.ndarray:
        fresh = now - self._force_t <= self.config.force_timeout_s
        self.stats.force_fresh = fresh
        if fresh and self._force_engaged and self.stats.server_alive is not False:
            return self._force_N
        return np.zeros(3)

    def _publish(self, publisher: zenoh.Publisher, reading: DeviceReading) -> None:
        p_m, q_wxyz, buttons = reading
        publisher.put(
            encode_pose(
                seq=self._seq,
                t_ns=time.monotonic_ns(),
                p_m=p_m.tolist(),
                q_wxyz=q_wxyz.tolist(),
                clutch=buttons.clutch,
                grip=buttons.grip,
                force_seq=self._force_seq,
                session=self.session,
            )
        )
        self._seq += 1
        self.stats.poses_sent += 1

    def _report(self, kind: str) -> dict[str, Any]:
        line = {**asdict(self.stats), "session": self.session, **self.device.stats()}
        print(f"{kind} {json.dumps(line)}", file=self._out, flush=True)
        return line

    def run(self, stop: threading.Event) -> BridgeStats:
        """Run until ``stop`` is set, the duration ends or the device finishes.

        Raises:
            zenoh.ZError: If the Zenoh session cannot be opened.
            DeviceError: If the device fails while running.
        """
        cfg = self.config
        # Real time before the session opens: Zenoh's threads (the pose's send, the force's
        # receive) are created by it and inherit the policy. With only the device loop under
        # SCHED_FIFO, they were left to compete with every other process on a loaded machine:
        # poses went out late or were shed, and teleop dropped out (bench/fuzz.py).
        rt = request_realtime(cfg.rt_priority, cfg.cpu_latency_us)
        self.stats.rt_sched, self.stats.rt_detail = rt.sched_fifo, rt.detail
        asked = cfg.rt_priority > 0
        (log.warning if asked and not rt.sched_fifo else log.info)("device loop: %s", rt.detail)
        session = zenoh.open(zenoh_config(cfg))
        try:
            publisher = session.declare_publisher(
                self.keys.pose,
                congestion_control=zenoh.CongestionControl.DROP,
                priority=zenoh.Priority.REAL_TIME,
                express=True,
            )
            force_sub = session.declare_subscriber(self.keys.force, self._on_force_arrival)
            server_sub = session.liveliness().declare_subscriber(
                self.keys.server_alive, self._on_server_liveliness, history=True
            )
            token = session.liveliness().declare_token(self.keys.bridge_token(self.session))
            scripted_token = (
                session.liveliness().declare_token(self.keys.scripted_token(self.session))
                if self.scripted
                else None
            )
            state_sub = (
                None
                if self.auto_clutch is None
                else session.declare_subscriber(self.keys.state, self._on_state)
            )
            log.info(
                "bridge up: %s -> %s, %s, session %s",
                cfg.connect,
                self.keys.pose,
                self.keys.force,
                self.session,
            )
            if cfg.wait_server_s > 0 and not self._server_seen.wait(cfg.wait_server_s):
                log.warning("no server token after %.1f s: starting anyway", cfg.wait_server_s)
            try:
                self._loop(stop, publisher)
            finally:
                self.device.render_force(np.zeros(3))
                self.stats.force_rendered_N = 0.0
                token.undeclare()
                if scripted_token is not None:
                    scripted_token.undeclare()
                if state_sub is not None:
                    state_sub.undeclare()
                server_sub.undeclare()
                force_sub.undeclare()
        finally:
            session.close()
            rt.release()
            self._report("stats")
        return self.stats

    def _loop(self, stop: threading.Event, publisher: zenoh.Publisher) -> None:
        cfg = self.config
        period = 1.0 / cfg.rate_hz
        # No spinning: under SCHED_FIFO a spin would keep this process's own Zenoh threads
        # (at the same priority: FIFO does not preempt among equals) off the CPU, and the
        # forces then arrive late in bursts.
        pacer = Pacer(period, max_backlog_s=cfg.max_backlog_s, spin_s=0.0)
        t0 = pacer.next_t
        k = 0
        next_report_s = cfg.stats_period_s
        sent_at_report, wall_at_report = 0, t0
        while not stop.is_set():
            t_s = k * period
            if cfg.duration_s is not None and t_s >= cfg.duration_s:
                break
            reading = self.device.read(t_s)
            if self.device.finished:
                break
            now = time.perf_counter()
            if self.auto_clutch is not None:
                reading = self.auto_clutch.apply(reading, now)
                self.stats.auto_clicks = self.auto_clutch.clicks
                self.stats.state_refused = self.auto_clutch.states_refused
            self._drain_forces(now)
            self._publish(publisher, reading)
            f = self._force_to_render(now)
            self.device.render_force(f)
            self.stats.force_rendered_N = float(np.linalg.norm(f))
            self.stats.elapsed_s = t_s
            if t_s >= next_report_s:
                sent = self.stats.poses_sent - sent_at_report
                self.stats.rate_hz = round(sent / (now - wall_at_report), 1)
                sent_at_report, wall_at_report = self.stats.poses_sent, now
                self._report("status")
                next_report_s += cfg.stats_period_s
            k += 1
            skipped = pacer.wait()
            self.stats.max_lateness_ms = max(self.stats.max_lateness_ms, pacer.lag_s * 1e3)
            if skipped:
                # Far behind (machine stalled, SIGSTOP): device ticks are skipped, not burst.
                # seq counts device ticks: the gap tells the server how long the silence
                # was, so it allows that much motion (not a rejected jump).
                k += skipped
                self._seq += skipped
                self.stats.skipped_ticks += skipped
