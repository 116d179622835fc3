"""Command line: ``python -m haptics_bridge --device sim|replay|openhaptics ...``.

Exit codes: 0 after a clean stop (signal, ``--duration``, end of a replay),
2 on bad arguments, 3 when the device (library, hardware, recording) is
unavailable or fails, 4 when the Zenoh session cannot be opened.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading

import zenoh

from server.protocol import DEFAULT_CONNECT, DEFAULT_PREFIX, MCAP_POSE_TOPIC
from server.protocol.certs import SecureError

from .bridge import Bridge, BridgeConfig
from .devices.base import DeviceError, HapticDevice
from .devices.sim import DEFAULT_BUTTON_SCHEDULE, MOTIONS, SimOmniConfig, parse_button_schedule

DEFAULT_BUTTONS = ",".join(f"{b.button}:{b.t_down_s}-{b.t_up_s}" for b in DEFAULT_BUTTON_SCHEDULE)
EXIT_DEVICE = 3
EXIT_ZENOH = 4


def build_parser() -> argparse.ArgumentParser:
    """The bridge's argument parser."""
    p = argparse.ArgumentParser(
        prog="python -m haptics_bridge",
        description="Publish a haptic device's pose over Zenoh and render force feedback.",
    )
    p.add_argument("--device", choices=("sim", "replay", "openhaptics"), default="sim")
    net = p.add_argument_group("network")
    net.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help=f"Zenoh endpoint to connect to, repeatable (default {DEFAULT_CONNECT})",
    )
    net.add_argument(
        "--zenoh-config",
        metavar="FILE",
        help="Zenoh JSON5 config file used instead of the loopback defaults (multi-host)",
    )
    net.add_argument("--prefix", default=DEFAULT_PREFIX, help="key prefix (default %(default)s)")
    net.add_argument(
        "--secure",
        metavar="DIR",
        help="secure mode: mutual TLS with DIR's bridge certificate (tcp/ becomes tls/)",
    )
    run = p.add_argument_group("run")
    run.add_argument("--rate-hz", type=float, default=1000.0)
    run.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    run.add_argument("--stats-period", type=float, default=1.0, metavar="S")
    run.add_argument(
        "--wait-server",
        type=float,
        default=0.0,
        metavar="S",
        help="wait up to S seconds for the server's liveliness token before starting",
    )
    run.add_argument("--max-force", type=float, default=3.3, metavar="N")
    run.add_argument(
        "--rt-priority",
        type=int,
        default=0,
        metavar="P",
        help="SCHED_FIFO priority of the device loop where allowed (default 0: normal)",
    )
    run.add_argument(
        "--cpu-latency-us",
        type=int,
        default=0,
        metavar="US",
        help="with --rt-priority, hold this CPU wake-up latency bound (/dev/cpu_dma_latency; "
        "default 0: idle CPUs poll; -1: none)",
    )
    run.add_argument(
        "--auto-clutch",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="click the clutch whenever the server waits for one from this bridge (default: "
        "on for --device sim with the default --buttons, off for replay and for a --buttons "
        "schedule of your own; refused for a real device). Without it a sim or replay bridge "
        "still clicks when the page's operator presses Engage",
    )
    run.add_argument("--log-level", default="INFO")
    sim = p.add_argument_group("sim device")
    sim.add_argument("--motion", choices=MOTIONS, default="hold")
    sim.add_argument("--tremor", action="store_true", help="inject 8-12 Hz tremor")
    sim.add_argument(
        "--tremor-rms-mm",
        type=float,
        default=SimOmniConfig.tremor_rms_m * 1e3,
        help="tremor RMS at the device (default %(default).2f mm = 100 µm at the tip)",
    )
    sim.add_argument("--seed", type=int, default=0)
    sim.add_argument(
        "--buttons",
        default=DEFAULT_BUTTONS,
        metavar="SCHEDULE",
        help="button presses NAME:DOWN-UP[,...] in seconds (default %(default)s; '' for none)",
    )
    rep = p.add_argument_group("replay device")
    rep.add_argument("--file", metavar="REC", help=".mcap or JSON-lines recording")
    rep.add_argument("--topic", default=MCAP_POSE_TOPIC, help="MCAP topic (default %(default)s)")
    hd = p.add_argument_group("openhaptics device")
    hd.add_argument("--hd-device", metavar="NAME", help="device name (default: default device)")
    hd.add_argument("--hd-library", metavar="PATH", help="path to libHD.so")
    return p


def open_device(args: argparse.Namespace) -> HapticDevice:
    """Construct the selected backend.

    Raises:
        DeviceError: If the device cannot be opened.
        ValueError: If a sim option is invalid.
    """
    if args.device == "sim":
        from .devices.sim import SimOmni

        return SimOmni(
            SimOmniConfig(
                motion=args.motion,
                tremor=args.tremor,
                tremor_rms_m=args.tremor_rms_mm * 1e-3,
                seed=args.seed,
                buttons=parse_button_schedule(args.buttons),
            )
        )
    if args.device == "replay":
        from .devices.replay import ReplayDevice

        return ReplayDevice(args.file, topic=args.topic)
    from .devices.openhaptics import OpenHapticsDevice

    return OpenHapticsDevice(
        device_name=args.hd_device, library=args.hd_library, max_force_N=args.max_force
    )


def main(argv: list[str] | None = None) -> int:
    """Run the bridge; returns the process exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.device == "replay" and not args.file:
        parser.error("--device replay needs --file REC")
    if args.device == "openhaptics" and args.auto_clutch:
        parser.error("--auto-clutch is for scripted devices: a real Omni's clutch is the hand's")
    # A scripted button schedule of the user's own is kept as written (an experiment's clicks).
    default_sim = args.device == "sim" and args.buttons == DEFAULT_BUTTONS
    auto_clutch = default_sim if args.auto_clutch is None else args.auto_clutch
    logging.basicConfig(
        level=args.log_level.upper(), format="%(asctime)s %(name)s %(levelname)s %(message)s"
    )
    connect = tuple(args.connect or ())
    try:
        config = BridgeConfig(
            connect=connect or (() if args.zenoh_config else (DEFAULT_CONNECT,)),
            zenoh_config_file=args.zenoh_config,
            prefix=args.prefix,
            rate_hz=args.rate_hz,
            duration_s=args.duration,
            stats_period_s=args.stats_period,
            max_force_N=args.max_force,
            wait_server_s=args.wait_server,
            rt_priority=args.rt_priority,
            cpu_latency_us=args.cpu_latency_us,
            secure_dir=args.secure,
            auto_clutch=auto_clutch,
            scripted=args.device in ("sim", "replay"),
        )
        device = open_device(args)
    except ValueError as e:
        parser.error(str(e))
    except DeviceError as e:
        print(f"haptics_bridge: {args.device} device unavailable: {e}", file=sys.stderr)
        return EXIT_DEVICE

    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.set())
    try:
        Bridge(device, config).run(stop)
    except DeviceError as e:
        print(f"haptics_bridge: device failed: {e}", file=sys.stderr)
        return EXIT_DEVICE
    except (zenoh.ZError, SecureError) as e:
        print(f"haptics_bridge: Zenoh session failed: {e}", file=sys.stderr)
        return EXIT_ZENOH
    finally:
        device.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
