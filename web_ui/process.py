"""The web UI as a process of its own: what ``python -m server`` starts beside its loop.

The page is a Zenoh client of the server (``web_ui/link.py``), so the server only starts it
(``python -m web_ui``), restarts it if it dies (:meth:`UiProcess.supervise`), and stops it;
nothing else passes between the two processes; the page's process exits when the server's
ends, kill -9 included (it watches the end of a pipe on its stdin). Its URL, which it prints, is
``http://<ui.host>:<ui.port>`` (viser moves on to the next port when that one is taken; the
page's log line says where it went).
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request

from server.config import UiConfig

START_TIMEOUT_S = 60.0
"""The child imports viser and MuJoCo and builds the page: seconds on a busy machine."""

RESTART_DELAY_S = 1.0
"""The pause before the first restart of a page's process that died; it doubles for each
process that dies again within ``STABLE_S`` of its start, up to ``RESTART_DELAY_MAX_S``."""
RESTART_DELAY_MAX_S = 30.0
STABLE_S = 60.0
"""A process that ran this long before it died was healthy: the next pause is the first."""
MAX_QUICK_RESTARTS = 5
"""After this many processes in a row died within ``STABLE_S``, the page is not restarted
(a page that cannot start would otherwise be started for ever); the loop runs on."""


class UiProcessError(RuntimeError):
    """The UI process did not start."""


class UiProcess:
    """``python -m web_ui`` for one server.

    Args:
        config: Host, port, rate and niceness of the page.
        connect: The server's Zenoh endpoint.
        prefix: Key prefix.
        config_args: ``--config``/``--set`` arguments the server was given, so that the page
            draws the same eye and limits.
        secure_dir: Secure mode's directory: the page's process connects with the operator
            certificate (mutual TLS).
    """

    def __init__(
        self,
        config: UiConfig,
        *,
        connect: str,
        prefix: str = "sher",
        config_args: tuple[str, ...] = (),
        stdout: int | None = None,
        secure_dir: str | None = None,
    ):
        self.config = config
        argv = [
            sys.executable,
            "-m",
            "web_ui",
            "--connect",
            connect,
            "--prefix",
            prefix,
            "--host",
            config.host,
            "--port",
            str(config.port),
            *config_args,
            *(["--secure", secure_dir] if secure_dir else []),
            "--exit-with-stdin",
        ]
        self._argv = argv
        self._stdout = stdout
        self._lock = threading.Lock()
        self._closing = threading.Event()
        self._watcher: threading.Thread | None = None
        self.restarts = 0
        """How many times :meth:`supervise` restarted the page's process."""
        self._process, self._started = self._spawn(), time.monotonic()

    def _spawn(self) -> subprocess.Popen[bytes]:
        # Its stdin is a pipe that nothing writes: when this process ends, however it ends
        # (kill -9 included), the kernel closes it and the page's process exits on the end
        # of its stdin instead of living on, orphaned, on the page's port.
        return subprocess.Popen(
            self._argv,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
            stdin=subprocess.PIPE,
            stdout=self._stdout,
        )

    @property
    def pid(self) -> int:
        return self._process.pid

    def supervise(self) -> UiProcess:
        """Restart the page's process whenever it dies (a crash, a kill -9, the OOM killer)
        until :meth:`close`, after ``RESTART_DELAY_S`` (doubling while the new processes die
        young), and say so on stderr. Browsers that had the page open reconnect by
        themselves (viser's page retries its websocket).

        The watcher is a thread blocked in ``wait()`` on the child: it holds no GIL and runs
        no Python until the child exits. Start it before the loop asks for real-time
        scheduling: threads inherit their creator's policy, and so would the page.
        """
        if self._watcher is None:
            self._watcher = threading.Thread(target=self._watch, name="ui-watch", daemon=True)
            self._watcher.start()
        return self

    def _watch(self) -> None:
        quick = 0
        while True:
            proc, started = self._process, self._started
            code = proc.wait()
            _close_stdin(proc)
            if self._closing.is_set():
                return
            quick = quick + 1 if time.monotonic() - started < STABLE_S else 0
            if quick > MAX_QUICK_RESTARTS:
                _say(
                    f"web UI: the page's process exited with {code}, the {quick}th in a row "
                    f"within {STABLE_S:.0f} s of its start; not restarting it (the control "
                    "loop runs on; restart the server for a page)"
                )
                return
            delay = min(RESTART_DELAY_MAX_S, RESTART_DELAY_S * 2.0 ** max(quick - 1, 0))
            _say(
                f"web UI: the page's process (pid {proc.pid}) exited with {code}; "
                f"restarting it in {delay:.0f} s"
            )
            if self._closing.wait(delay):
                return
            with self._lock:
                if self._closing.is_set():
                    return
                self._process, self._started = self._spawn(), time.monotonic()
                self.restarts += 1
            _say(f"web UI: restarted (pid {self._process.pid}), {self.url}")

    @property
    def url(self) -> str:
        return f"http://{self.config.host}:{self.config.port}"

    def wait_ready(self, timeout_s: float = START_TIMEOUT_S) -> str:
        """Block until the page answers HTTP; its URL.

        Raises:
            UiProcessError: If the process exits or the page does not answer in time.
        """
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self._process.poll() is not None:
                raise UiProcessError(f"the web UI process exited with {self._process.returncode}")
            try:
                with urllib.request.urlopen(self.url, timeout=1.0):
                    return self.url
            except (urllib.error.URLError, OSError):
                time.sleep(0.1)
        raise UiProcessError(f"the web UI did not answer at {self.url} in {timeout_s:.0f} s")

    def close(self) -> None:
        """Stop the page's process (and its supervision)."""
        with self._lock:
            self._closing.set()
            proc = self._process
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=2.0)
        _close_stdin(proc)


def _close_stdin(proc: subprocess.Popen[bytes]) -> None:
    if proc.stdin is not None:
        try:
            proc.stdin.close()
        except OSError:
            pass


def _say(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


__all__ = ["UiProcess", "UiProcessError"]
