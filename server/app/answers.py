"""Commands run once per request id: the answers kept for a client that sends a query again
(``server/protocol/query.py``: after a query that ended with no reply, the same id)."""

from __future__ import annotations

import threading
from collections import OrderedDict
from typing import Any

import zenoh

from server.protocol.query import MAX_REQUEST_ID_CHARS

ANSWERS_KEPT = 256
"""Answers kept by request id, the newest."""


def request_id(query: zenoh.Query) -> bytes | None:
    """The query's request id (its attachment, ``server/protocol/query.py``), if it has a
    usable one; anything else runs as a command without one."""
    attachment = query.attachment
    if attachment is None or not 0 < len(attachment) <= MAX_REQUEST_ID_CHARS:
        return None  # Sized first: a hostile 1 MB attachment is not copied in the tick.
    return attachment.to_bytes()


class Answers:
    """The newest ``ANSWERS_KEPT`` answers by request id, and the ids of commands in flight
    with the queries that wait for them (thread-safe: the tick and the bus's workers)."""

    def __init__(self, kept: int = ANSWERS_KEPT):
        self.kept = kept
        self._answers: OrderedDict[bytes, dict[str, Any]] = OrderedDict()
        self._running: dict[bytes, list[zenoh.Query]] = {}
        self._lock = threading.Lock()

    def repeat(self, query: zenoh.Query, rid: bytes) -> tuple[bool, dict[str, Any] | None]:
        """``(True, answer)``: the id ran already, answer ``query`` with it; ``(True, None)``:
        it runs now, and ``query`` is answered when it ends; ``(False, None)``: a new id."""
        with self._lock:
            answer = self._answers.get(rid)
            if answer is None and (waiting := self._running.get(rid)) is not None:
                waiting.append(query)
                return True, None
        return answer is not None, answer

    def running(self, rid: bytes) -> None:
        """The id's command runs off the tick: repeats arriving meanwhile wait for it."""
        with self._lock:
            self._running[rid] = []

    def keep(self, rid: bytes, reply: dict[str, Any]) -> list[zenoh.Query]:
        """Keep the id's answer; the queries that waited for it (to answer now)."""
        with self._lock:
            self._answers[rid] = reply
            while len(self._answers) > self.kept:
                self._answers.popitem(last=False)
            return self._running.pop(rid, [])


def reply_bytes(query: zenoh.Query, payload: bytes) -> None:
    """Answer ``query`` with ``payload`` as it is (a ready-made reply, e.g. ``sher/info``)."""
    try:
        query.reply(query.key_expr, payload)
    except zenoh.ZError:  # The asker went away; nothing to answer.
        pass


__all__ = ["ANSWERS_KEPT", "Answers", "reply_bytes", "request_id"]
