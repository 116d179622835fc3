"""Pose latency on loopback: a sim bridge process -> the server process -> sher/state.

Starts ``python -m server --no-ui`` (with ``SHER_BUS_TIMING=1``, so its Zenoh bus time-stamps
the pose stream) and ``python -m haptics_bridge --device sim --motion circle``, puts the
server in omni mode, lets the bridge run for ``--duration`` seconds, then prints a short
table and, as its last line, one JSON object::

    {"pose_to_tick_ms_p50": ..., "pose_to_tick_ms_p99": ..., "pose_to_state_ms_p99": ...,
     "samples": ..., "lost": ...}

All times are on this host's ``CLOCK_MONOTONIC``, which both processes share, so one-way
latencies are meaningful:

* pose -> arrival: the bridge's ``t_ns`` (when it read the device) to the tick that drains
  it from the server's Zenoh ring buffer (the pose stream has no Python callback);
* pose -> tick: ``t_ns`` to the control tick that took the sample (``samples`` counts them;
  the loop takes only the newest sample per tick, so at a loop rate below 1 kHz some are
  never taken);
* pose -> state: ``t_ns`` to the arrival here of the first ``sher/state`` that reflects it
  (the bus names the newest consumed pose in each state), which includes waiting for the next
  snapshot (every 5 ticks) and the next 100 Hz state message;
* lost: poses the bridge sent that the server never received.

Usage: ``python bench/latency.py [--duration 5]``
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

REPO = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def pct(values: list[float], q: float) -> float | None:
    return round(float(np.percentile(values, q)), 3) if values else None


class Client:
    def __init__(self, endpoint: str) -> None:
        c = zenoh.Config()
        c.insert_json5("mode", '"peer"')
        c.insert_json5("connect/endpoints", json.dumps([endpoint]))
        c.insert_json5("listen/endpoints", "[]")
        c.insert_json5("scouting/multicast/enabled", "false")
        self.session = zenoh.open(c)
        self.lock = threading.Lock()
        self.states: list[tuple[int, dict[str, Any]]] = []
        self.alive = threading.Event()
        self._entities = [
            self.session.declare_subscriber("sher/state", self._on_state),
            self.session.liveliness().declare_subscriber(
                "sher/server/alive", self._on_alive, history=True
            ),
        ]

    def _on_state(self, sample: zenoh.Sample) -> None:
        t = time.monotonic_ns()
        state = json.loads(sample.payload.to_bytes())
        with self.lock:
            self.states.append((t, state))

    def _on_alive(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            self.alive.set()

    def get(self, key: str, args: Any = None) -> dict[str, Any]:
        payload = b"" if args is None else json.dumps(args).encode()
        for reply in self.session.get(key, payload=payload, timeout=3.0):
            if reply.ok is not None:
                return json.loads(reply.ok.payload.to_bytes())
        raise RuntimeError(f"no reply from {key}")

    def close(self) -> None:
        for e in self._entities:
            e.undeclare()
        self.session.close()


def stop(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--duration", type=float, default=5.0, help="bridge run time, s")
    args = ap.parse_args()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    logs = Path(tempfile.mkdtemp(prefix="sher-latency-"))
    env = {**os.environ, "SHER_BUS_TIMING": "1", "PYTHONUNBUFFERED": "1"}
    procs: list[subprocess.Popen[bytes]] = []
    client: Client | None = None
    try:
        with (logs / "server.log").open("wb") as log:
            server = subprocess.Popen(
                [sys.executable, "-m", "server", "--no-ui", "--zenoh-listen", endpoint],
                cwd=REPO,
                env=env,
                stdout=log,
                stderr=subprocess.STDOUT,
            )
        procs.append(server)
        client = Client(endpoint)
        deadline = time.monotonic() + 60
        while not client.alive.wait(0.2):
            if server.poll() is not None or time.monotonic() > deadline:
                print((logs / "server.log").read_text()[-2000:], file=sys.stderr)
                raise RuntimeError("the server did not come up")
        reply = client.get("sher/cmd/mode", {"mode": "omni"})
        if not reply.get("ok"):
            raise RuntimeError(f"mode omni refused: {reply}")
        bridge_out = logs / "bridge.out"
        with bridge_out.open("wb") as out, (logs / "bridge.err").open("wb") as err:
            bridge = subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "haptics_bridge",
                    "--device",
                    "sim",
                    "--motion",
                    "circle",
                    "--connect",
                    endpoint,
                    "--wait-server",
                    "10",
                    "--duration",
                    str(args.duration),
                ],
                cwd=REPO,
                env=env,
                stdout=out,
                stderr=err,
            )
        procs.append(bridge)
        bridge.wait(timeout=args.duration + 30)
        time.sleep(0.3)
        stats = client.get("sher/bus/stats")
        with client.lock:
            states = list(client.states)
    finally:
        if client is not None:
            client.close()
        for p in reversed(procs):
            stop(p)

    lines = bridge_out.read_text().splitlines()
    sent = next(json.loads(x[6:]) for x in reversed(lines) if x.startswith("stats "))
    timing = stats.get("timing") or {}
    first_seen: dict[int, float] = {}
    engaged = [s for _, s in states if s["engaged"]]
    for t_ns, s in states:
        bus = s.get("bus")
        if s["engaged"] and bus is not None and bus["pose_seq"] not in first_seen:
            first_seen[bus["pose_seq"]] = (t_ns - bus["pose_t_ns"]) * 1e-6
    to_state = list(first_seen.values())
    tick = timing.get("pose_to_tick_ms", {})
    arrival = timing.get("pose_to_arrival_ms", {})
    last = engaged[-1] if engaged else states[-1][1]
    lost = int(sent["poses_sent"]) - int(stats["poses_received"])

    print(f"bridge: {sent['poses_sent']} poses sent, {sent['skipped_ticks']} ticks skipped")
    print(
        f"server: {stats['poses_received']} received, {stats['poses_accepted']} accepted, "
        f"loop {last['loop']['rate_hz']} Hz, tick p99 {last['loop']['tick_ms_p99']} ms, "
        f"{len(engaged)} engaged states"
    )
    print(f"{'latency (ms)':<16}{'n':>8}{'p50':>10}{'p99':>10}{'max':>10}")
    for name, row in (("pose->arrival", arrival), ("pose->tick", tick)):
        print(
            f"{name:<16}{row.get('n', 0):>8}{row.get('p50', float('nan')):>10.3f}"
            f"{row.get('p99', float('nan')):>10.3f}{row.get('max', float('nan')):>10.3f}"
        )
    if to_state:
        print(
            f"{'pose->state':<16}{len(to_state):>8}{pct(to_state, 50):>10.3f}"
            f"{pct(to_state, 99):>10.3f}{max(to_state):>10.3f}"
        )
    print(
        json.dumps(
            {
                "pose_to_tick_ms_p50": tick.get("p50"),
                "pose_to_tick_ms_p99": tick.get("p99"),
                "pose_to_state_ms_p99": pct(to_state, 99),
                "samples": tick.get("n", 0),
                "lost": lost,
            }
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
