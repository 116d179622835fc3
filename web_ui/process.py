"""The web UI in its own process, so serving browsers never competes with the control loop.

Every MuJoCo call releases the GIL, so any Python thread with work (the page's frame builder,
viser's websocket and serialization threads, one more per viewer) takes the interpreter in
the middle of a tick and holds it until it blocks or the switch interval runs out. In a
child process the page has its own interpreter: what the loop's process pays is one pickled
snapshot per UI frame (about 50 µs, 4 kB) and the commands the page sends, whatever the
number of viewers.

Parent (the server)                          child (``_child_main``)
-------------------                          ------------------------
``ui-feed`` thread: newest snapshot at the   ``_RemoteLoop.snapshot``: the newest one
UI rate -> ``("snap", bytes)``               received
``ui-link`` thread: ``("cmd", id, name,      ``_RemoteCommands.call`` -> a ``Ticket``
args)`` -> ``loop.commands.call`` ->         set when the reply arrives
``("reply", id, reply)``
``UiProcess.query`` -> ``("query", ...)``    operator, clients, stats, submit (for tests)

The child builds the same page with ``start_ui`` on a read-only stand-in for the loop (its
configuration, eye geometry, model and snapshots); callbacks still only queue commands.
"""

from __future__ import annotations

import itertools
import logging
import os
import pickle
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from multiprocessing.connection import Connection
from typing import Any

import mujoco

from server.commands import Reply, Ticket, error
from server.config import ServerConfig, UiConfig
from server.eye import EyeGeometry, register_eye
from server.loop import ControlLoop, Snapshot
from server.model import load_model

log = logging.getLogger(__name__)

START_TIMEOUT_S = 60.0
"""The child imports viser and MuJoCo and builds the page: seconds on a busy machine."""
QUERY_TIMEOUT_S = 5.0
COMMAND_TIMEOUT_S = 2.0


class UiProcessError(RuntimeError):
    """The UI process did not start or stopped answering."""


# --- the child ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class _ModelOnly:
    """What the page reads of ``loop.sim``: the model, for the robot's meshes."""

    model: mujoco.MjModel


class _RemoteCommands:
    """``CommandApi.call`` over the pipe: the reply sets the ticket when it comes back."""

    def __init__(self, conn: Connection, send_lock: threading.Lock):
        self._conn = conn
        self._send_lock = send_lock
        self._ids = itertools.count()
        self._pending: dict[int, Ticket] = {}
        self._lock = threading.Lock()

    def call(self, name: str, args: dict[str, Any]) -> Ticket:
        ticket = Ticket()
        with self._lock:
            call_id = next(self._ids)
            self._pending[call_id] = ticket
        try:
            with self._send_lock:
                self._conn.send(("cmd", call_id, name, args))
        except (OSError, ValueError, pickle.PicklingError) as e:
            with self._lock:
                self._pending.pop(call_id, None)
            ticket.set(error(f"the server is not reachable: {e}"))
        return ticket

    def resolve(self, call_id: int, reply: Reply) -> None:
        with self._lock:
            ticket = self._pending.pop(call_id, None)
        if ticket is not None:
            ticket.set(reply)


class _RemoteLoop:
    """The read-only part of ``ControlLoop`` the page uses, fed over the pipe."""

    def __init__(self, config: ServerConfig, first: Snapshot, commands: _RemoteCommands):
        self.config = config
        self.eye: EyeGeometry = register_eye(config.robot)
        self.sim = _ModelOnly(load_model(config.robot))
        self.commands = commands
        self.snapshot = first


def _child_main(conn: Connection) -> None:
    from web_ui.app import start_ui  # Only the child imports viser.

    send_lock = threading.Lock()
    kind, config, ui_config, first = conn.recv()
    assert kind == "start"
    if ui_config.nice > 0:
        os.nice(ui_config.nice)
    commands = _RemoteCommands(conn, send_lock)
    loop = _RemoteLoop(config, pickle.loads(first), commands)
    ui = start_ui(loop, ui_config)  # type: ignore[arg-type]  # Duck-typed loop.
    with send_lock:
        conn.send(("ready", ui.port))
    try:
        while True:
            try:
                msg = conn.recv()
            except (EOFError, OSError):
                break  # The server went away.
            kind = msg[0]
            if kind == "snap":
                loop.snapshot = pickle.loads(msg[1])
            elif kind == "reply":
                commands.resolve(msg[1], msg[2])
            elif kind == "query":
                result = _answer(ui, msg[2], msg[3])
                with send_lock:
                    conn.send(("answer", msg[1], result))
            elif kind == "stop":
                break
    finally:
        ui.close()


def _answer(ui: Any, what: str, args: tuple[Any, ...]) -> Any:
    if what == "operator":
        return ui.session.operator
    if what == "clients":
        return sorted(ui.server.get_clients())
    if what == "stats":
        return ui.stats()
    if what == "submit":  # As the page would for ``client_id`` (role checks included).
        client_id, name, cmd_args = args
        return ui.session.submit(client_id, name, cmd_args).result(timeout=COMMAND_TIMEOUT_S)
    return {"error": f"unknown query {what!r}"}


# --- the parent --------------------------------------------------------------------------------
class UiProcess:
    """The page served by a child process; the same surface as ``UiHandle`` plus queries.

    Args:
        loop: The control loop (running under ``RealtimeDriver``).
        config: Host, port and update rate of the page.

    Raises:
        UiProcessError: If the child does not come up within ``START_TIMEOUT_S``.
    """

    def __init__(self, loop: ControlLoop, config: UiConfig | None = None):
        self._loop = loop
        self._config = config or UiConfig()
        # A socket pair, not multiprocessing's spawn: spawn re-runs the parent's __main__.
        ours, theirs = socket.socketpair()
        self._process = subprocess.Popen(
            [sys.executable, "-m", "web_ui.process", str(theirs.fileno())],
            pass_fds=(theirs.fileno(),),
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        theirs.close()
        self._conn = Connection(ours.detach())
        self._send_lock = threading.Lock()
        self._stop = threading.Event()
        self._ids = itertools.count()
        self._answers: dict[int, Any] = {}
        self._answered = threading.Condition()
        snap = pickle.dumps(loop.snapshot, protocol=pickle.HIGHEST_PROTOCOL)
        self._send(("start", loop.config, self._config, snap))
        try:
            if not self._conn.poll(START_TIMEOUT_S):
                raise UiProcessError(f"the web UI process did not start in {START_TIMEOUT_S:.0f} s")
            kind, port = self._conn.recv()
        except (EOFError, OSError) as e:
            self._process.kill()
            raise UiProcessError(
                f"the web UI process exited while starting (code {self._process.wait()}): {e}"
            ) from e
        except UiProcessError:
            self._process.kill()
            raise
        if kind != "ready":
            self._process.kill()
            raise UiProcessError(f"the web UI process sent {kind!r} instead of 'ready'")
        self._port = int(port)
        self._link = threading.Thread(target=self._run_link, name="ui-link", daemon=True)
        self._feed = threading.Thread(target=self._run_feed, name="ui-feed", daemon=True)
        self._link.start()
        self._feed.start()

    @property
    def port(self) -> int:
        return self._port

    @property
    def url(self) -> str:
        return f"http://{self._config.host}:{self._port}"

    def query(self, what: str, *args: Any) -> Any:
        """Ask the page: ``operator``, ``clients``, ``stats`` or ``submit`` (tests, bench)."""
        query_id = next(self._ids)
        self._send(("query", query_id, what, args))
        deadline = time.monotonic() + QUERY_TIMEOUT_S
        with self._answered:
            while query_id not in self._answers:
                remaining = deadline - time.monotonic()
                if remaining <= 0 or self._process.poll() is not None:
                    raise UiProcessError(f"the web UI process did not answer {what!r}")
                self._answered.wait(remaining)
            return self._answers.pop(query_id)

    def stats(self) -> dict[str, float]:
        """The UI thread's numbers (frames pushed, their rate, frame time p50 and p99)."""
        return self.query("stats")

    def close(self) -> None:
        self._stop.set()
        try:
            self._send(("stop",))
        except (OSError, ValueError):
            pass
        try:
            self._process.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            self._process.kill()
            self._process.wait(timeout=2.0)
        self._feed.join(timeout=2.0)
        self._conn.close()
        self._link.join(timeout=2.0)

    # --- threads of the server's process ---------------------------------------------------
    def _send(self, msg: tuple[Any, ...]) -> None:
        with self._send_lock:
            self._conn.send(msg)

    def _run_feed(self) -> None:
        """The newest snapshot at the page's rate (the child keeps only the newest)."""
        period = 1.0 / self._config.rate_hz
        last: Snapshot | None = None
        while not self._stop.wait(period):
            snap = self._loop.snapshot
            if snap is last:
                continue
            last = snap
            try:
                data = pickle.dumps(snap, protocol=pickle.HIGHEST_PROTOCOL)
            except Exception:  # A snapshot field that cannot be pickled: a bug, not a stop.
                log.exception("web UI snapshot not sent")
                continue
            try:
                self._send(("snap", data))
            except (OSError, ValueError):
                return  # The child is gone.

    def _run_link(self) -> None:
        """Commands and answers from the child; each command waits for its tick's reply."""
        while not self._stop.is_set():
            try:
                msg = self._conn.recv()
            except (EOFError, OSError):
                return
            if msg[0] == "cmd":
                _, call_id, name, args = msg
                try:
                    reply = self._loop.commands.call(name, args).result(timeout=COMMAND_TIMEOUT_S)
                except Exception as e:  # A bad command must not stop the link.
                    log.exception("web UI command %s failed", name)
                    reply = error(f"{type(e).__name__}: {e}")
                try:
                    self._send(("reply", call_id, reply))
                except (OSError, ValueError):
                    return
            elif msg[0] == "answer":
                with self._answered:
                    self._answers[msg[1]] = msg[2]
                    self._answered.notify_all()


def start_ui_process(loop: ControlLoop, config: UiConfig | None = None) -> UiProcess:
    """Serve the page for ``loop`` from a child process (what ``python -m server`` does)."""
    return UiProcess(loop, config)


__all__ = ["UiProcess", "UiProcessError", "start_ui_process"]


if __name__ == "__main__":
    logging.basicConfig(level=logging.WARNING)
    _child_main(Connection(int(sys.argv[1])))
