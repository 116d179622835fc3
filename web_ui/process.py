"""The web UI as a process of its own: what ``python -m server`` starts beside its loop.

The page is a Zenoh client of the server (``web_ui/link.py``), so the server only starts it
(``python -m web_ui``) and stops it; nothing else passes between the two processes. Its
URL, which it prints, is ``http://<ui.host>:<ui.port>`` (viser moves on to the next port
when that one is taken; the page's log line says where it went).
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
import urllib.error
import urllib.request

from server.config import UiConfig

START_TIMEOUT_S = 60.0
"""The child imports viser and MuJoCo and builds the page: seconds on a busy machine."""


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
        ]
        self._process = subprocess.Popen(
            argv, env={**os.environ, "PYTHONUNBUFFERED": "1"}, stdout=stdout
        )

    @property
    def pid(self) -> int:
        return self._process.pid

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
        if self._process.poll() is None:
            self._process.terminate()
            try:
                self._process.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                self._process.kill()
                self._process.wait(timeout=2.0)


__all__ = ["UiProcess", "UiProcessError"]
