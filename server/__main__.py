"""``python -m server``: the control loop in real time, the Zenoh bus and the viser page.

The control loop runs in this process's main thread, alone: the Zenoh bus is drained by
its ticks, and the web page is a separate process that talks to it over Zenoh like any
other client (``python -m web_ui``)."""

from __future__ import annotations

import argparse
import math
import signal
import sys
import threading
from collections.abc import Callable

from server.config import ConfigError, ServerConfig, load_config, merge


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m server", description=__doc__)
    p.add_argument("--config", help="TOML file overriding the defaults")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override one setting, e.g. --set ik.solver='\"quadprog\"'",
    )
    p.add_argument("--host", help="web UI host (default 127.0.0.1)")
    p.add_argument("--port", type=int, help="web UI port (default 8080)")
    p.add_argument("--no-ui", action="store_true", help="headless: no web page")
    p.add_argument("--no-zenoh", action="store_true", help="no Zenoh session")
    p.add_argument(
        "--zenoh-listen",
        action="append",
        metavar="ENDPOINT",
        help="Zenoh listen endpoint (default tcp/127.0.0.1:7447)",
    )
    p.add_argument("--zenoh-connect", action="append", metavar="ENDPOINT")
    p.add_argument("--zenoh-config", metavar="FILE", help="Zenoh JSON5 config file")
    p.add_argument("--prefix", help="Zenoh key prefix (default sher)")
    p.add_argument(
        "--secure",
        metavar="DIR",
        help="secure mode: mutual TLS and access control with the certificates in DIR "
        "(python -m server.protocol.certs DIR creates them); tcp/ endpoints become tls/",
    )
    p.add_argument(
        "--recordings",
        metavar="DIR",
        help="record/start writes here only (default recordings/ in the working directory)",
    )
    p.add_argument(
        "--paths",
        action="append",
        metavar="DIR",
        help="trajectory/start reads .json files from here only, repeatable (default paths/)",
    )
    p.add_argument("--duration", type=_seconds, help="stop after this many seconds")
    return p.parse_args(argv)


def _seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not 0 < value < math.inf:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds > 0")
    return value


_CONFIG_FLAGS: dict[str, tuple[str, str]] = {
    "host": ("ui", "host"),
    "port": ("ui", "port"),
    "zenoh_listen": ("zenoh", "listen"),
    "zenoh_connect": ("zenoh", "connect"),
    "zenoh_config": ("zenoh", "config_file"),
    "prefix": ("zenoh", "prefix"),
    "secure": ("zenoh", "secure_dir"),
    "recordings": ("files", "recordings_dir"),
    "paths": ("files", "path_dirs"),
}
"""Command-line flags that override one configuration field each (flag → section, key)."""


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        config = load_config(args.config, args.set)
        overrides: dict[str, dict] = {"ui": {}, "zenoh": {}, "files": {}}
        for flag, (section, key) in _CONFIG_FLAGS.items():
            if value := getattr(args, flag):
                overrides[section][key] = value
        config = merge(config, overrides)
    except (ConfigError, OSError) as e:
        print(f"configuration error: {e}", file=sys.stderr)
        return 2

    from server.kernels import summary as kernels_summary
    from server.loop import ControlLoop, RealtimeDriver

    loop = ControlLoop(config)
    print(f"compiled core: {kernels_summary()}", flush=True)
    driver = RealtimeDriver(loop)
    closers: list[Callable[[], None]] = []
    if not args.no_zenoh:
        from server.app.bus import BusError, ZenohBus
        from server.protocol.certs import tls_endpoint

        try:
            bus = ZenohBus(loop, config.zenoh).start()
        except BusError as e:
            print(f"error: {e}", file=sys.stderr)
            return 3
        bus.driver = driver
        closers.append(bus.close)
        secure = f", secure mode ({config.zenoh.secure_dir})" if config.zenoh.secure_dir else ""
        listen = [tls_endpoint(e) if secure else e for e in config.zenoh.listen]
        print(f"zenoh: listening on {', '.join(listen)}, prefix {config.zenoh.prefix!r}{secure}")
    if not args.no_ui:
        if args.no_zenoh:
            print("web UI: off (it is a Zenoh client; --no-zenoh)", file=sys.stderr)
        else:
            from web_ui.process import UiProcess

            passed = ([f"--config={args.config}"] if args.config else []) + [
                f"--set={item}" for item in args.set
            ]
            ui_process = UiProcess(
                config.ui,
                connect=ui_endpoint(config),
                prefix=config.zenoh.prefix,
                config_args=tuple(passed),
                secure_dir=config.zenoh.secure_dir,
            ).supervise()
            closers.insert(0, ui_process.close)
            print(f"web UI: starting as a Zenoh client (pid {ui_process.pid})")
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    print("server running; Ctrl-C to stop", flush=True)
    try:
        driver.run(stop, duration_s=args.duration)  # The loop runs in this (main) thread.
    except KeyboardInterrupt:
        pass
    print(f"control loop: {driver.rt.detail}; {driver.ticks} ticks", flush=True)
    for close in closers:
        close()
    return 0


def ui_endpoint(config: ServerConfig) -> str:
    """Where the page's process connects: the server's first listen endpoint, on loopback
    when it listens on every interface."""
    if config.zenoh.ui_connect:
        return config.zenoh.ui_connect
    if not config.zenoh.listen:
        raise ConfigError("zenoh.listen is empty: set zenoh.ui_connect for the web UI")
    endpoint = config.zenoh.listen[0]
    return endpoint.replace("0.0.0.0", "127.0.0.1").replace("[::]", "[::1]")


if __name__ == "__main__":
    sys.exit(main())
