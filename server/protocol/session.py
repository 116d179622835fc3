"""One Zenoh session configuration for every process: server, bridge, client and page.

Each is a peer on explicit endpoints (no multicast scouting: the lab network is not
scanned), with a short link lease (a killed peer is noticed within it) and no shared
memory (a local sender's pool is never mapped: every process reads outside data as
copies). In secure mode (``secure_dir``) every endpoint is mutual TLS with the process's
own certificate (``server.protocol.certs``). What differs by role is added by its caller:
the server's access-control list, batch and queue sizes; the bridge's reconnect period; the
client's connect timeout.

A Zenoh config file replaces all of this (``--zenoh-config``); it excludes secure mode,
whose TLS and ACL settings it would silently replace.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import zenoh

from server.protocol.certs import SecureError, apply_tls

LEASE_MS = 1000
"""Link lease: a peer silent this long is gone (its liveliness tokens with it)."""


def session_config(
    cert: str,
    *,
    connect: Sequence[str] = (),
    listen: Sequence[str] = (),
    config_file: str | Path | None = None,
    secure_dir: str | Path | None = None,
    lease_ms: int = LEASE_MS,
) -> zenoh.Config:
    """The session config of a process presenting certificate ``cert`` in secure mode
    (``"server"``, ``"bridge"``, ``"operator"``, an observer's name).

    With ``config_file`` the file, its connect endpoints replaced by ``connect`` if given.

    Raises:
        SecureError: If the secure directory lacks a file, or meets a config file.
    """
    if config_file is not None:
        if secure_dir is not None:
            raise SecureError("--secure and --zenoh-config exclude each other")
        zc = zenoh.Config.from_file(str(config_file))
        if connect:
            zc.insert_json5("connect/endpoints", json.dumps(list(connect)))
        return zc
    zc = zenoh.Config()
    zc.insert_json5("mode", '"peer"')
    zc.insert_json5("listen/endpoints", json.dumps(list(listen)))
    zc.insert_json5("connect/endpoints", json.dumps(list(connect)))
    zc.insert_json5("scouting/multicast/enabled", "false")
    zc.insert_json5("transport/link/tx/lease", str(int(lease_ms)))
    zc.insert_json5("transport/shared_memory/enabled", "false")
    if secure_dir is not None:
        apply_tls(zc, secure_dir, cert, listen=tuple(listen), connect=tuple(connect))
    return zc
