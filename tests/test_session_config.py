"""One Zenoh session config for the server, bridge, client and page (server.protocol.session)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from server.protocol.certs import SecureError
from server.protocol.session import LEASE_MS, session_config


def get(zc, key: str):
    return json.loads(zc.get_json(key))


def test_a_loopback_peer_without_scouting_or_shared_memory() -> None:
    zc = session_config("bridge", connect=["tcp/127.0.0.1:7447"])
    assert get(zc, "mode") == "peer"
    assert get(zc, "connect/endpoints") == ["tcp/127.0.0.1:7447"]
    assert get(zc, "listen/endpoints") == []
    assert get(zc, "scouting/multicast/enabled") is False
    assert get(zc, "transport/shared_memory/enabled") is False
    assert get(zc, "transport/link/tx/lease") == LEASE_MS
    assert get(session_config("server", lease_ms=250), "transport/link/tx/lease") == 250


def test_a_config_file_is_used_as_it_is_but_for_connect(tmp_path: Path) -> None:
    path = tmp_path / "z.json5"
    path.write_text('{mode: "client", connect: {endpoints: ["tcp/10.0.0.1:7447"]}}')
    assert get(session_config("server", config_file=path), "connect/endpoints") == [
        "tcp/10.0.0.1:7447"
    ]
    zc = session_config("operator", connect=["tcp/127.0.0.1:1"], config_file=path)
    assert get(zc, "mode") == "client" and get(zc, "connect/endpoints") == ["tcp/127.0.0.1:1"]


def test_secure_mode_and_a_config_file_exclude_each_other(tmp_path: Path) -> None:
    path = tmp_path / "z.json5"
    path.write_text("{}")
    with pytest.raises(SecureError, match="exclude each other"):
        session_config("bridge", config_file=path, secure_dir=tmp_path)
    with pytest.raises(SecureError):  # No certificates there.
        session_config("bridge", connect=["tcp/127.0.0.1:1"], secure_dir=tmp_path)
