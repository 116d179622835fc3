"""The one command API: the web UI, the Zenoh queryables and the tests all call it.

Each call validates its arguments in the caller's thread (bad arguments answer at once
with ``ok=False``) and queues the command; the control loop applies queued commands at
the top of its next tick, where state-dependent refusals happen (e.g. a goal during
E-STOP). Every call returns a :class:`Ticket` whose ``result()`` is the reply
``{"ok": bool, "error"?: str}``.
"""

from __future__ import annotations

import math
import queue
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from server.trajectories import PATH_NAMES, PathError, PathPoint, parse_points

Mode = Literal["gizmo", "omni", "trajectory", "hold"]
MODES: tuple[str, ...] = ("gizmo", "omni", "trajectory", "hold")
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


def ok() -> Reply:
    return {"ok": True}


def error(message: str) -> Reply:
    return {"ok": False, "error": message}


def _vector(value: Any, name: str, *, unit_norm: bool = False) -> np.ndarray:
    if not isinstance(value, list | tuple | np.ndarray) or not all(
        isinstance(x, int | float | np.floating | np.integer) and not isinstance(x, bool)
        for x in value
    ):
        raise ValueError(f"{name} must be 3 finite numbers, got {value!r}")
    v = np.asarray(value, dtype=float)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be 3 finite numbers, got {value!r}")
    if unit_norm:
        n = float(np.linalg.norm(v))
        if n < 1e-9:
            raise ValueError(f"{name} must be non-zero")
        v = v / n
    return v


def _number(value: Any, name: str, lo: float, hi: float) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    if not lo <= value <= hi:
        raise ValueError(f"{name} must be in [{lo}, {hi}], got {value}")
    return float(value)


class CommandApi:
    """Validated commands into the control loop's queue."""

    def __init__(self) -> None:
        self.queue: queue.SimpleQueue[tuple[Command, Ticket]] = queue.SimpleQueue()

    def _submit(self, name: str, **args: Any) -> Ticket:
        ticket = Ticket()
        self.queue.put((Command(name, args), ticket))
        return ticket

    def _checked(self, build: Callable[[], Ticket]) -> Ticket:
        try:
            return build()
        except (ValueError, PathError) as e:
            return Ticket(error(str(e)))

    def set_mode(self, mode: str) -> Ticket:
        if mode not in MODES:
            return Ticket(error(f"mode must be one of {', '.join(MODES)}, got {mode!r}"))
        return self._submit("mode", mode=mode)

    def estop(self, reason: str = "operator E-STOP") -> Ticket:
        return self._submit("estop", reason=str(reason))

    def reset(self) -> Ticket:
        return self._submit("reset")

    def ack(self) -> Ticket:
        return self._submit("ack")

    def set_goal(self, p_eye_mm: Any, dir: Any | None = None) -> Ticket:
        """A gizmo or numeric goal, eye frame, mm; ``dir`` None keeps the current one."""

        def build() -> Ticket:
            p = _vector(p_eye_mm, "p_eye_mm") * 1e-3
            if np.any(np.abs(p) > 0.05):
                raise ValueError("p_eye_mm must be within 50 mm of the port")
            d = None if dir is None else _vector(dir, "dir", unit_norm=True)
            return self._submit("goal", p_eye=p, dir=d)

        return self._checked(build)

    def start_trajectory(self, path: str | None = None, points: Any | None = None) -> Ticket:
        """A named path (line, arc, circle, spiral), a .json file, or inline points."""

        def build() -> Ticket:
            if points is not None:
                parsed: list[PathPoint] | None = parse_points({"points": points}, "points")
                return self._submit("trajectory", path=None, points=parsed)
            if not isinstance(path, str) or not (path in PATH_NAMES or path.endswith(".json")):
                raise ValueError(f"path must be one of {', '.join(PATH_NAMES)} or a .json file")
            return self._submit("trajectory", path=path, points=None)

        return self._checked(build)

    def stop_trajectory(self) -> Ticket:
        return self._submit("stop_trajectory")

    def set_scale(self, scale: Any) -> Ticket:
        return self._checked(
            lambda: self._submit("scale", scale=_number(scale, "scale", 0.01, 1.0))
        )

    def set_max_speed(self, max_speed_mm_s: Any) -> Ticket:
        return self._checked(
            lambda: self._submit(
                "max_speed", max_speed_mm_s=_number(max_speed_mm_s, "max_speed_mm_s", 0.05, 50.0)
            )
        )

    def record_start(self, path: str | None = None) -> Ticket:
        if path is not None and (not isinstance(path, str) or not path.endswith(".mcap")):
            return Ticket(error("path must end in .mcap"))
        return self._submit("record_start", path=path)

    def record_stop(self) -> Ticket:
        return self._submit("record_stop")

    def call(self, name: str, args: dict[str, Any]) -> Ticket:
        """Dispatch by name (the Zenoh queryables' and the UI's entry point)."""
        table: dict[str, Callable[..., Ticket]] = {
            "mode": self.set_mode,
            "estop": self.estop,
            "reset": self.reset,
            "ack": self.ack,
            "goal": self.set_goal,
            "trajectory/start": self.start_trajectory,
            "trajectory/stop": self.stop_trajectory,
            "scale": self.set_scale,
            "max_speed": self.set_max_speed,
            "record/start": self.record_start,
            "record/stop": self.record_stop,
        }
        if name not in table:
            return Ticket(error(f"unknown command {name!r}: one of {', '.join(table)}"))
        if not isinstance(args, dict):
            return Ticket(error("arguments must be a JSON object"))
        try:
            return table[name](**args)
        except TypeError as e:
            return Ticket(error(f"bad arguments for {name}: {e}"))
