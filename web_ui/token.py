"""The page's per-run access token, as Jupyter has one: needed when the page is served off
loopback.

``python -m web_ui`` (which ``python -m server`` starts) draws a random token when its host is
not a loopback address and prints the page's URL with it. The URL names the page's websocket
with the token in its path (``?websocket=ws://HOST:PORT/sher-token/TOKEN``): viser's page
opens its websocket at the URL its ``websocket`` parameter gives, and the token travels in the
handshake's request path. A browser that opened the page without it (or with a wrong one) is
view-only (``web_ui/session.py``). viser 1.1 does not show a client's request to callbacks,
and the page's own URL (its query string) never reaches the server; the handshake's path is
kept only in viser's connection table, which ``presented`` reads.
"""

from __future__ import annotations

import hmac
import ipaddress
import secrets
import socket

import viser

TOKEN_PATH = "/sher-token/"


def needs_token(host: str) -> bool:
    """Whether a page served on ``host`` needs the token (anything but loopback does)."""
    if host == "localhost":
        return False
    try:
        return not ipaddress.ip_address(host).is_loopback
    except ValueError:
        return True  # A host name: it may resolve to anything.


def new_token() -> str:
    """A fresh token: 32 URL-safe characters (192 random bits)."""
    return secrets.token_urlsafe(24)


def page_url(host: str, port: int, token: str | None) -> str:
    """The URL to open: with the token when there is one (wildcard hosts name this host)."""
    shown = socket.gethostname() if host in ("", "0.0.0.0", "::") else host
    if ":" in shown:
        shown = f"[{shown}]"
    base = f"http://{shown}:{port}"
    if token is None:
        return base
    return f"{base}/?websocket=ws://{shown}:{port}{TOKEN_PATH}{token}"


def presented(server: viser.ViserServer, client_id: int, token: str) -> bool:
    """Whether the browser ``client_id`` opened its websocket with ``token``."""
    # viser keeps each client's websocket connection (with its handshake request) in its
    # private table only; there is no public accessor in 1.1.
    table = getattr(getattr(server, "_websock_server", None), "_live_connections", {})
    connection = table.get(client_id)
    request = getattr(connection, "request", None)
    path = str(getattr(request, "path", "") or "").partition("?")[0]
    return hmac.compare_digest(path.encode(), (TOKEN_PATH + token).encode())


__all__ = ["TOKEN_PATH", "needs_token", "new_token", "page_url", "presented"]
