"""``python -m server``: the control loop in real time, the Zenoh bus and the viser page."""

from __future__ import annotations

import argparse
import signal
import sys
import threading

from server.config import ConfigError, load_config, merge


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
    p.add_argument("--duration", type=float, help="stop after this many seconds")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        config = load_config(args.config, args.set)
        ui: dict = {}
        if args.host:
            ui["host"] = args.host
        if args.port:
            ui["port"] = args.port
        z: dict = {}
        if args.zenoh_listen:
            z["listen"] = args.zenoh_listen
        if args.zenoh_connect:
            z["connect"] = args.zenoh_connect
        if args.zenoh_config:
            z["config_file"] = args.zenoh_config
        if args.prefix:
            z["prefix"] = args.prefix
        config = merge(config, {"ui": ui, "zenoh": z})
    except (ConfigError, OSError) as e:
        print(f"configuration error: {e}", file=sys.stderr)
        return 2

    from server.loop import ControlLoop, RealtimeDriver

    loop = ControlLoop(config)
    driver = RealtimeDriver(loop).start()
    closers = [driver.stop]
    if not args.no_zenoh:
        from server.bus import ZenohBus

        bus = ZenohBus(loop, config.zenoh).start()
        closers.insert(0, bus.close)
        print(
            f"zenoh: listening on {', '.join(config.zenoh.listen)}, prefix {config.zenoh.prefix!r}"
        )
    if not args.no_ui:
        from web_ui.process import start_ui_process

        ui_handle = start_ui_process(loop, config.ui)
        closers.insert(0, ui_handle.close)
        print(f"web UI: http://{config.ui.host}:{ui_handle.port}")
    print("server running; Ctrl-C to stop", flush=True)
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    try:
        done.wait(args.duration)
    except KeyboardInterrupt:
        pass
    for close in closers:
        close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
