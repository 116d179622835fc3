"""Command queries from the bus to the loop: checked against the registry, run once per
request id, applied in the tick or, for file work, prepared off it first.

The tick takes each query from its ring and applies the command at once (the reply goes in
the same tick). ``trajectory/start`` with a large payload or a path file, and
``record/start``, do their file work in the bus's workers first (``server/app/workers.py``):
the parse helper process parses and validates a path, so no JSON parse holds this
process's GIL; the reply is sent when the loop has applied the result.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

import zenoh

from server.app.answers import Answers, request_id
from server.app.command_service import needs_files, prepare
from server.app.diagnostics import BusStats, dumps
from server.app.parse_helper import ParseHelper
from server.app.workers import Workers
from server.control.paths import PathPoint
from server.loop import ControlLoop
from server.protocol import CommandError, Keys, parse_args
from server.protocol.commands import (
    MAX_COMMAND_BYTES,
    REGISTRY,
    parse_command,
    parse_fail_safe,
)

MAX_TICK_COMMAND_BYTES = 4096
"""Command payloads parsed in the tick are at most this big (a goal is ~60 bytes). A larger
``trajectory/start`` (inline points, up to ``MAX_COMMAND_BYTES``) is parsed by the parse
helper process off the tick; any other command that large is refused by its size at once."""
POINTS_PER_SLICE = 500
"""Validated points turned into path points between two yields of the GIL (``sleep(0)``)."""
FILE_COMMAND_TIMEOUT_S = 5.0
"""How long a file command's thread waits for the loop to apply it."""
MAX_FILE_COMMANDS = 2
"""File commands in flight at once; more are refused as busy."""


class CommandRouter:
    """The command path of one bus.

    Args:
        loop: The control loop the commands go to.
        keys: The bus's keys (the command's name is its key's tail).
        stats: The bus's counters (commands, failed, repeated, arguments dropped).
        workers: The bus's worker threads (file work, replies sent off the tick).
        on_error: The bus's count-and-log of an internal error, with where it happened.
    """

    def __init__(
        self,
        loop: ControlLoop,
        keys: Keys,
        stats: BusStats,
        workers: Workers,
        on_error: Callable[[str], None],
    ):
        self.loop = loop
        self.keys = keys
        self.stats = stats
        self.parser = ParseHelper()
        self._answers = Answers()
        self._workers = workers
        self._callback_error = on_error
        self._file_commands = 0
        self._file_lock = threading.Lock()

    def on_query(self, query: zenoh.Query) -> None:
        """One command query, from the tick: applied now, or its file work queued."""
        key = str(query.key_expr)
        if any(c in key for c in "*$"):
            return  # Wildcard queries (e.g. a `get sher/**`) run no command.
        self.stats.commands += 1
        rid = request_id(query)
        if rid is not None and self._repeat(query, rid):
            return
        name = key[len(self.keys.prefix) + len("/cmd/") :]
        payload = query.payload
        size = 0 if payload is None else len(payload)  # No copy: the size is known.
        spec = REGISTRY.get(name)
        if spec is not None and spec.fail_safe:
            self._answer(query, rid, self._fail_safe(name, payload, size))
            return
        try:
            if size > MAX_TICK_COMMAND_BYTES:
                if name not in REGISTRY:
                    parse_command(name, {})  # Unknown: its reason.
                big = name == "trajectory/start"
                if not big or size > MAX_COMMAND_BYTES:
                    limit = MAX_COMMAND_BYTES if big else MAX_TICK_COMMAND_BYTES
                    raise CommandError(f"{name}: payload of {size} bytes > {limit}")
                self._off_tick(query, rid, name, payload)
                return
            args = parse_command(name, parse_args(None if payload is None else payload.to_bytes()))
        except CommandError as e:
            self._answer(query, rid, {"ok": False, "error": str(e)})
            return
        if needs_files(name, args):
            self._off_tick(query, rid, name, payload if name == "trajectory/start" else args)
            return
        self._answer(query, rid, self.loop.apply(name, args))

    def _fail_safe(self, name: str, payload: zenoh.ZBytes | None, size: int) -> dict[str, Any]:
        """Apply a fail-safe command (the E-STOP) whatever its payload: what does not fit
        is dropped, counted (``args_dropped``) and named in the reply's ``dropped``."""
        raw: Any = {}
        why = ""
        if size > MAX_TICK_COMMAND_BYTES:
            why = f"a payload of {size} bytes > {MAX_TICK_COMMAND_BYTES}, not read"
        elif payload is not None and size:
            try:
                raw = parse_args(payload.to_bytes())
            except CommandError as e:
                why = str(e)
        args, dropped = parse_fail_safe(name, raw)
        reply = self.loop.apply(name, args)
        dropped = "; ".join(x for x in (why, dropped) if x)
        if not dropped:
            return reply
        self.stats.args_dropped += 1
        return {**reply, "dropped": dropped}

    def _off_tick(self, query: zenoh.Query, rid: bytes | None, name: str, work_on: Any) -> None:
        """Do a command's heavy part in a worker thread, reply once the loop applied it.

        ``trajectory/start`` (a large payload, or a path file): the parse helper process
        parses and validates it, so no JSON parse holds this process's GIL; the thread turns
        the validated points into path points a slice at a time. ``record/start``: the
        recording is opened here (``work_on`` is then the parsed arguments).
        """
        with self._file_lock:
            if self._file_commands >= MAX_FILE_COMMANDS:
                self._answer(query, rid, {"ok": False, "error": "busy: another file command runs"})
                return
            self._file_commands += 1
        if rid is not None:
            self._answers.running(rid)  # Repeats arriving meanwhile wait for this answer.

        def work() -> None:
            reply: dict[str, Any]
            try:
                if name == "trajectory/start":
                    data = b"" if work_on is None else work_on.to_bytes()
                    ready = self._trajectory_args(data)
                else:
                    ready = prepare(name, work_on, self.loop.config.files)
                ticket = self.loop.commands.queue_parsed(name, ready)
                reply = ticket.result(timeout=FILE_COMMAND_TIMEOUT_S)
            except CommandError as e:
                reply = {"ok": False, "error": str(e)}
            except Exception as e:  # Answered all the same: the asker never waits it out.
                self._callback_error("off-tick command")
                reply = {"ok": False, "error": f"{name} failed: {type(e).__name__}"}
            finally:
                with self._file_lock:
                    self._file_commands -= 1
            self._answer(query, rid, reply)

        self._workers.put(work)

    def _trajectory_args(self, payload: bytes) -> dict[str, Any]:
        """A ``trajectory/start`` payload → arguments the loop applies as they are."""
        points, label = self.parser.trajectory(payload, self.loop.config.files.path_dirs)
        p_m = points[:, :3] * 1e-3
        d = points[:, 3:].copy()
        path: list[PathPoint] = []
        for i in range(0, len(points), POINTS_PER_SLICE):
            path += [PathPoint(p_m[j], d[j]) for j in range(i, min(i + POINTS_PER_SLICE, len(d)))]
            time.sleep(0)  # Let the tick have the GIL.
        return {"path": None, "points": None, "path_points": path, "label": label or "points"}

    def _repeat(self, query: zenoh.Query, rid: bytes) -> bool:
        """A query whose request id ran already (answered with that answer) or runs now
        (answered with it when it ends): True; a new id: False."""
        known, answer = self._answers.repeat(query, rid)
        if known:
            self.stats.commands_repeated += 1
            if answer is not None:
                self._reply(query, answer)
        return known

    def _answer(self, query: zenoh.Query, rid: bytes | None, reply: dict[str, Any]) -> None:
        """Reply, and keep the answer under the query's request id (if any) for repeats.

        The reply carries ``tick``, the loop's tick count when it was answered: the command
        was applied at that tick or before, so a state of a later tick reflects it (what a
        client's waits check; a state published before may still arrive after the reply)."""
        reply = {**reply, "tick": self.loop.tick_count}
        waiting = self._answers.keep(rid, reply) if rid is not None else []
        for q in (query, *waiting):
            self._reply(q, reply)

    def _reply(self, query: zenoh.Query, reply: dict[str, Any]) -> None:
        if not reply.get("ok"):
            self.stats.commands_failed += 1
        try:
            query.reply(query.key_expr, dumps(reply))
        except Exception:
            self._callback_error("reply")


__all__ = ["FILE_COMMAND_TIMEOUT_S", "MAX_FILE_COMMANDS", "MAX_TICK_COMMAND_BYTES", "CommandRouter"]
