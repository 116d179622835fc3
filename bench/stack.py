"""Shared pieces of the robustness benchmarks: start the server and the bridge, read the state
stream and the bridge's status lines with arrival times (``time.monotonic``, one clock for
every process and network namespace on the host)."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import threading
import time
import urllib.request
from collections.abc import Callable
from pathlib import Path
from typing import Any

import zenoh

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from server.protocol import State, decode_state  # noqa: E402
from server.protocol.query import CommandQuery  # noqa: E402

PY = sys.executable


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def session(connect: str | None = None, listen: str = "tcp/127.0.0.1:0") -> zenoh.Session:
    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    if connect:
        c.insert_json5("connect/endpoints", json.dumps([connect]))
    c.insert_json5("listen/endpoints", json.dumps([listen]))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("transport/link/tx/lease", "1000")
    return zenoh.open(c)


def query(z: zenoh.Session, key: str, payload: Any = None, timeout: float = 15.0) -> Any:
    """A command's (or ``bus/stats``') answer, sent as the clients send it: again, with the
    same request id, if a query ends with no reply (``server/protocol/query.py``)."""
    data = payload if isinstance(payload, bytes) else json.dumps(payload or {}).encode()
    reply = CommandQuery(z, key, data, timeout).reply()
    if reply is not None and reply.ok is not None:
        return json.loads(reply.ok.payload.to_bytes())
    raise RuntimeError(f"no reply on {key}")


def rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


class States:
    """Every ``sher/state`` message with its arrival time (a Zenoh callback thread)."""

    def __init__(self, z: zenoh.Session, prefix: str = "sher") -> None:
        self.lock = threading.Lock()
        self.items: list[tuple[float, State]] = []
        self._sub = z.declare_subscriber(f"{prefix}/state", self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        try:
            st = decode_state(sample.payload.to_bytes())
        except Exception:
            return
        with self.lock:
            self.items.append((time.monotonic(), st))

    def since(self, t: float) -> list[tuple[float, State]]:
        with self.lock:
            return [(a, s) for a, s in self.items if a >= t]

    def newest(self) -> State | None:
        with self.lock:
            return self.items[-1][1] if self.items else None

    def wait(self, pred: Callable[[State], bool], timeout: float, after: float = 0.0) -> float:
        """Arrival time of the first state after ``after`` that satisfies ``pred``."""
        deadline = time.monotonic() + timeout
        seen = 0
        while time.monotonic() < deadline:
            with self.lock:
                items = self.items[seen:]
                seen = len(self.items)
            for a, s in items:
                if a >= after and pred(s):
                    return a
            time.sleep(0.002)
        raise TimeoutError("state condition not met")

    def trim(self, keep: int = 20000) -> None:
        with self.lock:
            del self.items[:-keep]


class Proc:
    """A child process whose stdout lines are kept with their arrival times."""

    def __init__(self, argv: list[str], log: Path, env: dict[str, str] | None = None) -> None:
        self.argv = argv
        self._log = open(log, "a")
        self.proc = subprocess.Popen(
            argv,
            cwd=ROOT,
            env={**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})},
            stdout=subprocess.PIPE,
            stderr=self._log,
            text=True,
        )
        self.lock = threading.Lock()
        self.lines: list[tuple[float, str]] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            with self.lock:
                self.lines.append((time.monotonic(), line.rstrip("\n")))
                if len(self.lines) > 50000:
                    del self.lines[:10000]

    @property
    def pid(self) -> int:
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc.poll() is None

    def status(self, after: float = 0.0) -> list[tuple[float, dict[str, Any]]]:
        """The bridge's ``status {json}`` lines after ``after``."""
        with self.lock:
            lines = [(t, x) for t, x in self.lines if t >= after and x.startswith("status ")]
        return [(t, json.loads(x[7:])) for t, x in lines]

    def wait_status(
        self, pred: Callable[[dict[str, Any]], bool], timeout: float, after: float = 0.0
    ):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for t, s in self.status(after):
                if pred(s):
                    return t, s
            time.sleep(0.002)
        raise TimeoutError("bridge status condition not met")

    def stop(self) -> None:
        if self.alive():
            try:
                os.kill(self.pid, 18)  # SIGCONT, in case it was stopped
            except ProcessLookupError:
                pass
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._log.close()


def server_argv(endpoint: str, *extra: str, ui_port: int | None = None) -> list[str]:
    argv = [PY, "-m", "server", "--zenoh-listen", endpoint]
    argv += ["--no-ui"] if ui_port is None else ["--port", str(ui_port)]
    return argv + list(extra)


def bridge_cmd(endpoint: str, *extra: str, motion: str = "circle") -> list[str]:
    argv = [PY, "-m", "haptics_bridge", "--device", "sim", "--motion", motion]
    return [*argv, "--connect", endpoint, *extra]


def wait_http(url: str, timeout_s: float) -> None:
    """Until ``url`` answers (the page's process starts after the server's first state)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            with urllib.request.urlopen(url, timeout=1.0):
                return
        except OSError:
            time.sleep(0.2)
    raise RuntimeError(f"the page did not come up at {url}")


def wait_server(states: States, proc: Proc, timeout: float = 90.0) -> None:
    deadline = time.monotonic() + timeout
    while states.newest() is None:
        if time.monotonic() > deadline or not proc.alive():
            raise RuntimeError("server did not start")
        time.sleep(0.05)
