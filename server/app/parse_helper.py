"""Large outside data parsed in a helper process, so that no parse of it holds the server's GIL.

CPython's ``json.loads`` (and msgspec's decoder) holds the GIL for the whole call: 1 MB of
trajectory points takes 30-90 ms on a loaded 2-core machine, and a thread doing it stalls
the control tick for as long (the tick's thread cannot take the GIL back before the C call
returns). So ``trajectory/start`` commands with a payload above the tick's limit, and every
path file, are parsed and validated by a helper process (``python -m server.app.parse_helper``,
one per bus, started with it); the server's thread only moves bytes through a pipe (which
releases the GIL) and gets back validated float64 points.

Protocol on the helper's stdin/stdout:

- once started and its imports done (the command registry pulls in the configuration:
  2-3 s of imports on a quiet 2-core machine, much more under load), the helper writes
  one line ``{"ready": true}``; the first request waits for it under its own, longer
  timeout, so that a slow start is not taken for a request that hung;
- request: one JSON line ``{"name": <command>, "n": <bytes>}``, then the ``n`` bytes of the
  query payload;
- reply: one JSON line ``{"ok": true, "label": <str or null>, "points": k}`` followed by
  ``k * 48`` bytes (little-endian float64 ``x, y, z`` in mm and the unit ``dx, dy, dz`` per
  point), or ``{"ok": false, "error": "..."}``.

The helper checks the payload with the same registry as the tick (:func:`parse_args`,
:func:`parse_command`) and reads a ``.json`` path with the same total reader
(:func:`load_path_file`: regular files only, size and point limits); every failure is an
error reply, never an exit.
"""

from __future__ import annotations

import json
import os
import select
import subprocess
import sys
import threading
import time
from typing import IO, Any

import numpy as np

from server.protocol.commands import CommandError, parse_args, parse_command

POINT_BYTES = 48
"""One point on the wire back: six little-endian float64."""


class ParseHelperError(RuntimeError):
    """The helper process could not be started or stopped answering."""


class ParseHelper:
    """The server's side: one helper process, one request at a time (a lock).

    Args:
        timeout_s: How long one request may take before the helper is restarted.
        start_timeout_s: How long a started helper may take to say it is ready.
        argv: The helper's command line (``python -m server.app.parse_helper``).
    """

    def __init__(
        self,
        *,
        timeout_s: float = 4.0,
        start_timeout_s: float = 30.0,
        argv: list[str] | None = None,
    ) -> None:
        self.timeout_s = timeout_s
        self.start_timeout_s = start_timeout_s
        self.argv = argv or [sys.executable, "-m", "server.app.parse_helper"]
        self._proc: subprocess.Popen[bytes] | None = None
        self._ready = False
        self._lock = threading.Lock()

    def start(self) -> ParseHelper:
        """Start the helper now, without waiting for it: its imports take seconds, and the
        first request waits for its ready line."""
        with self._lock:
            self._ensure()
        return self

    def _ensure(self) -> subprocess.Popen[bytes]:
        if self._proc is None or self._proc.poll() is not None:
            try:
                self._proc = subprocess.Popen(
                    self.argv,
                    stdin=subprocess.PIPE,
                    stdout=subprocess.PIPE,
                    stderr=subprocess.DEVNULL,
                    close_fds=True,
                )
            except OSError as e:
                raise ParseHelperError(f"cannot start the parse helper: {e}") from e
            self._ready = False
        return self._proc

    def _wait_ready(self, proc: subprocess.Popen[bytes]) -> None:
        if self._ready:
            return
        assert proc.stdout is not None
        try:
            line = _read_line(proc.stdout, time.monotonic() + self.start_timeout_s)
        except TimeoutError:
            self._restart()
            raise ParseHelperError(
                f"it was not ready within {self.start_timeout_s:g} s of its start"
            ) from None
        except OSError:
            self._restart()
            raise ParseHelperError("it exited before it was ready") from None
        if json.loads(line).get("ready") is not True:
            self._restart()
            raise ParseHelperError("its first line was not the ready line")
        self._ready = True

    def close(self) -> None:
        with self._lock:
            proc, self._proc = self._proc, None
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait()

    def trajectory(
        self, payload: bytes, path_dirs: tuple[str, ...] | list[str]
    ) -> tuple[np.ndarray, str | None]:
        """A ``trajectory/start`` payload parsed, its file (if any) read from ``path_dirs``
        only (:func:`~server.control.paths.find_path_file`), all validated:
        ``(points (k, 6): mm and unit direction, label)``.

        Raises:
            CommandError: The payload or the file is refused (the message says why), or the
                helper did not answer in time.
        """
        with self._lock:
            try:
                proc = self._ensure()
                self._wait_ready(proc)
                assert proc.stdin is not None and proc.stdout is not None
                head = json.dumps(
                    {"name": "trajectory/start", "n": len(payload), "path_dirs": list(path_dirs)}
                ).encode()
                proc.stdin.write(head + b"\n" + payload)
                proc.stdin.flush()
                deadline = time.monotonic() + self.timeout_s
                reply = json.loads(_read_line(proc.stdout, deadline))
                if not reply.get("ok"):
                    raise CommandError(str(reply.get("error", "refused")))
                k = int(reply["points"])
                data = _read_exact(proc.stdout, k * POINT_BYTES, deadline)
            except CommandError:
                raise
            except ParseHelperError as e:
                raise CommandError(f"the path could not be parsed: {e}") from None
            except (OSError, ValueError, TimeoutError, KeyError) as e:
                self._restart()
                raise CommandError(f"the path could not be parsed ({type(e).__name__})") from None
        points = np.frombuffer(data, dtype="<f8").reshape(k, 6)
        return points, reply.get("label")

    def _restart(self) -> None:
        proc, self._proc = self._proc, None
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait()


def _read_line(f: IO[bytes], deadline: float) -> bytes:
    # Byte by byte, so that the points after the header stay in the pipe (a short line).
    buf = b""
    while not buf.endswith(b"\n"):
        buf += _read_some(f, 1, deadline)
    return buf


def _read_exact(f: IO[bytes], n: int, deadline: float) -> bytes:
    parts, got = [], 0
    while got < n:
        chunk = _read_some(f, n - got, deadline)
        parts.append(chunk)
        got += len(chunk)
    return b"".join(parts)


def _read_some(f: IO[bytes], n: int, deadline: float) -> bytes:
    fd = f.fileno()
    left = deadline - time.monotonic()
    if left <= 0 or not select.select([fd], [], [], left)[0]:
        raise TimeoutError("the parse helper did not answer")
    chunk = os.read(fd, n)
    if not chunk:
        raise OSError("the parse helper exited")
    return chunk


def handle(
    name: str, payload: bytes, path_dirs: tuple[str, ...] | list[str]
) -> tuple[dict[str, Any], bytes]:
    """One request in the helper: the reply header and the points' bytes. Total."""
    from server.app.command_service import needs_files
    from server.control.paths import PathError, find_path_file, load_path_file

    try:
        args = parse_command(name, parse_args(payload))
        label = None
        if needs_files(name, args):
            try:
                pts = load_path_file(find_path_file(args["path"], path_dirs))
            except PathError as e:
                raise CommandError(str(e)) from None
            label = args["path"]
        elif args.get("points") is not None:
            pts = args["points"]
        else:
            raise CommandError(f"{name}: the helper parses only point lists and path files")
        flat = np.array([(*p, *d) for p, d in pts], dtype="<f8").reshape(-1, 6)
    except CommandError as e:
        return {"ok": False, "error": str(e)}, b""
    except Exception as e:  # A bug must still be an answer (the tick's parser does the same).
        return {"ok": False, "error": f"{name}: bad arguments ({type(e).__name__})"}, b""
    return {"ok": True, "label": label, "points": len(flat)}, flat.tobytes()


def main() -> int:
    """The helper's loop: requests on stdin until it closes."""
    # Started (or restarted) by a real-time thread, a process inherits SCHED_FIFO: a parse
    # of 1 MB (30-90 ms) would then take a core from the loop's own Zenoh threads. Parsing
    # is never real-time work.
    try:
        if os.sched_getscheduler(0) != os.SCHED_OTHER:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (OSError, AttributeError):
        pass
    # The registry and its configuration imported before the ready line, not by a request.
    import server.app.command_service
    import server.control.paths  # noqa: F401

    stdin, stdout = sys.stdin.buffer, sys.stdout.buffer
    stdout.write(json.dumps({"ready": True}).encode() + b"\n")
    stdout.flush()
    while line := stdin.readline():
        try:
            head = json.loads(line)
            payload = stdin.read(int(head["n"]))
            dirs = [str(d) for d in head.get("path_dirs", [])]
            reply, data = handle(str(head["name"]), payload, dirs)
        except Exception as e:
            reply, data = {"ok": False, "error": f"bad request ({type(e).__name__})"}, b""
        stdout.write(json.dumps(reply).encode() + b"\n" + data)
        stdout.flush()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
