"""The client's per-reader state queues: :class:`StateStream` and :class:`Subscription`.

Each reader (an iterator from :meth:`SherClient.states`, a callback from
:meth:`SherClient.subscribe`, a wait) gets an :class:`Inbox` of its own, fed by the client's
state subscriber, so a slow reader never delays the others.
"""

from __future__ import annotations

import logging
import threading
from collections import deque
from collections.abc import Callable

from server.client.errors import ServerTimeout
from server.protocol import State

log = logging.getLogger("server.client")

INBOX_STATES = 1000
"""States a slow reader (a subscriber, an iterator) may fall behind by, 10 s at 100 Hz;
beyond that the oldest are dropped and counted."""


class Inbox:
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
        self, inbox: Inbox, release: Callable[[Inbox], None], timeout: float, endpoint: str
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
        inbox: Inbox,
        release: Callable[[Inbox], None],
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


__all__ = ["INBOX_STATES", "Inbox", "StateStream", "Subscription"]
