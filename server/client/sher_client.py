"""``SherClient``: a running server's commands and telemetry from Python, over Zenoh.

The client speaks only the documented protocol (``docs/protocol.md``): it subscribes to
``<prefix>/state`` and decodes each message into a typed :class:`~server.protocol.State`,
and sends each command as a query on ``<prefix>/cmd/<name>``. It needs no MuJoCo and no
access to the server's files, so it works the same against a server on another host.

Arguments are checked against the command registry (:mod:`server.protocol.commands`)
before anything is sent, so a bad one raises :class:`~server.protocol.CommandError` at once,
with the message the server would give. What the server then refuses (a goal during E-STOP,
``record/stop`` when not recording) raises :class:`CommandRefused` with its reason.

Waits only look at states that reflect the last command: a state counts once it arrived
after that command's reply. The server publishes from its control tick after applying
commands, and Zenoh keeps the order of a link's samples (a state, at priority
``DATA_HIGH``, never queues behind a reply at ``DATA``), so no stale state satisfies a wait.
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt
import zenoh

from server.client.errors import (
    CommandRefused,
    MotionHalted,
    ServerTimeout,
    SherError,
    WaitTimeout,
)
from server.protocol import (
    DEFAULT_CONNECT,
    DEFAULT_PREFIX,
    REGISTRY,
    CommandError,
    Keys,
    State,
    StateError,
    decode_state,
    parse_command,
)
from server.protocol.query import CommandQuery
from server.protocol.session import session_config

log = logging.getLogger("server.client")

Mode = Literal["hold", "gizmo", "omni", "trajectory"]
"""The input sources, as in :data:`server.protocol.MODES`."""

DEFAULT_TIMEOUT_S = 10.0
"""Connecting, the first state, and each command's reply (the server itself answers a
command within 0.5 s, or 5 s for one that reads or writes a file)."""
INBOX_STATES = 1000
"""States a slow reader (a subscriber, an iterator) may fall behind by, 10 s at 100 Hz;
beyond that the oldest are dropped and counted."""
STALE_S = 1.0
"""A state stream silent this long (100 Hz normally) means the server stopped."""

COMMAND_METHODS: dict[str, str] = {
    "mode": "mode",
    "estop": "estop",
    "reset": "reset",
    "ack": "ack",
    "goal": "goal",
    "trajectory/start": "trajectory",
    "trajectory/stop": "stop_trajectory",
    "scale": "scale",
    "max_speed": "max_speed",
    "record/start": "record_start",
    "record/stop": "record_stop",
    "input/switch": "switch_input",
    "input/engage": "engage",
    "eye/motion": "eye_motion",
    "rcm/policy": "rcm_policy",
    "task/start": "task_start",
    "task/stop": "task_stop",
    "task/fixture": "task_fixture",
}
"""Each registry command's :class:`SherClient` method (its keywords are the command's
arguments; ``tests/test_client.py`` checks both against the registry)."""

Point = Mapping[str, Sequence[float]]
"""One trajectory point in wire form, ``{"p_eye_mm": [x, y, z], "dir": [dx, dy, dz]}``."""


def tip_error_mm(state: State) -> float:
    """Distance from the tip to the requested goal (what the input asked for), mm."""
    return math.dist(state.tip.p_eye_mm, state.goal.requested_p_eye_mm)


class _Inbox:
    """Numbered states for one reader; the oldest are dropped when it falls behind."""

    def __init__(self, maxlen: int = INBOX_STATES) -> None:
        self._items: deque[tuple[int, State]] = deque(maxlen=maxlen)
        self._ready = threading.Condition()
        self.dropped = 0
        self.closed = False

    def put(self, item: tuple[int, State]) -> None:
        with self._ready:
            if len(self._items) == self._items.maxlen:
                self.dropped += 1
            self._items.append(item)
            self._ready.notify()

    def get(self, timeout: float | None) -> tuple[int, State] | None:
        """The oldest item, or None after ``timeout`` s or once closed."""
        with self._ready:
            self._ready.wait_for(lambda: self._items or self.closed, timeout)
            if self.closed or not self._items:
                return None
            return self._items.popleft()

    def close(self) -> None:
        with self._ready:
            self.closed = True
            self._ready.notify_all()


class StateStream:
    """An iterator over states as they arrive (from :meth:`SherClient.states`).

    A context manager: leaving it (or :meth:`close`) stops the stream. Iteration ends when
    the client closes; a stream silent for ``timeout`` s raises :class:`ServerTimeout`.
    """

    def __init__(
        self, inbox: _Inbox, release: Callable[[_Inbox], None], timeout: float, endpoint: str
    ) -> None:
        self._inbox = inbox
        self._release = release
        self._timeout = timeout
        self._endpoint = endpoint

    @property
    def dropped(self) -> int:
        """States dropped because the reader fell more than ``INBOX_STATES`` behind."""
        return self._inbox.dropped

    def __iter__(self) -> StateStream:
        return self

    def __next__(self) -> State:
        item = self._inbox.get(self._timeout)
        if item is None:
            if self._inbox.closed:
                raise StopIteration
            raise ServerTimeout(
                self._endpoint, f"no state from {self._endpoint} for {self._timeout:g} s"
            )
        return item[1]

    def close(self) -> None:
        self._release(self._inbox)

    def __enter__(self) -> StateStream:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()


class Subscription:
    """A callback run for every state, in order, on a thread of its own.

    A slow callback never delays the client or other subscribers (it falls behind, up to
    ``INBOX_STATES``, then skips the oldest). An exception in it is logged and the
    subscription goes on. A context manager; :meth:`close` stops it.
    """

    def __init__(
        self,
        callback: Callable[[State], object],
        inbox: _Inbox,
        release: Callable[[_Inbox], None],
    ) -> None:
        self._callback = callback
        self._inbox = inbox
        self._release = release
        self._thread = threading.Thread(target=self._run, name="sher-subscription", daemon=True)
        self._thread.start()

    @property
    def dropped(self) -> int:
        """States skipped because the callback fell behind."""
        return self._inbox.dropped

    def _run(self) -> None:
        while (item := self._inbox.get(None)) is not None:
            try:
                self._callback(item[1])
            except Exception:
                log.exception("state callback %r failed", self._callback)

    def close(self) -> None:
        """Stop; waits for a running callback to return (unless called from it)."""
        self._release(self._inbox)
        if threading.current_thread() is not self._thread:
            self._thread.join(timeout=5.0)

    def __enter__(self) -> Subscription:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()


def _to_json(value: Any) -> Any:
    """numpy arrays and scalars, tuples and mappings → JSON-native values."""
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, list | tuple):
        return [_to_json(v) for v in value]
    if isinstance(value, Mapping):
        return {str(k): _to_json(v) for k, v in value.items()}
    return value


def _points_json(
    points: npt.ArrayLike | Sequence[Point], dir: npt.ArrayLike | None, current_dir: Any
) -> list[Any]:
    if isinstance(points, Sequence) and points and isinstance(points[0], Mapping):
        return [_to_json(p) for p in points]  # Wire form; the registry checks it.
    p = np.asarray(points, dtype=float)
    if p.ndim == 1 and p.size == 3:
        p = p[None]
    if p.ndim != 2 or p.shape[1] != 3:
        raise CommandError(f"points must be an (N, 3) array of mm, got shape {p.shape}")
    try:
        d = np.broadcast_to(np.asarray(current_dir if dir is None else dir, float), p.shape)
    except ValueError:
        raise CommandError(
            f"dir must be 3 numbers or an (N, 3) array, for {len(p)} points"
        ) from None
    return [{"p_eye_mm": a, "dir": b} for a, b in zip(p.tolist(), d.tolist(), strict=True)]


class SherClient:
    """A connection to one running server (``python -m server``).

    Opening it connects to the server's Zenoh endpoint and waits for the first state, so
    :attr:`state` is never empty. Use it as a context manager, or call :meth:`close`.

    Example::

        with SherClient("tcp/127.0.0.1:7447") as sher:
            sher.reset()
            sher.goal([0.0, 2.0, -6.0])
            final = sher.wait_reached(tol_mm=0.05, timeout=20.0)

    Args:
        endpoint: The server's Zenoh endpoint (its ``--zenoh-listen``).
        prefix: The server's key prefix (its ``--prefix``).
        timeout: Seconds to wait for the connection, the first state and each command's
            reply before raising :class:`ServerTimeout`.
        zenoh_config: A Zenoh JSON5 config file (TLS, routers...) used instead of the
            default loopback peer; ``endpoint`` is still inserted as its connect endpoint.
        secure: Secure mode's directory (``python -m server.protocol.certs DIR``): mutual TLS with
            its certificate ``cert``; ``tcp/`` endpoints become ``tls/``.
        cert: The certificate to present: ``operator`` (commands and state), an
            ``operator-NAME``, or an ``observer`` one (state only: the server refuses its
            commands, which then time out).

    Raises:
        ServerTimeout: If no server answers at ``endpoint`` within ``timeout``.
        ValueError: If ``endpoint`` or ``prefix`` is not valid.
    """

    def __init__(
        self,
        endpoint: str = DEFAULT_CONNECT,
        *,
        prefix: str = DEFAULT_PREFIX,
        timeout: float = DEFAULT_TIMEOUT_S,
        zenoh_config: str | Path | None = None,
        secure: str | Path | None = None,
        cert: str = "operator",
    ) -> None:
        self.endpoint = endpoint
        self.secure = None if secure is None else str(secure)
        self.cert = cert
        self.keys = Keys(prefix)
        self.timeout = timeout
        self.rejected = 0
        """State payloads that did not decode (another schema version, a bug)."""
        self._lock = threading.Lock()
        self._arrived = threading.Condition(self._lock)
        self._latest: State | None = None
        self._received = 0
        self._applied_tick = -1
        """The tick the last command was answered at (its reply's ``tick``): a state of
        that tick or an earlier one was made before it, whenever it arrives."""
        self._last_rx = 0.0
        self._inboxes: list[_Inbox] = []
        self._subscriptions: list[Subscription] = []
        self._closed = False
        self._subscriber: Any = None
        self._session = self._open(zenoh_config)
        try:
            self._subscriber = self._session.declare_subscriber(self.keys.state, self._on_state)
            with self._arrived:
                if not self._arrived.wait_for(lambda: self._latest is not None, timeout):
                    raise ServerTimeout(
                        endpoint,
                        f"connected to {endpoint}, but no {self.keys.state} arrived within "
                        f"{timeout:g} s: is a server running there with prefix {prefix!r}?",
                    )
        except BaseException:
            self.close()
            raise

    # --- connection ------------------------------------------------------------------------
    def _open(self, config_file: str | Path | None) -> zenoh.Session:
        try:
            zc = session_config(
                self.cert,
                connect=[self.endpoint],
                config_file=config_file,
                secure_dir=self.secure,
            )
            # Fail instead of retrying in the background: no server is an error here.
            ms = max(1, round(self.timeout * 1000))
            zc.insert_json5("connect/timeout_ms", json.dumps({"peer": ms, "client": ms}))
            zc.insert_json5("connect/exit_on_failure", '{"peer": true, "client": true}')
        except zenoh.ZError as e:
            raise ValueError(f"invalid Zenoh endpoint or config {self.endpoint!r}: {e}") from None
        try:
            return zenoh.open(zc)
        except zenoh.ZError as e:
            raise ServerTimeout(
                self.endpoint,
                f"no server at {self.endpoint}: could not connect within {self.timeout:g} s "
                f"(start one with `python -m server`, or pass the endpoint it listens on; "
                f"zenoh: {str(e).split(' at ', 1)[0]})",
            ) from None

    def close(self) -> None:
        """Stop subscriptions and iterators and close the Zenoh session (idempotent)."""
        if self._closed:
            return
        self._closed = True
        subscriber, self._subscriber = self._subscriber, None
        if subscriber is not None:
            try:
                subscriber.undeclare()
            except zenoh.ZError as e:
                log.debug("undeclaring the state subscriber: %s", e)
        for subscription in list(self._subscriptions):
            subscription.close()
        with self._lock:
            inboxes, self._inboxes = self._inboxes, []
        for inbox in inboxes:
            inbox.close()
        try:
            self._session.close()
        except zenoh.ZError as e:
            log.debug("closing the Zenoh session: %s", e)

    def __enter__(self) -> SherClient:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"SherClient({self.endpoint!r}, prefix={self.keys.prefix!r})"

    # --- telemetry ---------------------------------------------------------------------------
    def _on_state(self, sample: zenoh.Sample) -> None:
        try:
            state = decode_state(sample.payload.to_bytes())
        except StateError as e:
            self.rejected += 1
            if self.rejected == 1 or self.rejected % 1000 == 0:
                log.warning("state refused (%d so far): %s", self.rejected, e)
            return
        with self._arrived:
            self._received += 1
            self._latest = state
            self._last_rx = time.monotonic()
            for inbox in self._inboxes:
                inbox.put((self._received, state))
            self._arrived.notify_all()

    @property
    def state(self) -> State:
        """The newest state received."""
        state = self._latest
        assert state is not None  # The constructor waited for the first one.
        return state

    def _attach(self) -> tuple[_Inbox, int, State]:
        inbox = _Inbox()
        with self._lock:
            if self._closed:
                raise SherError("the client is closed")
            self._inboxes.append(inbox)
            latest = self._latest
            assert latest is not None
            return inbox, self._applied_tick, latest

    def _detach(self, inbox: _Inbox) -> None:
        with self._lock:
            if inbox in self._inboxes:
                self._inboxes.remove(inbox)
        inbox.close()

    def states(self, *, timeout: float | None = None) -> StateStream:
        """Every state from now on, in order, as an iterator (and a context manager).

        Args:
            timeout: Seconds without a state before the iterator raises
                :class:`ServerTimeout` (default: the client's ``timeout``).
        """
        inbox, *_ = self._attach()
        return StateStream(
            inbox, self._detach, self.timeout if timeout is None else timeout, self.endpoint
        )

    def subscribe(self, callback: Callable[[State], object]) -> Subscription:
        """Call ``callback(state)`` for every state from now on, on a thread of its own.

        Returns:
            The subscription; close it (or use it as a context manager) to stop.
        """
        inbox, *_ = self._attach()

        def release(box: _Inbox) -> None:
            self._detach(box)
            if subscription in self._subscriptions:
                self._subscriptions.remove(subscription)

        subscription = Subscription(callback, inbox, release)
        self._subscriptions.append(subscription)
        return subscription

    def wait_until(self, predicate: Callable[[State], bool], timeout: float = 10.0) -> State:
        """The first state that reflects the last command and satisfies ``predicate``.

        Every such state is tested, in order (a transient condition is not missed),
        starting with the newest one if it is of a later tick than the last command's reply.

        Raises:
            WaitTimeout: If none does within ``timeout`` s (``.state`` is the newest).
            ServerTimeout: If the state stream stopped.
        """
        return self._wait(predicate, timeout, lambda s: "condition not met")

    def wait_reached(self, tol_mm: float = 0.05, timeout: float = 30.0) -> State:
        """Wait until the last commanded motion is done, with the tip within ``tol_mm``.

        Done means: the tip is within ``tol_mm`` of the requested goal (see
        :func:`tip_error_mm`) and, in trajectory mode, the path's phase is ``done``.

        Returns:
            The first state that shows it.

        Raises:
            MotionHalted: If the safety state turns HALT or ESTOP first.
            WaitTimeout: If it is not reached within ``timeout`` s (the message gives the
                remaining error and what goal shaping changed, e.g. a clamped goal).
            ServerTimeout: If the state stream stopped.
        """

        def reached(s: State) -> bool:
            if s.safety.state in ("HALT", "ESTOP"):
                why = "; ".join(a.message for a in s.safety.alarms + s.safety.latched)
                cause = s.safety.events[-1].cause if s.safety.events else ""
                raise MotionHalted(f"motion stopped: {s.safety.state} ({why or cause})", s)
            if s.mode == "trajectory" and s.trajectory.phase != "done":
                return False
            return tip_error_mm(s) <= tol_mm

        def describe(s: State) -> str:
            mods = ", ".join(s.goal.modifications) or "none"
            phase = f", path {s.trajectory.phase}" if s.mode == "trajectory" else ""
            return (
                f"tip {tip_error_mm(s):.3f} mm from the goal (tolerance {tol_mm:g} mm{phase}; "
                f"goal shaping: {mods})"
            )

        return self._wait(reached, timeout, describe)

    def _wait(
        self, predicate: Callable[[State], bool], timeout: float, describe: Callable[[State], str]
    ) -> State:
        deadline = time.monotonic() + timeout
        inbox, applied_tick, state = self._attach()
        try:
            if state.tick > applied_tick and predicate(state):
                return state
            while (remaining := deadline - time.monotonic()) > 0:
                item = inbox.get(remaining)
                if item is None:
                    break
                _, state = item
                if state.tick > applied_tick and predicate(state):
                    return state
        finally:
            self._detach(inbox)
        if self._closed:
            raise SherError("the client was closed while waiting")
        silent = time.monotonic() - self._last_rx
        if silent > min(STALE_S, timeout):
            raise ServerTimeout(
                self.endpoint, f"the state stream from {self.endpoint} stopped {silent:.1f} s ago"
            )
        latest = self.state
        raise WaitTimeout(f"not within {timeout:g} s: {describe(latest)}", latest)

    # --- commands --------------------------------------------------------------------------
    def call(self, name: str, args: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """Send one registry command; what its reply holds besides ``ok``.

        The typed methods below call this; use it for a command this client version has
        no method for. Arguments left ``None`` are not sent.

        Raises:
            CommandError: If ``name`` or ``args`` do not fit the registry (nothing is sent;
                an E-STOP is sent all the same, and the server drops what does not fit).
            CommandRefused: If the server refuses it (``.reason`` is the server's).
            ServerTimeout: If no reply arrives within the client's ``timeout``.
        """
        wire = {k: _to_json(v) for k, v in (args or {}).items() if v is not None}
        spec = REGISTRY.get(name)
        if spec is not None and spec.fail_safe:
            # Sent whatever its arguments: the server drops those that do not fit and stops.
            try:
                payload = json.dumps(wire, allow_nan=False).encode()
            except (TypeError, ValueError):
                payload = b"{}"
        else:
            parse_command(name, wire)
            payload = json.dumps(wire, allow_nan=False).encode()
        try:
            # Sent again (same request id, run once) if a query ends with no reply at all.
            reply = CommandQuery(self._session, self.keys.cmd(name), payload, self.timeout).reply()
        except zenoh.ZError as e:
            raise ServerTimeout(self.endpoint, f"{name}: the query failed: {e}") from None
        if reply is not None:
            if reply.ok is None:
                err = reply.err
                raise CommandRefused(name, f"server error: {err and err.payload.to_string()}")
            try:
                answer = json.loads(reply.ok.payload.to_bytes())
            except ValueError as e:
                raise SherError(f"{name}: the reply is not JSON: {e}") from None
            if not isinstance(answer, dict) or not isinstance(answer.get("ok"), bool):
                raise SherError(f"{name}: not a command reply: {str(answer)[:200]}")
            tick = answer.get("tick")
            if type(tick) is int:  # A reply of the loop: the states to wait on come after it.
                with self._lock:
                    self._applied_tick = tick
            if not answer["ok"]:
                raise CommandRefused(name, str(answer.get("error") or "no reason given"))
            return {k: v for k, v in answer.items() if k not in ("ok", "tick")}
        why = "the server stopped, or its control loop is stalled"
        if self.secure is not None:
            why += f", or its access control refuses commands from the {self.cert!r} certificate"
        raise ServerTimeout(
            self.endpoint,
            f"{name}: no reply from {self.endpoint} within {self.timeout:g} s ({why})",
        )

    def mode(self, mode: Mode) -> None:
        """Switch the input source: ``hold``, ``gizmo``, ``omni`` or ``trajectory``.

        Entering or leaving omni disengages teleoperation (engaging needs a clutch click).
        """
        self.call("mode", {"mode": mode})

    def estop(self, reason: str | None = None, *, by: str | None = None) -> None:
        """Emergency stop: every motion holds until :meth:`reset`.

        Args:
            reason: Why (shown on the page and recorded in the safety event).
            by: Who pressed it (a script's name).
        """
        self.call("estop", {"reason": reason, "by": by})

    def reset(self) -> None:
        """Leave E-STOP or HALT and hold where the tool is (mode ``hold``)."""
        self.call("reset")

    def ack(self) -> None:
        """Acknowledge latched alarms whose cause has cleared."""
        self.call("ack")

    def goal(self, p_eye_mm: npt.ArrayLike, dir: npt.ArrayLike | None = None) -> None:
        """Move the tip toward a goal (switches to gizmo mode); returns once applied.

        Args:
            p_eye_mm: Tip position, eye frame, mm (within 50 mm of the port).
            dir: Pointing direction, normalized by the server (default: keep the current).
        """
        self.call("goal", {"p_eye_mm": p_eye_mm, "dir": dir})

    def trajectory(
        self,
        path: str | None = None,
        *,
        points: npt.ArrayLike | Sequence[Point] | None = None,
        dir: npt.ArrayLike | None = None,
    ) -> int:
        """Follow a path: a built-in one, a JSON file on the server, or points given here.

        Args:
            path: ``line``, ``arc``, ``circle``, ``spiral``, or a ``.json`` file read by
                the server (a path on the server's host).
            points: Instead of ``path``: an (N, 3) array of tip positions (eye frame, mm),
                or wire-form points ``[{"p_eye_mm": [...], "dir": [...]}, ...]``.
            dir: With an array of points: one direction (3,) for all, or (N, 3); default
                the tip's current direction.

        Returns:
            The number of points the server will follow.
        """
        wire = None if points is None else _points_json(points, dir, self.state.tip.dir)
        return int(self.call("trajectory/start", {"path": path, "points": wire})["points"])

    def stop_trajectory(self) -> None:
        """Stop following the path and hold."""
        self.call("trajectory/stop")

    def scale(self, scale: float) -> None:
        """Set the Omni-to-eye motion scale (0.01 to 1)."""
        self.call("scale", {"scale": scale})

    def max_speed(self, max_speed_mm_s: float) -> None:
        """Set the goal's speed cap, mm/s (0.05 to 50)."""
        self.call("max_speed", {"max_speed_mm_s": max_speed_mm_s})

    def eye_motion(self, motion: str, *, keep_policy: bool = False) -> str | None:
        """Start the patient's scripted eye motion (still, drift, oscillation, saccade,
        scripted) from now. Under the registered RCM policy a moving eye switches it to
        tracked, unless ``keep_policy``; returns the server's note when it did."""
        return self.call("eye/motion", {"motion": motion, "keep_policy": keep_policy or None}).get(
            "note"
        )

    def rcm_policy(self, policy: str) -> None:
        """Switch the RCM policy (registered, adaptive, tracked) live."""
        self.call("rcm/policy", {"policy": policy})

    def task_start(self, fixture: bool | None = None) -> str:
        """Start (or restart) the vessel task's score; the vessel's name."""
        return str(self.call("task/start", {"fixture": fixture})["vessel"])

    def task_stop(self) -> dict:
        """Stop scoring; the final score (``VesselTask.summary``)."""
        reply = dict(self.call("task/stop"))
        reply.pop("ok", None)
        return reply

    def task_fixture(self, on: bool) -> None:
        """Switch the vessel task's guidance fixture."""
        self.call("task/fixture", {"on": on})

    def record_start(self, path: str | None = None) -> str:
        """Start recording poses, state and events to an MCAP file on the server's host.

        Args:
            path: A ``.mcap`` path on the server's host, never overwritten (default:
                ``recordings/sher-<date>-<time>.mcap`` under the server's directory).

        Returns:
            The file's path as the server names it.
        """
        return str(self.call("record/start", {"path": path})["path"])

    def record_stop(self) -> str:
        """Stop recording; the file's path. The server finishes the file just after."""
        return str(self.call("record/stop")["path"])

    def switch_input(self, session: str | None = None) -> str | None:
        """Lock the Omni input onto another bridge's stream (teleop disengages).

        Args:
            session: The bridge session to lock onto (``input.session`` of the state names
                the locked one, the ``foreign_stream`` warning the others; ``"-"`` is the
                session-less stream). None releases the lock: the next stream to appear
                locks.

        Returns:
            The locked session as the server names it (None when released).
        """
        locked = self.call("input/switch", {"session": session}).get("session")
        return None if locked is None else str(locked)

    def engage(self) -> bool:
        """Ask the locked bridge's scripted device (sim, replay) for a clutch click.

        Omni mode only; refused (:class:`CommandRefused`) for a real Omni, whose clutch is
        the hand's. The click engages teleoperation a few ticks later.

        Returns:
            Whether teleoperation was engaged already.
        """
        return bool(self.call("input/engage").get("engaged"))

    @contextmanager
    def record(self, path: str | None = None) -> Iterator[str]:
        """Record for the duration of a ``with`` block; yields the file's path.

        The recording stops when the block ends, also on an exception.
        """
        actual = self.record_start(path)
        try:
            yield actual
        except BaseException:
            try:
                self.record_stop()
            except SherError as e:
                log.warning("stopping the recording %s failed: %s", actual, e)
            raise
        self.record_stop()


__all__ = [
    "COMMAND_METHODS",
    "DEFAULT_TIMEOUT_S",
    "Mode",
    "Point",
    "SherClient",
    "StateStream",
    "Subscription",
    "tip_error_mm",
]
