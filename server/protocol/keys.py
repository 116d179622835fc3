"""Zenoh key expressions of the bus (``Keys``) and the bridges' session ids.

The pose and force payloads sent under these keys are in :mod:`server.protocol.omni`; it
re-exports the public names here. Standard library only.
"""

from __future__ import annotations

import re
import secrets
from dataclasses import dataclass

from server.protocol.commands import SESSION_PATTERN

_SESSION_RE = re.compile(SESSION_PATTERN)

DEFAULT_PREFIX = "sher"
"""Default key prefix."""

DEFAULT_CONNECT = "tcp/127.0.0.1:7447"
"""Default Zenoh endpoint the bridge connects to (the server listens there)."""

_KEY_FORBIDDEN = set("*$?#")

SCRIPTED = "scripted"
"""Last chunk of a bridge's scripted-device token (``Keys.scripted_token``)."""


@dataclass(frozen=True)
class Keys:
    """Zenoh key expressions for one key prefix.

    Attributes:
        prefix: Key prefix, default ``"sher"``. Must be a plain key (no
            wildcards) without leading or trailing ``/``.
    """

    prefix: str = DEFAULT_PREFIX

    def __post_init__(self) -> None:
        p = self.prefix
        if not p or p.startswith("/") or p.endswith("/") or "//" in p:
            raise ValueError(f"invalid key prefix {p!r}: use e.g. 'sher' or 'lab/sher'")
        if _KEY_FORBIDDEN & set(p):
            raise ValueError(f"invalid key prefix {p!r}: wildcards and '$?#' are not allowed")

    @property
    def pose(self) -> str:
        """Pose stream, bridge -> server."""
        return f"{self.prefix}/omni/pose"

    @property
    def force(self) -> str:
        """Force feedback, server -> bridge."""
        return f"{self.prefix}/omni/force"

    @property
    def bridge_alive(self) -> str:
        """Liveliness token of a session-less (v1/v2) bridge; a v3 bridge's token is
        ``bridge_token(session)`` under it."""
        return f"{self.prefix}/omni/alive"

    def bridge_token(self, session: str) -> str:
        """Liveliness token of the bridge of ``session`` (``sher/omni/alive/<session>``)."""
        if not is_session(session):
            raise ValueError(f"not a session id: {session!r}")
        return f"{self.prefix}/omni/alive/{session}"

    def scripted_token(self, session: str) -> str:
        """Liveliness token a bridge of ``session`` declares beside its own when its device
        is scripted (sim, replay): it clicks its clutch when the page's operator asks
        (``input/engage``). A real Omni's bridge never declares it (its clutch is the
        hand's), and a forged one only lets a request reach a bridge that ignores it."""
        return f"{self.bridge_token(session)}/{SCRIPTED}"

    def scripted_session(self, key: str) -> str | None:
        """The session of a ``scripted_token`` key, None for any other key."""
        head, _, tail = key.rpartition("/")
        if tail != SCRIPTED:
            return None
        session = self.token_session(head)
        return session or None

    @property
    def bridge_alive_all(self) -> str:
        """Every bridge's token, with or without a session (what the server subscribes)."""
        return f"{self.prefix}/omni/alive/**"

    def token_session(self, key: str) -> str | None:
        """The session of a bridge token's key: ``""`` for the session-less token, None for
        a key that is not a bridge token (or whose last chunk is not a session id)."""
        base = self.bridge_alive
        if key == base:
            return ""
        head, _, tail = key.rpartition("/")
        return tail if head == base and is_session(tail) else None

    @property
    def server_alive(self) -> str:
        """Liveliness token of the server."""
        return f"{self.prefix}/server/alive"

    @property
    def state(self) -> str:
        """Telemetry, server -> everyone, 100 Hz."""
        return f"{self.prefix}/state"

    def cmd(self, name: str) -> str:
        """One command's queryable, e.g. ``sher/cmd/goal``."""
        return f"{self.prefix}/cmd/{name}"

    @property
    def cmd_all(self) -> str:
        """Every command's queryable (what the server declares)."""
        return f"{self.prefix}/cmd/**"

    @property
    def info(self) -> str:
        """The server's configuration as it runs (what the page draws its limits from)."""
        return f"{self.prefix}/info"

    @property
    def bus_stats(self) -> str:
        """The server bus's counters (diagnostics)."""
        return f"{self.prefix}/bus/stats"

    @property
    def mcap_pose_topic(self) -> str:
        """MCAP topic of recorded pose payloads."""
        return f"/{self.pose}"


def is_session(x: object) -> bool:
    """Whether ``x`` is a well-formed session id (``SESSION_PATTERN``)."""
    return isinstance(x, str) and _SESSION_RE.fullmatch(x) is not None


def new_session() -> str:
    """A fresh random session id (16 hex digits, 64 bits from ``secrets``)."""
    return secrets.token_hex(8)
