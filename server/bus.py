"""The server's Zenoh bus: pose in, force and state out, commands as queryables.

One Zenoh session (peer mode) per server process. The bus never mutates robot state: poses
go to ``ControlLoop.offer_pose`` (validated and counted there), liveliness to
``ControlLoop.offer_liveliness``, commands through ``loop.commands`` (the same API the web
UI uses), and state is read from the loop's immutable snapshot.

Keys (default prefix ``sher``; see ``docs/protocol.md``):

======================  ==========  ==================================================
``sher/omni/pose``      subscriber  bridge -> server, 1 kHz, drained by every control tick
``sher/omni/alive``     liveliness  the bridge's token (subscribed with history)
``sher/omni/force``     publisher   server -> bridge, each control tick in omni mode
``sher/server/alive``   token       this server
``sher/state``          publisher   telemetry JSON at ``state_rate_hz`` (100 Hz)
``sher/cmd/<name>``     queryable   one command per query, reply ``{ok, error?}``
``sher/bus/stats``      queryable   the bus's own counters (diagnostics, bench)
======================  ==========  ==================================================

Threads: the pose stream has no Python callback. Zenoh's own threads put each sample in a
ring buffer (``POSE_RING`` deep, the oldest dropped when full) without taking the GIL, and
every control tick drains it (``ControlLoop.pose_source``): each payload is validated and
counted in the loop's thread, and nothing else competes with the tick for the interpreter
at 1 kHz. Liveliness and commands are Python callbacks on Zenoh's threads (rare); the bus
adds one thread that publishes telemetry. The force callback runs in the control loop's
thread and only encodes and hands one sample to a non-blocking (DROP) publisher.

Timing (``timing=True`` or the environment variable ``SHER_BUS_TIMING=1``): the bus also
measures, on this host's ``CLOCK_MONOTONIC`` shared with a local bridge, pose -> arrival
(the sender's ``t_ns`` to the tick that drains the ring) and pose -> tick (to the control tick
that consumed the sample, observed by wrapping ``loop.teleop_input.take``), and adds a
``bus`` object to each state payload naming the newest pose reflected in it, so a client
can measure pose -> state end to end. ``bench/latency.py`` uses this.
"""

from __future__ import annotations

import json
import logging
import math
import os
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import zenoh

from haptics_bridge.protocol import Keys, encode_force
from server.config import ZenohConfig
from server.recorder import TOPIC_EVENTS, TOPIC_POSE, TOPIC_STATE

POSE_RING = 256
"""Pose samples buffered between two control ticks (256 ms at 1 kHz; a longer stall of the
loop drops the oldest, which the bench counts as lost)."""

if TYPE_CHECKING:
    from server.loop import ControlLoop, Snapshot

log = logging.getLogger("server.bus")

COMMANDS: tuple[str, ...] = (
    "mode",
    "estop",
    "reset",
    "ack",
    "goal",
    "trajectory/start",
    "trajectory/stop",
    "scale",
    "max_speed",
    "record/start",
    "record/stop",
)
"""Command names served under ``<prefix>/cmd/<name>`` (dispatched by ``CommandApi.call``)."""

COMMAND_TIMEOUT_S = 0.5
"""How long a command query waits for the control loop to apply the command."""

SLOW_COMMAND_TIMEOUT_S: dict[str, float] = {"record/start": 5.0, "record/stop": 5.0}
"""Commands the loop applies slowly: opening a file, flushing the recorder's queue on close.
A shorter wait would answer "timed out" for a command that then succeeds."""

MAX_COMMAND_BYTES = 1 << 20
"""Command payloads larger than this are refused before parsing (inline trajectories)."""

MIN_FORCE_INTERVAL_NS = 500_000
"""Force samples are published at most this often (the loop calls once per tick)."""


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
    callback_errors: int = 0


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


def parse_args(payload: bytes | None) -> dict[str, Any]:
    """A command's arguments: a JSON object (empty payload = ``{}``).

    Raises:
        ValueError: If the payload is too large, not UTF-8 JSON or not an object.
    """
    if not payload or not payload.strip():
        return {}
    if len(payload) > MAX_COMMAND_BYTES:
        raise ValueError(f"payload of {len(payload)} bytes > {MAX_COMMAND_BYTES}")
    try:
        obj = json.loads(payload.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as e:
        raise ValueError(f"arguments are not JSON: {e}") from None
    if not isinstance(obj, dict):
        raise ValueError(f"arguments must be a JSON object, got {type(obj).__name__}")
    return obj


def zenoh_config(config: ZenohConfig) -> zenoh.Config:
    """The server's session config: the file if given, else a loopback peer."""
    if config.config_file:
        return zenoh.Config.from_file(config.config_file)
    zc = zenoh.Config()
    zc.insert_json5("mode", '"peer"')
    zc.insert_json5("listen/endpoints", json.dumps(list(config.listen)))
    zc.insert_json5("connect/endpoints", json.dumps(list(config.connect)))
    zc.insert_json5("scouting/multicast/enabled", "false")
    zc.insert_json5("transport/link/tx/lease", str(int(config.lease_ms)))
    return zc


def _percentiles(values: deque[float] | list[float]) -> dict[str, float | int]:
    if not values:
        return {"n": 0}
    a = np.asarray(values)
    return {
        "n": int(a.size),
        "p50": round(float(np.percentile(a, 50)), 4),
        "p99": round(float(np.percentile(a, 99)), 4),
        "max": round(float(a.max()), 4),
    }


class _Timing:
    """Latency samples on ``CLOCK_MONOTONIC`` (only with timing on)."""

    def __init__(self, loop: ControlLoop, size: int = 200_000) -> None:
        self.lock = threading.Lock()
        self.arrival_ms: deque[float] = deque(maxlen=size)
        self.tick_ms: deque[float] = deque(maxlen=size)
        # (tick count before the consuming tick, seq, sender t_ns, take time ns)
        self.takes: deque[tuple[int, int, int, int]] = deque(maxlen=64)
        self._loop = loop
        self._input: Any = loop.teleop_input
        self._orig_take: Callable[[], Any] = self._input.take
        self._input.take = self._take

    def _take(self) -> Any:
        taken = self._orig_take()
        if taken is not None:
            now = time.monotonic_ns()
            sample = taken[0]
            with self.lock:
                self.tick_ms.append((now - sample.t_ns) * 1e-6)
                self.takes.append((self._loop.tick_count, sample.seq, sample.t_ns, now))
        return taken

    def on_arrival(self, payload: bytes, now_ns: int) -> None:
        try:
            t_ns = json.loads(payload)["t_ns"]
        except (ValueError, KeyError, TypeError):
            return
        with self.lock:
            self.arrival_ms.append((now_ns - int(t_ns)) * 1e-6)

    def reflected(self, tick: int) -> dict[str, int] | None:
        """The newest pose consumed by a tick that the snapshot of ``tick`` includes."""
        with self.lock:
            for before, seq, t_ns, take_ns in reversed(self.takes):
                if before < tick:
                    return {"pose_seq": seq, "pose_t_ns": t_ns, "take_ns": take_ns}
        return None

    def summary(self) -> dict[str, Any]:
        with self.lock:
            arrival, tick = list(self.arrival_ms), list(self.tick_ms)
        return {
            "pose_to_arrival_ms": _percentiles(arrival),
            "pose_to_tick_ms": _percentiles(tick),
        }

    def restore(self) -> None:
        self._input.take = self._orig_take


class ZenohBus:
    """Connects a ``ControlLoop`` to Zenoh (see module docstring for the keys).

    Args:
        loop: The control loop (running under ``RealtimeDriver`` or stepped).
        config: Endpoints, prefix, lease and telemetry rate.
        timing: Measure latencies (default: the ``SHER_BUS_TIMING`` environment variable).
    """

    def __init__(self, loop: ControlLoop, config: ZenohConfig, *, timing: bool | None = None):
        if not config.state_rate_hz > 0:
            raise ValueError(f"zenoh.state_rate_hz must be > 0, got {config.state_rate_hz}")
        self.loop = loop
        self.config = config
        self.keys = Keys(config.prefix)
        self.stats = BusStats()
        if timing is None:
            timing = os.environ.get("SHER_BUS_TIMING", "") not in ("", "0")
        self._timing_on = timing
        self._timing: _Timing | None = None
        self._session: zenoh.Session | None = None
        self._declared: list[Any] = []
        self._force_pub: zenoh.Publisher | None = None
        self._state_pub: zenoh.Publisher | None = None
        self._pose_sub: zenoh.Subscriber | None = None
        self._force_seq = 0
        self._force_last_ns = 0
        self._force_last_active: bool | None = None
        self._force_lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._closed = False
        self._close_lock = threading.Lock()
        self._events_seen: tuple[Any, ...] = ()

    # --- life cycle ----------------------------------------------------------------------
    def start(self) -> ZenohBus:
        """Open the session, declare everything, hook the loop, start the telemetry thread.

        Raises:
            BusError: If the session cannot be opened (e.g. the listen port is taken).
        """
        keys = self.keys
        try:
            session = zenoh.open(zenoh_config(self.config))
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
                f"{keys.prefix}/state",
                congestion_control=zenoh.CongestionControl.DROP,
                priority=zenoh.Priority.DATA_HIGH,
            )
            self._declared += [self._force_pub, self._state_pub]
            if self._timing_on:
                self._timing = _Timing(self.loop)
            self._pose_sub = session.declare_subscriber(
                keys.pose, zenoh.handlers.RingChannel(POSE_RING)
            )
            self._declared.append(self._pose_sub)
            self._declared.append(
                session.liveliness().declare_subscriber(
                    keys.bridge_alive, self._on_liveliness, history=True
                )
            )
            self._declared.append(
                session.declare_queryable(f"{keys.prefix}/cmd/**", self._on_command)
            )
            self._declared.append(
                session.declare_queryable(f"{keys.prefix}/bus/stats", self._on_stats)
            )
            self._declared.append(session.liveliness().declare_token(keys.server_alive))
        except zenoh.ZError as e:
            self.close()
            raise BusError(f"cannot declare the server's Zenoh entities: {e}") from e
        self._events_seen = self.loop.snapshot.safety.events
        self.loop.on_feedback = self._on_feedback
        self.loop.pose_source = self._drain_poses
        self._thread = threading.Thread(target=self._run_state, name="zenoh-state", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        """Unhook the loop, send a last zero force, undeclare everything, close the session."""
        with self._close_lock:
            if self._closed:
                return
            self._closed = True
        if self.loop.on_feedback == self._on_feedback:
            self.loop.on_feedback = None
        if self.loop.pose_source == self._drain_poses:
            self.loop.pose_source = None
        self._pose_sub = None
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        with self._force_lock:  # Waits for a force put in flight on the loop's thread.
            publisher, self._force_pub = self._force_pub, None
        if publisher is not None:
            try:
                publisher.put(encode_force(seq=self._force_seq, f_N=(0.0, 0.0, 0.0), engaged=False))
            except Exception as e:
                log.debug("last zero force not sent: %s", e)
        if self._timing is not None:
            self._timing.restore()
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

    def __enter__(self) -> ZenohBus:
        return self.start()

    def __exit__(self, *_: object) -> None:
        self.close()

    # --- inputs ---------------------------------------------------------------------------
    def _drain_poses(self) -> None:
        """Called by the control loop at the start of every tick: never blocks or raises."""
        subscriber = self._pose_sub
        if subscriber is None:
            return
        try:
            while (sample := subscriber.try_recv()) is not None:
                self._on_pose(sample)
        except Exception:  # The subscriber undeclared by close() under the loop.
            self._callback_error("pose")

    def _on_pose(self, sample: zenoh.Sample) -> None:
        try:
            now_ns = time.monotonic_ns()
            payload = sample.payload.to_bytes()
            self.stats.poses_received += 1
            if not self.loop.offer_pose(payload):
                return
            self.stats.poses_accepted += 1
            recorder = self.loop.recorder
            if recorder is not None:
                recorder.write(TOPIC_POSE, payload, now_ns)
            if self._timing is not None:
                self._timing.on_arrival(payload, now_ns)
        except Exception:
            self._callback_error("pose")

    def _on_liveliness(self, sample: zenoh.Sample) -> None:
        try:
            alive = sample.kind == zenoh.SampleKind.PUT
            self.stats.liveliness_events += 1
            self.loop.offer_liveliness(alive)
            log.info("bridge %s (%s)", "alive" if alive else "gone", sample.key_expr)
        except Exception:
            self._callback_error("liveliness")

    def _on_command(self, query: zenoh.Query) -> None:
        try:
            key = str(query.key_expr)
            if any(c in key for c in "*$"):
                return  # Wildcard queries (e.g. a `get sher/**`) run no command.
            name = key[len(self.keys.prefix) + len("/cmd/") :]
            reply = self._command(name, query.payload)
            query.reply(query.key_expr, dumps(reply))
        except Exception:
            self._callback_error("command")

    def _command(self, name: str, payload: zenoh.ZBytes | None) -> dict[str, Any]:
        self.stats.commands += 1
        try:
            args = parse_args(None if payload is None else payload.to_bytes())
        except ValueError as e:
            self.stats.commands_failed += 1
            return {"ok": False, "error": str(e)}
        try:
            timeout = SLOW_COMMAND_TIMEOUT_S.get(name, COMMAND_TIMEOUT_S)
            reply = self.loop.commands.call(name, args).result(timeout=timeout)
        except Exception as e:
            log.exception("command %s failed", name)
            reply = {"ok": False, "error": f"{type(e).__name__}: {e}"}
        if not reply.get("ok"):
            self.stats.commands_failed += 1
        return reply

    def _on_stats(self, query: zenoh.Query) -> None:
        try:
            out: dict[str, Any] = {"v": 1, **asdict(self.stats)}
            if self._timing is not None:
                out["timing"] = self._timing.summary()
            query.reply(query.key_expr, dumps(out))
        except Exception:
            self._callback_error("stats")

    def _callback_error(self, where: str) -> None:
        self.stats.callback_errors += 1
        if self.stats.callback_errors <= 10 or self.stats.callback_errors % 1000 == 0:
            log.exception("error in the %s callback (%d so far)", where, self.stats.callback_errors)

    # --- force feedback (control loop thread) ---------------------------------------------
    def _on_feedback(self, f_N: np.ndarray, active: bool) -> None:
        """Called by the loop each tick in omni mode: never blocks, never raises."""
        if not self._force_lock.acquire(blocking=False):
            return  # close() holds it: the bus is going away.
        try:
            publisher = self._force_pub
            if publisher is None:
                return
            now = time.monotonic_ns()
            active = bool(active)
            changed = active != self._force_last_active
            if not changed and now - self._force_last_ns < MIN_FORCE_INTERVAL_NS:
                return
            f = np.asarray(f_N, dtype=float).reshape(3)
            if not np.isfinite(f).all():
                f, active = np.zeros(3), False
            publisher.put(encode_force(seq=self._force_seq, f_N=f.tolist(), engaged=active))
            self._force_seq += 1
            self._force_last_ns = now
            self._force_last_active = active
            self.stats.forces_sent += 1
        except Exception:
            self._callback_error("feedback")
        finally:
            self._force_lock.release()

    # --- telemetry (bus thread) -------------------------------------------------------------
    def _run_state(self) -> None:
        period = 1.0 / self.config.state_rate_hz
        next_t = time.monotonic()
        last: Snapshot | None = None
        data = b""
        while True:
            next_t += period
            now = time.monotonic()
            if next_t < now - period:
                next_t = now + period  # Fell behind (stall): do not burst.
            if self._stop.wait(max(0.0, next_t - now)):
                return
            try:
                snap = self.loop.snapshot
                fresh = snap is not last
                if fresh:
                    last, data = snap, self._encode_state(snap)
                publisher = self._state_pub
                if publisher is None:
                    return
                # A loop slower than the state rate: the same snapshot again (same tick).
                publisher.put(data)
                self.stats.states_sent += 1
                if fresh:
                    self._record_state(snap, data)
            except Exception:
                self._callback_error("state")

    def _encode_state(self, snap: Snapshot) -> bytes:
        telemetry = snap.telemetry()
        if self._timing is not None:
            telemetry["bus"] = self._timing.reflected(snap.tick)
        return dumps(telemetry)

    def _record_state(self, snap: Snapshot, data: bytes) -> None:
        """Each new snapshot once to ``/sher/state``, each new safety event to ``/sher/events``."""
        events = snap.safety.events
        seen = {id(e) for e in self._events_seen}
        new = [e for e in events if id(e) not in seen]
        self._events_seen = events  # Holding the tuple keeps the ids unique.
        recorder = self.loop.recorder
        if recorder is None:
            return
        now_ns = time.monotonic_ns()
        recorder.write(TOPIC_STATE, data, now_ns)
        for e in new:
            recorder.write(TOPIC_EVENTS, dumps(_event_json(e)), now_ns)
            self.stats.events_recorded += 1


def _event_json(e: Any) -> dict[str, Any]:
    return {
        "t": e.t,
        "from": e.from_state.name,
        "to": e.to_state.name,
        "cause": e.cause,
        "values": dict(e.values),
    }


__all__ = ["COMMANDS", "BusError", "BusStats", "ZenohBus", "dumps", "parse_args", "zenoh_config"]
