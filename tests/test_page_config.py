"""The page draws the server's limits and levels (``<prefix>/info``), not its own copy."""

from __future__ import annotations

from pathlib import Path

import msgspec
import pytest

from server.config import (
    SERVED_SECTIONS,
    ConfigError,
    ServerConfig,
    config_payload,
    merge,
    with_served,
)
from server.pytest_plugin import start_server
from web_ui.link import ServerLink

pytestmark = pytest.mark.process


def test_a_served_configuration_round_trips_and_bad_ones_are_refused() -> None:
    theirs = merge(ServerConfig(), {"safety": {"eye_margin_mm": {"warn": 0.25}}})
    mine = merge(ServerConfig(), {"ui": {"port": 9999}})
    got = with_served(mine, config_payload(theirs))
    assert got.safety == theirs.safety and got.ui.port == 9999
    assert all(getattr(got, k) == getattr(theirs, k) for k in SERVED_SECTIONS)
    good = msgspec.json.decode(config_payload(theirs))
    for bad in (
        b"",
        b"[1]",
        b"{",
        msgspec.json.encode({**good, "zenoh": {}}),
        msgspec.json.encode({k: v for k, v in good.items() if k != "safety"}),
        msgspec.json.encode({**good, "safety": {"tip_force_mN": "high"}}),
        msgspec.json.encode({**good, "loop": {"rate_hz": None}}),
    ):
        with pytest.raises(ConfigError):
            with_served(mine, bad)


def test_the_page_takes_the_servers_limits(tmp_path: Path) -> None:
    """A server run with its own bands and rate; a page link started with the defaults
    gets the server's (a real server and a real Zenoh session)."""
    args = ["--set", "safety.tip_force_mN.warn=4.0", "--set", "loop.rate_hz=250"]
    server = start_server(tmp_path, args=args)
    link = None
    try:
        link = ServerLink(ServerConfig(), server.endpoint, wait_s=20.0)
        assert link.config.safety.tip_force_mN.warn == 4.0
        assert link.config.loop.rate_hz == 250
        assert link.config.ui == ServerConfig().ui  # The page's own section stays its own.
    finally:
        if link is not None:
            link.close()
        server.stop()
