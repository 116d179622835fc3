"""Two network namespaces joined by a veth pair, for multi-host tests on one machine.

Each namespace has one end of the pair and an address that exists only inside it
(``10.231.N.1`` and ``10.231.N.2``); processes run in one with ``ip netns exec``. Needs root
and iproute2; ``unavailable()`` says why not. Every name carries a tag unique to this
process, and ``down()`` deletes both namespaces (which deletes the pair).
"""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def unavailable() -> str | None:
    """Why namespaces cannot be used here (None: they can)."""
    if os.geteuid() != 0:
        return "network namespaces need root (ip netns add)"
    if shutil.which("ip") is None:
        return "iproute2's `ip` is not installed"
    probe = f"sec-probe-{os.getpid()}"
    try:
        subprocess.run(["ip", "netns", "add", probe], check=True, capture_output=True)
    except subprocess.CalledProcessError as e:
        return f"`ip netns add` failed: {e.stderr.decode(errors='replace').strip()}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return None


class NetnsPair:
    """Namespaces ``a`` (address ``addr_a``) and ``b`` (``addr_b``) on one veth pair."""

    def __init__(self, tag: str) -> None:
        n = os.getpid() % 200 + 20
        self.a, self.b = f"sec-{tag}-a", f"sec-{tag}-b"
        self.veth_a, self.veth_b = f"sv{n}{tag}a"[:15], f"sv{n}{tag}b"[:15]
        self.addr_a, self.addr_b = f"10.231.{n}.1", f"10.231.{n}.2"
        self._up = False

    def _ip(self, *args: str) -> None:
        subprocess.run(["ip", *args], check=True, capture_output=True)

    def up(self) -> NetnsPair:
        for ns in (self.a, self.b):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)  # a stale one
        self._up = True
        try:
            self._ip("netns", "add", self.a)
            self._ip("netns", "add", self.b)
            self._ip("link", "add", self.veth_a, "type", "veth", "peer", "name", self.veth_b)
            self._ip("link", "set", self.veth_a, "netns", self.a)
            self._ip("link", "set", self.veth_b, "netns", self.b)
            for ns, dev, addr in (
                (self.a, self.veth_a, self.addr_a),
                (self.b, self.veth_b, self.addr_b),
            ):
                self._ip("-n", ns, "addr", "add", f"{addr}/24", "dev", dev)
                self._ip("-n", ns, "link", "set", dev, "up")
                self._ip("-n", ns, "link", "set", "lo", "up")
        except BaseException:
            self.down()
            raise
        return self

    def popen(self, ns: str, argv: list[str], log: Path, **kw: object) -> subprocess.Popen:
        """``argv`` in namespace ``ns`` (``ip netns exec`` execs it: the pid is its own)."""
        env = {**os.environ, "PYTHONUNBUFFERED": "1", "PYTHONPATH": str(REPO)}
        out = log.open("wb")
        return subprocess.Popen(
            ["ip", "netns", "exec", ns, *argv],
            cwd=REPO,
            stdout=out,
            stderr=subprocess.STDOUT,
            env=env,
            **kw,  # type: ignore[arg-type]
        )

    def run(self, ns: str, argv: list[str], timeout_s: float) -> subprocess.CompletedProcess:
        env = {**os.environ, "PYTHONUNBUFFERED": "1", "PYTHONPATH": str(REPO)}
        return subprocess.run(
            ["ip", "netns", "exec", ns, *argv],
            cwd=REPO,
            capture_output=True,
            text=True,
            env=env,
            timeout=timeout_s,
        )

    def down(self) -> None:
        if not self._up:
            return
        for ns in (self.a, self.b):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)
        self._up = False

    def __enter__(self) -> NetnsPair:
        return self.up()

    def __exit__(self, *_: object) -> None:
        self.down()


def stop(proc: subprocess.Popen, timeout_s: float = 5.0) -> None:
    """SIGTERM, then SIGKILL, one process started here."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=timeout_s)
