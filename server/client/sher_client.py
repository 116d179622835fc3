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

The commands are in :mod:`server.client.command_methods` (a base class of
:class:`SherClient`), the per-reader state queues in :mod:`server.client.state_streams`.
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import zenoh

from server.client.command_methods import COMMAND_METHODS, CommandMethods, Mode, Point
from server.client.errors import (
    MotionHalted,
    ServerTimeout,
    SherError,
    WaitTimeout,
)
from server.client.state_streams import Inbox, StateStream, Subscription
from server.protocol import (
    DEFAULT_CONNECT,
    DEFAULT_PREFIX,
    Keys,
    State,
    StateError,
    decode_state,
)
from server.protocol.session import session_config

log = logging.getLogger("server.client")

DEFAULT_TIMEOUT_S = 10.0
"""Connecting, the first state, and each command's reply (the server itself answers a
command within 0.5 s, or 5 s for one that reads or writes a file)."""
STALE_S = 1.0
"""A state stream silent this long (100 Hz normally) means the server stopped."""


def tip_error_mm(state: State) -> float:
    """Distance from the tip to the requested goal (what the input asked for), mm."""
    return math.dist(state.tip.p_eye_mm, state.goal.requested_p_eye_mm)


class SherClient(CommandMethods):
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
        self._inboxes: list[Inbox] = []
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

    def _attach(self) -> tuple[Inbox, int, State]:
        inbox = Inbox()
        with self._lock:
            if self._closed:
                raise SherError("the client is closed")
            self._inboxes.append(inbox)
            latest = self._latest
            assert latest is not None
            return inbox, self._applied_tick, latest

    def _detach(self, inbox: Inbox) -> None:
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

        def release(box: Inbox) -> None:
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
