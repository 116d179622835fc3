"""``python -m web_ui``: serve the teleoperation page for a server reached over Zenoh.

``python -m server`` starts this for you; run it yourself to serve the page from another
host (``--connect tcp/SERVER:7447``). It waits for the server's state, serves the page,
and keeps serving through server restarts.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import sys
import threading

from server.config import ConfigError, load_config, merge
from server.protocol import DEFAULT_CONNECT, DEFAULT_PREFIX


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m web_ui", description=__doc__)
    p.add_argument("--connect", default=DEFAULT_CONNECT, help="the server's Zenoh endpoint")
    p.add_argument("--prefix", default=DEFAULT_PREFIX, help="Zenoh key prefix")
    p.add_argument("--host", help="page host (default 127.0.0.1)")
    p.add_argument("--port", type=int, help="page port (default 8080)")
    p.add_argument("--config", help="the server's TOML file (same eye and limits)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--wait", type=float, default=60.0, help="seconds to wait for the server")
    p.add_argument(
        "--secure",
        metavar="DIR",
        help="secure mode: connect over mutual TLS with DIR's operator certificate",
    )
    p.add_argument(
        "--exit-with-stdin",
        action="store_true",
        help="exit when stdin ends (python -m server passes a pipe, so the page goes with "
        "the server, even after a kill -9)",
    )
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if args.exit_with_stdin:
        threading.Thread(target=_wait_for_eof, name="parent-watch", daemon=True).start()
    logging.basicConfig(level=logging.WARNING)
    try:
        config = load_config(args.config, args.set)
        ui: dict = {}
        if args.host:
            ui["host"] = args.host
        if args.port:
            ui["port"] = args.port
        config = merge(config, {"ui": ui})
        if args.secure:
            config = merge(config, {"zenoh": {"secure_dir": args.secure}})
    except (ConfigError, OSError) as e:
        print(f"configuration error: {e}", file=sys.stderr)
        return 2
    if config.ui.nice > 0:
        os.nice(config.ui.nice)

    from server.protocol.certs import SecureError
    from web_ui.app import start_ui
    from web_ui.link import ServerLink
    from web_ui.token import needs_token, new_token, page_url

    try:
        link = ServerLink(config, args.connect, args.prefix, wait_s=args.wait)
    except (SecureError, ConfigError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if link.wait_first(args.wait) is None:
        print(f"error: no state from {args.connect} in {args.wait:.0f} s", file=sys.stderr)
        link.close()
        return 3
    token = new_token() if needs_token(config.ui.host) else None
    handle = start_ui(link, config.ui, token=token)
    url = page_url(config.ui.host, handle.port, token)
    if token is None:
        print(f"web UI: {url}", flush=True)
    else:  # Jupyter style: the token is in the URL; without it a browser is view-only.
        print(f"web UI (not on loopback: open it with its access token): {url}", flush=True)
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    try:
        while not done.wait(1.0):
            pass
    except KeyboardInterrupt:
        pass
    print(f"web UI stats {json.dumps(handle.stats())}", flush=True)
    handle.close()
    link.close()
    return 0


def _wait_for_eof() -> None:
    """Block on stdin (no GIL held) until its end, when the server that started this
    process is gone; then stop as on SIGTERM (before the page is up, SIGTERM just ends it)."""
    try:  # The raw descriptor: a daemon thread in a buffered read aborts the exit.
        while os.read(sys.stdin.fileno(), 4096):
            pass
    except (OSError, ValueError):
        pass
    print("web UI: the server that started this page has gone; stopping", flush=True)
    os.kill(os.getpid(), signal.SIGTERM)


if __name__ == "__main__":
    sys.exit(main())
