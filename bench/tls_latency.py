"""Pose -> tick latency over mutual TLS (secure mode) against plain TCP, in one run.

The server runs in one network namespace, the sim bridge (engaged in omni mode) in another,
joined by a veth pair (``tests/netns.py``; without root or ``ip netns`` both run on
loopback, and the output says so). For each transport, alternately (``--rounds``), the
server's own pose -> tick histogram (``SHER_BUS_TIMING=1``: the bridge's ``t_ns`` of the
newest pose a tick consumed, to that tick; one kernel, one ``CLOCK_MONOTONIC``) is read
from ``sher/bus/stats`` before and after ``--seconds`` of teleoperation.

The last line is one JSON object: ``{"tcp": {...}, "tls": {...}, "tls_over_tcp_p99": r}``.
Run: ``python bench/tls_latency.py [--seconds 20] [--rounds 2]``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from server.loop.stats import Histogram  # noqa: E402
from tests.netns import NetnsPair, stop, unavailable  # noqa: E402
from tests.test_server_zenoh import free_port  # noqa: E402

PY = sys.executable


def measure(endpoint: str, secure: str | None, seconds: float) -> dict[str, Any]:
    """Inside the bridge's namespace: omni mode, engaged, the histogram over ``seconds``."""
    from server.client import SherClient

    with SherClient(endpoint, secure=secure, timeout=60.0) as c, _session(endpoint, secure) as z:
        c.mode("omni")
        print(json.dumps({"ready": True}), flush=True)  # Now the bridge starts.
        try:
            c.wait_until(lambda s: s.engaged, 60.0)
            engaged = True
        except Exception:
            engaged = False  # Measured anyway: the stream flows either way.
        time.sleep(1.0)
        s0 = _stats(z)
        time.sleep(seconds)
        s1 = _stats(z)
        last = c.state
    before, after = s0["pose_to_tick_ms_hist"], s1["pose_to_tick_ms_hist"]
    counts = {k: v - before.get(k, 0) for k, v in after.items() if v - before.get(k, 0) > 0}
    p50, p99 = Histogram.percentiles(counts, (50, 99), s1["hist_bin_ms"])
    return {
        "pose_to_tick_ms_p50": round(p50, 3),
        "pose_to_tick_ms_p99": round(p99, 3),
        "samples": sum(counts.values()),
        "poses_accepted": s1["poses_accepted"] - s0["poses_accepted"],
        "engaged": engaged and last.engaged,
        "loop_rate_hz": last.loop.rate_hz,
    }


def _session(endpoint: str, secure: str | None) -> Any:
    import zenoh

    from server.protocol.certs import apply_tls

    zc = zenoh.Config()
    zc.insert_json5("mode", '"peer"')
    zc.insert_json5("scouting/multicast/enabled", "false")
    zc.insert_json5("connect/endpoints", json.dumps([endpoint]))
    if secure is not None:
        apply_tls(zc, secure, "operator", connect=[endpoint])
    return zenoh.open(zc)


def _stats(z: Any) -> dict[str, Any]:
    for _ in range(10):
        for reply in z.get("sher/bus/stats", timeout=5.0):
            if reply.ok is not None:
                return json.loads(reply.ok.payload.to_bytes())
        time.sleep(0.5)
    raise RuntimeError("no reply on sher/bus/stats")


def one(transport: str, seconds: float, net: NetnsPair | None, work: Path) -> dict[str, Any]:
    host = net.addr_a if net is not None else "127.0.0.1"
    endpoint = f"{transport}/{host}:{free_port()}"
    certs = work / "certs"
    secure = ["--secure", str(certs)] if transport == "tls" else []
    env = {**os.environ, "SHER_BUS_TIMING": "1", "PYTHONUNBUFFERED": "1", "PYTHONPATH": str(ROOT)}
    server_argv = [PY, "-m", "server", "--no-ui", "--zenoh-listen", endpoint, *secure]
    bridge_argv = [PY, "-m", "haptics_bridge", "--connect", endpoint, *secure]
    bridge_argv += ["--device", "sim", "--motion", "circle", "--wait-server", "30"]
    bridge_argv += ["--buttons", "clutch:1-2,clutch:8-9", "--duration", str(seconds + 90)]
    measure_argv = [PY, str(Path(__file__).resolve()), "--measure", endpoint]
    measure_argv += ["--seconds", str(seconds), *(["--certs", str(certs)] if secure else [])]
    tag = f"{transport}-{time.monotonic_ns()}"

    def start(where: str | None, argv: list[str], name: str) -> subprocess.Popen:
        log = (work / f"{tag}-{name}.log").open("wb")
        prefix = ["ip", "netns", "exec", where] if where is not None else []
        return subprocess.Popen(
            [*prefix, *argv], cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT
        )

    a = net.a if net is not None else None
    b = net.b if net is not None else None
    procs = [start(a, server_argv, "server")]
    try:
        prefix = ["ip", "netns", "exec", b] if b is not None else []
        meter = subprocess.Popen(
            [*prefix, *measure_argv], cwd=ROOT, env=env, stdout=subprocess.PIPE, text=True
        )
        procs.append(meter)
        assert meter.stdout is not None
        first = meter.stdout.readline()  # {"ready": true}: omni mode is on.
        if not first.startswith("{"):
            raise RuntimeError(f"{transport}: the measurement did not start ({first!r})")
        procs.append(start(b, bridge_argv, "bridge"))
        out, _ = meter.communicate(timeout=seconds + 180)
        if meter.returncode != 0:
            raise RuntimeError(f"{transport}: measurement failed (rc {meter.returncode})")
        return json.loads(out.strip().splitlines()[-1])
    finally:
        for p in reversed(procs):
            stop(p)


def main() -> int:
    p = argparse.ArgumentParser(description="Pose -> tick latency over TLS against TCP.")
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--rounds", type=int, default=2, help="TCP, TLS, TCP, TLS...")
    p.add_argument("--measure", metavar="ENDPOINT", help=argparse.SUPPRESS)
    p.add_argument("--certs", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.measure:
        print(json.dumps(measure(args.measure, args.certs, args.seconds)), flush=True)
        return 0
    from server.protocol.certs import create

    why_not = unavailable()
    net = NetnsPair("b").up() if why_not is None else None
    work = Path(tempfile.mkdtemp(prefix="sher-tls-bench-"))
    try:
        create(work / "certs", hosts=(net.addr_a if net is not None else "127.0.0.1",))
        runs: dict[str, list[dict[str, Any]]] = {"tcp": [], "tls": []}
        for _ in range(args.rounds):
            for transport in ("tcp", "tls"):
                r = one(transport, args.seconds, net, work)
                print(f"{transport}: {r}", flush=True)
                runs[transport].append(r)
    finally:
        if net is not None:
            net.down()
    out: dict[str, Any] = {
        "link": "veth between two namespaces" if net else f"loopback ({why_not})"
    }
    for transport, rs in runs.items():
        out[transport] = {
            "pose_to_tick_ms_p99": max(r["pose_to_tick_ms_p99"] for r in rs),
            "pose_to_tick_ms_p99_runs": [r["pose_to_tick_ms_p99"] for r in rs],
            "pose_to_tick_ms_p50_runs": [r["pose_to_tick_ms_p50"] for r in rs],
            "samples": sum(r["samples"] for r in rs),
            "engaged": all(r["engaged"] for r in rs),
            "loop_rate_hz": [r["loop_rate_hz"] for r in rs],
        }
    out["tls_over_tcp_p99"] = round(
        out["tls"]["pose_to_tick_ms_p99"] / max(out["tcp"]["pose_to_tick_ms_p99"], 1e-9), 3
    )
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
