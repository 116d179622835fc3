"""A pytest plugin for experiment tests: a headless server and a connected ``SherClient``.

Installed with the package (entry point ``pytest11``), or enabled with
``pytest -p server.pytest_plugin``. It provides two fixtures:

* ``sher_server`` (session): a ``python -m server --no-ui`` on a free loopback port, started
  once, with its working directory (where default recordings go) and log in a temporary
  directory; stopped at the end of the session. A :class:`SherServer`.
* ``sher`` (each test): a :class:`~server.client.SherClient` connected to it, after a
  ``reset()`` (safety cleared, holding where the tool is, mode ``hold``).

Options: ``--sher-connect ENDPOINT`` (and ``--sher-prefix``) runs the tests against a server
that is already running, e.g. on the lab machine; the ini value ``sher_server_args`` adds
arguments to the started server (``sher_server_args = --set loop.rate_hz=500``).

:func:`start_server` is the same launcher for scripts.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import pytest

from server.client import ServerTimeout, SherClient
from server.protocol import DEFAULT_PREFIX

START_TIMEOUT_S = 60.0
"""How long a started server may take to publish its first state (a loaded machine)."""
EXIT_PORT_TAKEN = 3
"""``python -m server``'s exit code when its Zenoh session cannot open (e.g. the port)."""
_REPO = Path(__file__).resolve().parents[1]


class ServerStartError(RuntimeError):
    """The server process exited or never published a state (the message has its log)."""


@dataclass
class SherServer:
    """A server for tests: where it listens and, when this process started it, the process.

    Attributes:
        endpoint: Its Zenoh endpoint, for :class:`~server.client.SherClient` or ``sherctl``.
        prefix: Its key prefix.
        process: The server process (None for a server given by ``--sher-connect``).
        workdir: Its working directory (None for a given server).
        log_path: Its stdout and stderr (None for a given server).
    """

    endpoint: str
    prefix: str = DEFAULT_PREFIX
    process: subprocess.Popen[bytes] | None = None
    workdir: Path | None = None
    log_path: Path | None = None

    def client(self, *, timeout: float = 10.0) -> SherClient:
        """A new client connected to this server (close it, or use ``with``)."""
        return SherClient(self.endpoint, prefix=self.prefix, timeout=timeout)

    def log_tail(self, lines: int = 20) -> str:
        """The end of the server's output (empty for a given server)."""
        if self.log_path is None or not self.log_path.exists():
            return ""
        return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-lines:])

    def stop(self, timeout: float = 10.0) -> None:
        """SIGTERM (a clean stop), then SIGKILL after ``timeout`` s; no-op if not started."""
        proc = self.process
        if proc is None or proc.poll() is not None:
            return
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=timeout)


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on now (tests, benchmarks)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_server(
    workdir: Path,
    *,
    args: Sequence[str] = (),
    prefix: str = DEFAULT_PREFIX,
    timeout: float = START_TIMEOUT_S,
    attempts: int = 3,
) -> SherServer:
    """Start ``python -m server --no-ui`` on a free loopback port; return once it publishes.

    Args:
        workdir: Its working directory (default recordings land under it) and log's place.
        args: More server arguments, e.g. ``["--set", "loop.rate_hz=500"]``.
        prefix: Its key prefix.
        timeout: Seconds until its first state.
        attempts: Tries with a new port when the chosen one was taken meanwhile.

    Raises:
        ServerStartError: If it exits or publishes nothing within ``timeout``.
    """
    workdir.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    # The server must import this same package, installed or not.
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(_REPO), env.get("PYTHONPATH")) if p)
    for attempt in range(1, attempts + 1):
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        log_path = workdir / f"server-{attempt}.log"
        command = [sys.executable, "-m", "server", "--no-ui", "--zenoh-listen", endpoint]
        command += ["--prefix", prefix, *args]
        with log_path.open("wb") as log:
            process = subprocess.Popen(
                command, cwd=workdir, stdout=log, stderr=subprocess.STDOUT, env=env
            )
        server = SherServer(endpoint, prefix, process, workdir, log_path)
        deadline = time.monotonic() + timeout
        while process.poll() is None and time.monotonic() < deadline:
            try:
                server.client(timeout=2.0).close()
                return server
            except ServerTimeout:
                time.sleep(0.2)
        server.stop()
        if process.returncode == EXIT_PORT_TAKEN and attempt < attempts:
            continue
        raise ServerStartError(
            f"`{' '.join(command)}` (rc={process.returncode}) published no state "
            f"within {timeout:g} s:\n{server.log_tail()}"
        )
    raise AssertionError("unreachable")


def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("sher", "SHER server for experiment tests (server.pytest_plugin)")
    group.addoption(
        "--sher-connect",
        metavar="ENDPOINT",
        help="use the server running at ENDPOINT instead of starting one",
    )
    group.addoption("--sher-prefix", default=DEFAULT_PREFIX, help="its key prefix")
    parser.addini("sher_server_args", "arguments for the started server", type="args")


@pytest.fixture(scope="session")
def sher_server(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[SherServer]:
    """A running server for the whole session (started here unless ``--sher-connect``)."""
    endpoint = request.config.getoption("--sher-connect")
    prefix = str(request.config.getoption("--sher-prefix"))
    if endpoint:
        yield SherServer(endpoint, prefix)
        return
    args = request.config.getini("sher_server_args")
    server = start_server(tmp_path_factory.mktemp("sher-server"), args=args, prefix=prefix)
    try:
        yield server
    finally:
        server.stop()


@pytest.fixture
def sher(sher_server: SherServer) -> Iterator[SherClient]:
    """A client of ``sher_server``, after a ``reset()``; closed after the test."""
    with sher_server.client() as client:
        client.reset()
        yield client


__all__ = ["ServerStartError", "SherServer", "sher", "sher_server", "start_server"]
