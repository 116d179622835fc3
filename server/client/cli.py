"""``sherctl`` (``python -m server.client``): a running server from the shell.

Every subcommand is one :class:`~server.client.SherClient` call; the ranges and choices in
its help come from the command registry.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence

from server.client.errors import CommandRefused, MotionHalted, ServerTimeout, WaitTimeout
from server.client.sher_client import DEFAULT_TIMEOUT_S, SherClient, tip_error_mm
from server.protocol import (
    DEFAULT_CONNECT,
    DEFAULT_PREFIX,
    MAX_SPEED_RANGE_MM_S,
    MODES,
    MOTION_SCALE_RANGE,
    PATH_NAMES,
    REGISTRY,
    CommandError,
    State,
    encode_state,
)
from server.protocol.commands import EYE_MOTIONS, RCM_POLICIES

EXIT_OK = 0
EXIT_REFUSED = 1
EXIT_USAGE = 2
EXIT_NO_SERVER = 3

EPILOG = f"""\
exit codes:
  {EXIT_OK}  done
  {EXIT_REFUSED}  the server refused the command (its reason on stderr), or a --wait
     ended without reaching the goal (a HALT, an E-STOP, or the timeout)
  {EXIT_USAGE}  bad usage or arguments (nothing was sent)
  {EXIT_NO_SERVER}  no server answered at the endpoint (or it stopped answering)

examples:
  sherctl state --json | jq .tip.p_eye_mm
  sherctl goal 0 2 -6 --wait
  sherctl trajectory arc --wait && sherctl state
  sherctl --connect tcp/192.168.1.10:7447 estop "phantom moved"
  sherctl input-switch 9c1e4f0a2b7d3e61     # drive from that bridge (see the WARN)
"""


def _vec(v: Sequence[float] | Sequence[float | None]) -> str:
    return "[" + " ".join("   -  " if x is None else f"{x:7.3f}" for x in v) + "]"


def _num(x: float | None, fmt: str = ".2f") -> str:
    return "-" if x is None else format(x, fmt)


def describe(s: State) -> str:
    """A state in a few human-readable lines."""
    g, f, lp, tr = s.goal, s.forces, s.loop, s.trajectory
    alarms = ", ".join(a.name for a in s.safety.alarms + s.safety.latched)
    path = f"{tr.name} {tr.phase} {100 * tr.progress:.0f}%" if tr.name else tr.phase
    return "\n".join(
        [
            f"t {s.t:.3f} s  tick {s.tick}  mode {s.mode}  safety {s.safety.state}"
            + (f" ({alarms})" if alarms else ""),
            f"tip   {_vec(s.tip.p_eye_mm)} mm  dir {_vec(s.tip.dir)}",
            f"goal  {_vec(g.requested_p_eye_mm)} mm  error {tip_error_mm(s):.3f} mm  "
            f"shaping: {', '.join(g.modifications) or 'none'}",
            f"force tip {_num(f.tip_mN)} mN  sclera {_num(f.sclera_mN)} mN  "
            f"rcm error {s.rcm_err_mm:.3f} mm  retina {s.retina_dist_mm:.2f} mm",
            f"loop  {lp.rate_hz:.0f} Hz  tick p99 {lp.tick_ms_p99:.2f} ms  lag {lp.lag_ms:.1f} ms",
            f"path  {path}  speed cap {s.max_speed_mm_s:g} mm/s  scale {s.motion_scale:g}  "
            f"recording {s.recording or '-'}",
        ]
    )


def watch_line(s: State) -> str:
    """A state in one line (``sherctl watch``)."""
    return (
        f"{s.t:9.3f} {s.mode:10s} {s.safety.state:6s} tip {_vec(s.tip.p_eye_mm)} "
        f"err {tip_error_mm(s):6.3f} mm  F {_num(s.forces.tip_mN):>6s}/"
        f"{_num(s.forces.sclera_mN):>6s} mN"
    )


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="sherctl",
        description="Read and command a running SHER server over Zenoh.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--connect",
        default=DEFAULT_CONNECT,
        metavar="ENDPOINT",
        help="the server's Zenoh endpoint (default %(default)s)",
    )
    p.add_argument("--prefix", default=DEFAULT_PREFIX, help="key prefix (default %(default)s)")
    p.add_argument(
        "--secure",
        metavar="DIR",
        help="secure mode: mutual TLS with a certificate of DIR (python -m server.protocol.certs)",
    )
    p.add_argument(
        "--cert",
        default="operator",
        metavar="NAME",
        help="the certificate of --secure DIR to present (default %(default)s)",
    )
    p.add_argument(
        "--timeout",
        type=float,
        default=DEFAULT_TIMEOUT_S,
        metavar="S",
        help="seconds to wait for the server (default %(default)g)",
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def wait_options(q: argparse.ArgumentParser) -> None:
        q.add_argument("--wait", action="store_true", help="wait until the tip is there")
        q.add_argument("--tol", type=float, default=0.05, metavar="MM", help="(default 0.05)")
        q.add_argument(
            "--wait-timeout", type=float, default=120.0, metavar="S", help="(default 120)"
        )

    q = sub.add_parser("state", help="print the newest state")
    q.add_argument("--json", action="store_true", help="one JSON line (the sher/state message)")
    q = sub.add_parser("watch", help="print states as they come (Ctrl-C to stop)")
    q.add_argument("--json", action="store_true", help="every state, one JSON line each")
    q.add_argument("--rate", type=float, default=10.0, metavar="HZ", help="lines/s (text)")
    q.add_argument("--count", type=int, metavar="N", help="stop after N lines")
    q = sub.add_parser("goal", help=REGISTRY["goal"].doc)
    q.add_argument("p_eye_mm", type=float, nargs=3, metavar=("X", "Y", "Z"), help="eye frame, mm")
    q.add_argument("--dir", type=float, nargs=3, metavar=("DX", "DY", "DZ"), help="direction")
    wait_options(q)
    q = sub.add_parser("estop", help=REGISTRY["estop"].doc)
    q.add_argument("reason", nargs="?", default=None, help="why (shown on the page)")
    sub.add_parser("reset", help=REGISTRY["reset"].doc)
    sub.add_parser("ack", help=REGISTRY["ack"].doc)
    q = sub.add_parser("mode", help=REGISTRY["mode"].doc)
    q.add_argument("mode", choices=MODES)
    q = sub.add_parser("trajectory", help=REGISTRY["trajectory/start"].doc + "; or stop it")
    q.add_argument("path", metavar="NAME|FILE|stop", help=f"{', '.join(PATH_NAMES)}, a .json")
    wait_options(q)
    lo, hi = MAX_SPEED_RANGE_MM_S
    q = sub.add_parser("max-speed", help=f"{REGISTRY['max_speed'].doc} ({lo:g} to {hi:g} mm/s)")
    q.add_argument("max_speed_mm_s", type=float, metavar="MM_S")
    lo, hi = MOTION_SCALE_RANGE
    q = sub.add_parser("scale", help=f"{REGISTRY['scale'].doc} ({lo:g} to {hi:g})")
    q.add_argument("scale", type=float)
    q = sub.add_parser("record", help=REGISTRY["record/start"].doc + "; or stop")
    q.add_argument("action", choices=("start", "stop"))
    q.add_argument("path", nargs="?", help="a .mcap path on the server's host")
    q = sub.add_parser("input-switch", help=REGISTRY["input/switch"].doc)
    q.add_argument(
        "session",
        nargs="?",
        help="bridge session id ('-': the session-less stream); none: release the lock",
    )
    sub.add_parser("engage", help=REGISTRY["input/engage"].doc)
    q = sub.add_parser("eye-motion", help=REGISTRY["eye/motion"].doc)
    q.add_argument("motion", choices=EYE_MOTIONS)
    q.add_argument(
        "--keep-policy",
        action="store_true",
        help="keep the registered RCM policy while the eye moves (it presses the sclera)",
    )
    q = sub.add_parser("rcm-policy", help=REGISTRY["rcm/policy"].doc)
    q.add_argument("policy", choices=RCM_POLICIES)
    q = sub.add_parser("task", help="the vessel task: start or stop its score, the fixture")
    q.add_argument("action", choices=("start", "stop", "fixture-on", "fixture-off"))
    return p


def _wait(client: SherClient, args: argparse.Namespace) -> None:
    if args.wait:
        s = client.wait_reached(args.tol, args.wait_timeout)
        print(f"reached: tip error {1e3 * tip_error_mm(s):.1f} µm")


def run(client: SherClient, args: argparse.Namespace) -> None:
    """One subcommand."""
    c = args.command
    if c == "state":
        s = client.state
        print(encode_state(s).decode() if args.json else describe(s), flush=True)
    elif c == "watch":
        lines, last = 0, 0.0
        with client.states() as stream:
            for s in stream:
                now = time.monotonic()
                if not args.json and now - last < 1.0 / args.rate:
                    continue
                print(encode_state(s).decode() if args.json else watch_line(s), flush=True)
                lines, last = lines + 1, now
                if args.count is not None and lines >= args.count:
                    break
    elif c == "goal":
        client.goal(args.p_eye_mm, dir=args.dir)
        _wait(client, args)
    elif c == "estop":
        client.estop(args.reason, by="sherctl")
    elif c == "reset":
        client.reset()
    elif c == "ack":
        client.ack()
    elif c == "mode":
        client.mode(args.mode)
    elif c == "trajectory":
        if args.path == "stop":
            client.stop_trajectory()
            return
        n = client.trajectory(args.path)
        print(f"following {args.path}: {n} points")
        _wait(client, args)
    elif c == "max-speed":
        client.max_speed(args.max_speed_mm_s)
    elif c == "scale":
        client.scale(args.scale)
    elif c == "record":
        if args.action == "start":
            print(client.record_start(args.path))
        else:
            if args.path is not None:
                raise CommandError("record stop takes no path")
            print(client.record_stop())
    elif c == "input-switch":
        locked = client.switch_input(args.session)
        print(f"input locked onto {locked}" if locked else "input lock released")
    elif c == "engage":
        print("already engaged" if client.engage() else "clutch click asked for")
    elif c == "eye-motion":
        if note := client.eye_motion(args.motion, keep_policy=args.keep_policy):
            print(note, file=sys.stderr)
    elif c == "rcm-policy":
        client.rcm_policy(args.policy)
    elif c == "task":
        if args.action == "start":
            print(f"scoring {client.task_start()}")
        elif args.action == "stop":
            print(json.dumps(client.task_stop()))
        else:
            client.task_fixture(args.action == "fixture-on")


def main(argv: list[str] | None = None) -> int:
    """The command line; the exit code (see ``--help``)."""
    args = build_parser().parse_args(argv)
    try:
        with SherClient(
            args.connect,
            prefix=args.prefix,
            timeout=args.timeout,
            secure=args.secure,
            cert=args.cert,
        ) as client:
            run(client, args)
    except ValueError as e:  # CommandError (nothing sent), or an invalid endpoint or prefix.
        print(f"sherctl: {e}", file=sys.stderr)
        return EXIT_USAGE
    except (CommandRefused, WaitTimeout, MotionHalted) as e:
        print(f"sherctl: {e}", file=sys.stderr)
        return EXIT_REFUSED
    except ServerTimeout as e:
        print(f"sherctl: {e}", file=sys.stderr)
        return EXIT_NO_SERVER
    except KeyboardInterrupt:
        return EXIT_OK
    return EXIT_OK


__all__ = ["EXIT_NO_SERVER", "EXIT_OK", "EXIT_REFUSED", "EXIT_USAGE", "build_parser", "main"]
