"""Who may command the robot: one operator at a time, every other browser observes.

Every control on the page goes through ``Session.submit``, which forwards to the loop's
``CommandApi`` only for the operator. The one exception is E-STOP: stopping is always safe,
so any connected browser may press it (and Reset stays with the operator).

Control is taken only when free (an observer's stray click must not move control mid-motion),
released explicitly, and released automatically when the operator's browser disconnects. The
first browser to connect to a free session becomes the operator.

When the page is served off loopback it has a per-run access token (``web_ui/token.py``): a
browser that did not present it is *view-only*: it sees the scene and the readouts, but it
can neither take control nor send any command, E-STOP included (a stranger on the network
stopping the robot is still a stranger commanding it).
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any, Protocol

from server.app.command_service import Reply, Ticket, error, ok


class Commands(Protocol):
    """Where commands go: the page's Zenoh link (or, in tests, the in-process API)."""

    def call(self, name: str, args: dict[str, Any] | None = None) -> Ticket: ...


ANYONE_MAY = frozenset({"estop"})
"""Commands every trusted browser may send, operator or not."""
VIEW_ONLY = (
    "view only: this browser did not open the page with its access token (the URL the "
    "page's process printed)"
)


class Session:
    """The operator slot and the gate in front of the command API."""

    def __init__(self, commands: Commands, *, token_required: bool = False):
        self._commands = commands
        self._lock = threading.Lock()
        self._operator: int | None = None
        self._on_change: list[Callable[[int | None], None]] = []
        self.token_required = token_required
        self._trusted: set[int] = set()

    def trusted(self, client_id: int | None) -> bool:
        """Whether this browser may command at all (it presented the token, or none is
        required)."""
        return client_id is not None and (not self.token_required or client_id in self._trusted)

    @property
    def operator(self) -> int | None:
        return self._operator

    def is_operator(self, client_id: int | None) -> bool:
        return client_id is not None and client_id == self._operator

    def on_change(self, callback: Callable[[int | None], None]) -> None:
        """Call ``callback(operator_id)`` whenever control changes hands."""
        self._on_change.append(callback)

    def _swap(self, expect: int | None, new: int | None) -> bool:
        """Set the operator to ``new`` if it is ``expect``; tell listeners outside the lock."""
        with self._lock:
            if self._operator != expect:
                return False
            self._operator = new
        for callback in self._on_change:
            callback(new)
        return True

    def take(self, client_id: int) -> Reply:
        if not self.trusted(client_id):
            return error(VIEW_ONLY)
        if self._operator == client_id or self._swap(None, client_id):
            return ok()
        return error(f"control is held by viewer {self._operator}")

    def release(self, client_id: int) -> Reply:
        if self._swap(client_id, None):
            return ok()
        return error("you do not hold control")

    def join(self, client_id: int, *, token_ok: bool = True) -> None:
        """A browser connected (with the page's token, or not): a trusted one becomes the
        operator if nobody is."""
        if token_ok:
            self._trusted.add(client_id)
        if self.trusted(client_id):
            self._swap(None, client_id)

    def leave(self, client_id: int) -> None:
        """A browser disconnected: its control, if any, is released."""
        self._trusted.discard(client_id)
        self._swap(client_id, None)

    def submit(
        self, client_id: int | None, name: str, args: dict[str, Any] | None = None
    ) -> Ticket:
        """Forward ``CommandApi.call(name, args)`` if this browser may send it."""
        if client_id is None:
            return Ticket(error("no browser sent this"))
        if not self.trusted(client_id):
            return Ticket(error(VIEW_ONLY))
        operator = self.is_operator(client_id)
        if name not in ANYONE_MAY and not operator:
            return Ticket(error("you are observing: take control to command the robot"))
        args = dict(args or {})
        if name == "estop":
            role = "operator" if operator else "observer"
            args.setdefault("reason", "E-STOP on the page")
            args.setdefault("by", f"{role}, viewer {client_id}")
        return self._commands.call(name, args)
