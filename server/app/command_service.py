"""Commands into the control loop: the in-process API and the file work done before a tick.

Every command is checked against the registry (:mod:`server.protocol.commands`) in the
sender's thread; a bad one answers at once. Work that touches files (reading a path file,
opening a recording) is also done here, in the sender's thread, so a tick never waits on a
disk, a FIFO or a huge file: :func:`prepare` turns such a command into one the loop applies
in memory. The loop then applies queued commands at the top of its next tick, where
state-dependent refusals happen (e.g. a goal during E-STOP). Every call returns a
:class:`Ticket` whose ``result()`` is the reply ``{"ok": bool, "error"?: str, ...}``.
"""

from __future__ import annotations

import queue
import threading
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from server.config import FilesConfig
from server.control.paths import PathError, PathPoint, find_path_file, load_path_file
from server.protocol.commands import REGISTRY, CommandError, parse_command, parse_fail_safe

Reply = dict[str, Any]


class Ticket:
    """The reply to one command, filled in by the control loop."""

    def __init__(self, reply: Reply | None = None):
        self._event = threading.Event()
        self._reply: Reply = {"ok": False, "error": "not applied yet"}
        if reply is not None:
            self.set(reply)

    def set(self, reply: Reply) -> None:
        self._reply = reply
        self._event.set()

    def done(self) -> bool:
        return self._event.is_set()

    def result(self, timeout: float | None = 1.0) -> Reply:
        if not self._event.wait(timeout):
            return {"ok": False, "error": "timed out waiting for the control loop"}
        return self._reply


@dataclass(frozen=True)
class Command:
    name: str
    args: dict[str, Any] = field(default_factory=dict)
    dropped: str = ""
    """What a fail-safe command's arguments dropped (goes into its reply)."""


def ok(**extra: Any) -> Reply:
    return {"ok": True, **extra}


def error(message: str) -> Reply:
    return {"ok": False, "error": message}


def needs_files(name: str, args: dict[str, Any]) -> bool:
    """Whether :func:`prepare` must touch the file system for this (parsed) command."""
    if name == "record/start":
        return True
    return (
        name == "trajectory/start"
        and isinstance(args.get("path"), str)
        and (args["path"].endswith(".json"))
    )


def path_points(points: Any) -> list[PathPoint]:
    """Validated points ((p_eye_mm, unit dir), ...) as the loop's path points (m), built
    before the tick so that a long path costs the tick nothing."""
    return [PathPoint(np.array(p, dtype=float) * 1e-3, np.array(d, dtype=float)) for p, d in points]


def prepare(name: str, args: dict[str, Any], files: FilesConfig) -> dict[str, Any]:
    """Do a parsed command's file work now: read a path file (from ``files.path_dirs``
    only), open a recording (in ``files.recordings_dir`` only).

    Raises:
        CommandError: If the file cannot be used (the message names the reason).
    """
    if name == "trajectory/start" and needs_files(name, args):
        try:
            points = load_path_file(find_path_file(args["path"], files.path_dirs))
        except PathError as e:
            raise CommandError(str(e)) from None
        path = path_points(points)
        return {**args, "path": None, "points": None, "path_points": path, "label": args["path"]}
    if name == "trajectory/start" and args.get("points") is not None:
        return {**args, "path_points": path_points(args["points"])}
    if name == "record/start":
        from server.app.recorder import Recorder, RecorderError

        try:
            return {**args, "recorder": Recorder.open(args["path"], files.recordings_dir)}
        except RecorderError as e:
            raise CommandError(str(e)) from None
    return args


class CommandApi:
    """Validated commands into the control loop's queue (tests, the evaluation, the bus)."""

    def __init__(self, files: FilesConfig | None = None) -> None:
        self.files = files or FilesConfig()
        self.queue: queue.SimpleQueue[tuple[Command, Ticket]] = queue.SimpleQueue()

    def call(self, name: str, args: dict[str, Any] | None = None) -> Ticket:
        """Validate, do the file work, and queue ``name(**args)`` for the next tick.

        A fail-safe command (the E-STOP) is queued whatever its arguments: those that do
        not fit are dropped and its reply names them (``dropped``)."""
        spec = REGISTRY.get(name)
        if spec is not None and spec.fail_safe:
            parsed, dropped = parse_fail_safe(name, {} if args is None else args)
            return self.queue_parsed(name, parsed, dropped)
        try:
            parsed = prepare(name, parse_command(name, {} if args is None else args), self.files)
        except CommandError as e:
            return Ticket(error(str(e)))
        return self.queue_parsed(name, parsed)

    def queue_parsed(self, name: str, parsed: dict[str, Any], dropped: str = "") -> Ticket:
        """Queue a command already validated and prepared (the bus's file commands)."""
        ticket = Ticket()
        self.queue.put((Command(name, parsed, dropped), ticket))
        return ticket

    def set_mode(self, mode: str) -> Ticket:
        return self.call("mode", {"mode": mode})

    def estop(self, reason: str = "operator E-STOP", by: str | None = None) -> Ticket:
        return self.call("estop", {"reason": reason, "by": by})

    def reset(self) -> Ticket:
        return self.call("reset")

    def ack(self) -> Ticket:
        return self.call("ack")

    def set_goal(self, p_eye_mm: Any, dir: Any | None = None) -> Ticket:
        """A gizmo or numeric goal, eye frame, mm; ``dir`` None keeps the current one."""
        return self.call("goal", {"p_eye_mm": p_eye_mm, "dir": dir})

    def start_trajectory(self, path: str | None = None, points: Any | None = None) -> Ticket:
        """A named path (line, arc, circle, spiral), a .json file, or inline points."""
        return self.call("trajectory/start", {"path": path, "points": points})

    def stop_trajectory(self) -> Ticket:
        return self.call("trajectory/stop")

    def set_scale(self, scale: Any) -> Ticket:
        return self.call("scale", {"scale": scale})

    def set_max_speed(self, max_speed_mm_s: Any) -> Ticket:
        return self.call("max_speed", {"max_speed_mm_s": max_speed_mm_s})

    def record_start(self, path: str | None = None) -> Ticket:
        return self.call("record/start", {"path": path})

    def record_stop(self) -> Ticket:
        return self.call("record/stop")
