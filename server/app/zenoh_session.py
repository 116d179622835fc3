"""The server's Zenoh session config: a loopback peer by default, mutual TLS and the ACL in
secure mode, and the transport settings a 1 kHz loop needs (small batches, no waiting for a
free one)."""

from __future__ import annotations

import json

import zenoh

from server.config import ZenohConfig
from server.protocol.certs import server_acl
from server.protocol.session import session_config

BATCH_BYTES = 8192
"""Zenoh's batch size on the server's links (``zenoh_config``)."""
TX_QUEUE_BATCHES = 4
"""Batches queued per link for the force (real time) and state (data high) priorities."""


def zenoh_config(config: ZenohConfig) -> zenoh.Config:
    """The server's session config: the file if given, else a loopback peer; in secure mode
    (``secure_dir``) mutual TLS on every endpoint and the access-control list of
    ``server.protocol.certs.server_acl``.

    Raises:
        SecureError: If the secure directory lacks a file, or secure mode meets a config
            file (which would replace its TLS and ACL settings).
    """
    if config.config_file:  # The file as it is (its own endpoints).
        return session_config(
            "server", config_file=config.config_file, secure_dir=config.secure_dir or None
        )
    zc = session_config(
        "server",
        connect=config.connect,
        listen=config.listen,
        secure_dir=config.secure_dir or None,
        lease_ms=config.lease_ms,
    )
    if config.secure_dir:
        acl = server_acl(config.secure_dir, config.prefix)
        zc.insert_json5("access_control", json.dumps(acl))
    # No shared memory with local peers (session_config): Zenoh would map a sender's 16 MB
    # pool for any message over 3 KB (a flood of large payloads added its pages to the
    # server's RSS), and the server reads outside data only as copies.
    # Batches of 8 KB (a state is ~3 kB; larger messages go in fragments): a received sample
    # holds its whole batch's buffer until the tick drains it, so a stall that fills the pose
    # ring of 1024 holds 8 MB, not 64 MB of Zenoh's default 64 KB batches (measured: 10.8
    # against 51 MB of RSS with 1024 held poses, which stays after the drain). Each link
    # takes the smaller of its two ends' batch sizes.
    zc.insert_json5("transport/link/tx/batch_size", str(BATCH_BYTES))
    # A put never waits for a free batch: with Zenoh's default (wait up to 1 ms for one, per
    # message and link) the tick's publish blocked 2-14 ms whenever Zenoh's own tx thread
    # (normal priority) was kept off the CPU on a loaded machine, the slowest ticks of a soak
    # minute; 4 batches a priority (default 2) before a sample is dropped.
    drop = "transport/link/tx/queue/congestion_control/drop"
    zc.insert_json5(f"{drop}/wait_before_drop", "0")
    zc.insert_json5(f"{drop}/max_wait_before_drop_fragments", "0")  # Default 50 ms.
    for priority in ("real_time", "data_high"):
        zc.insert_json5(f"transport/link/tx/queue/size/{priority}", str(TX_QUEUE_BATCHES))
    return zc


__all__ = ["BATCH_BYTES", "TX_QUEUE_BATCHES", "zenoh_config"]
