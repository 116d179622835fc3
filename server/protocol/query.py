"""A command over a Zenoh query, sent again when the query ends with no reply at all.

Zenoh 1.10 can end a query at once, with no reply and long before its timeout, while it
re-establishes routes (a link that outlived its 1 s lease on a loaded machine, a peer that
came or went; eclipse-zenoh/zenoh#2767 and #2516). Seen here in December 2026 on a loaded
machine: 1-5 of 150-200 commands over 4 minutes beside a streaming bridge ended so, two in
a row one second apart, and two soak runs stopped early on a ``sher/bus/stats`` or
``trajectory/start`` query that got nothing. A page's E-STOP must not be lost that way.

So a command carries a request id (:data:`REQUEST_ID_BYTES` random bytes, hex) in the query's
attachment, and a query that ends with no reply is sent again with the same id until the
caller's timeout; the server runs each id once and answers a repeat with the first answer
(``server/app/bus.py``), so a command whose answer was lost on the way back is not run twice.
A query that times out is not re-sent: the server got it and is late, or is gone.
"""

from __future__ import annotations

import os
import time

import zenoh

REQUEST_ID_BYTES = 12
"""Random bytes of a request id (sent as 24 hex characters)."""
MAX_REQUEST_ID_CHARS = 64
"""The server ignores a longer attachment (the command runs, without repeat protection)."""
RESEND_PAUSES_S = (0.005, 0.01, 0.02, 0.05, 0.1, 0.2)
"""Pauses before the 2nd, 3rd, … send; the last repeats until the deadline."""


def new_request_id() -> bytes:
    """A fresh request id: 24 hex characters."""
    return os.urandom(REQUEST_ID_BYTES).hex().encode()


class CommandQuery:
    """One command's query, sent again with the same request id each time it ends with no
    reply, until ``timeout_s`` after the first send.

    Args:
        session: The client's session.
        key: The command's key (``<prefix>/cmd/<name>``).
        payload: The JSON arguments.
        timeout_s: The whole wait.
    """

    def __init__(self, session: zenoh.Session, key: str, payload: bytes, timeout_s: float):
        self.request_id = new_request_id()
        self.sends = 0
        """Queries sent so far (1 + repeats)."""
        self._session, self._key, self._payload = session, key, payload
        self._deadline = time.monotonic() + timeout_s
        self._replies = self._send()

    def _send(self) -> zenoh.Handler[zenoh.Reply]:
        self.sends += 1
        remaining = max(self._deadline - time.monotonic(), 0.001)
        return self._session.get(
            self._key, payload=self._payload, attachment=self.request_id, timeout=remaining
        )

    def _resend(self) -> bool:
        """After a query that ended with no reply: wait the next pause and send again;
        False when the deadline comes first."""
        pause = RESEND_PAUSES_S[min(self.sends - 1, len(RESEND_PAUSES_S) - 1)]
        if time.monotonic() + pause >= self._deadline:
            return False
        time.sleep(pause)
        self._replies = self._send()
        return True

    def reply(self) -> zenoh.Reply | None:
        """The first reply (blocking until it comes); None if none came in time."""
        while True:
            for reply in self._replies:  # Ends when the query does.
                return reply
            if not self._resend():
                return None

    def poll(self) -> zenoh.Reply | None:
        """The first reply if one has come, else None (without blocking; see
        :attr:`expired`)."""
        try:
            return self._replies.try_recv()
        except zenoh.ZError:  # This query ended with no reply: send it again.
            if not self._resend():
                self._deadline = 0.0
            return None

    @property
    def expired(self) -> bool:
        """No reply can come any more: the deadline passed."""
        return time.monotonic() > self._deadline


__all__ = ["MAX_REQUEST_ID_CHARS", "REQUEST_ID_BYTES", "CommandQuery", "new_request_id"]
