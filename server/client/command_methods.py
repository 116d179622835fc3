"""The command side of :class:`~server.client.SherClient`: :meth:`call` and a typed method
per registry command (:data:`COMMAND_METHODS`).

Arguments are checked against the command registry (:mod:`server.protocol.commands`)
before anything is sent; each command is a query on ``<prefix>/cmd/<name>``, and its reply's
``tick`` tells the client's waits which states come after it.
"""

from __future__ import annotations

import json
import logging
import threading
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import numpy.typing as npt
import zenoh

from server.client.errors import CommandRefused, ServerTimeout, SherError
from server.protocol import REGISTRY, CommandError, Keys, State, parse_command
from server.protocol.query import CommandQuery

log = logging.getLogger("server.client")

Mode = Literal["hold", "gizmo", "omni", "trajectory"]
"""The input sources, as in :data:`server.protocol.MODES`."""

COMMAND_METHODS: dict[str, str] = {
    "mode": "mode",
    "estop": "estop",
    "reset": "reset",
    "ack": "ack",
    "goal": "goal",
    "trajectory/start": "trajectory",
    "trajectory/stop": "stop_trajectory",
    "scale": "scale",
    "max_speed": "max_speed",
    "record/start": "record_start",
    "record/stop": "record_stop",
    "input/switch": "switch_input",
    "input/engage": "engage",
    "eye/motion": "eye_motion",
    "rcm/policy": "rcm_policy",
    "task/start": "task_start",
    "task/stop": "task_stop",
    "task/fixture": "task_fixture",
}
"""Each registry command's :class:`SherClient` method (its keywords are the command's
arguments; ``tests/test_client.py`` checks both against the registry)."""

Point = Mapping[str, Sequence[float]]
"""One trajectory point in wire form, ``{"p_eye_mm": [x, y, z], "dir": [dx, dy, dz]}``."""


def _to_json(value: Any) -> Any:
    """numpy arrays and scalars, tuples and mappings → JSON-native values."""
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, list | tuple):
        return [_to_json(v) for v in value]
    if isinstance(value, Mapping):
        return {str(k): _to_json(v) for k, v in value.items()}
    return value


def _points_json(
    points: npt.ArrayLike | Sequence[Point], dir: npt.ArrayLike | None, current_dir: Any
) -> list[Any]:
    if isinstance(points, Sequence) and points and isinstance(points[0], Mapping):
        return [_to_json(p) for p in points]  # Wire form; the registry checks it.
    p = np.asarray(points, dtype=float)
    if p.ndim == 1 and p.size == 3:
        p = p[None]
    if p.ndim != 2 or p.shape[1] != 3:
        raise CommandError(f"points must be an (N, 3) array of mm, got shape {p.shape}")
    try:
        d = np.broadcast_to(np.asarray(current_dir if dir is None else dir, float), p.shape)
    except ValueError:
        raise CommandError(
            f"dir must be 3 numbers or an (N, 3) array, for {len(p)} points"
        ) from None
    return [{"p_eye_mm": a, "dir": b} for a, b in zip(p.tolist(), d.tolist(), strict=True)]


class CommandMethods:
    """The commands of :class:`~server.client.SherClient` (a base class of it).

    :meth:`call` sends any registry command; the typed methods (one per command, see
    :data:`COMMAND_METHODS`) call it. The connection's attributes below are the client's,
    set by its constructor.
    """

    endpoint: str
    secure: str | None
    cert: str
    keys: Keys
    timeout: float
    _lock: threading.Lock
    _applied_tick: int
    _session: zenoh.Session

    if TYPE_CHECKING:

        @property
        def state(self) -> State:
            """The newest state received."""
            ...

    # --- commands --------------------------------------------------------------------------
    def call(self, name: str, args: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """Send one registry command; what its reply holds besides ``ok``.

        The typed methods below call this; use it for a command this client version has
        no method for. Arguments left ``None`` are not sent.

        Raises:
            CommandError: If ``name`` or ``args`` do not fit the registry (nothing is sent;
                an E-STOP is sent all the same, and the server drops what does not fit).
            CommandRefused: If the server refuses it (``.reason`` is the server's).
            ServerTimeout: If no reply arrives within the client's ``timeout``.
        """
        wire = {k: _to_json(v) for k, v in (args or {}).items() if v is not None}
        spec = REGISTRY.get(name)
        if spec is not None and spec.fail_safe:
            # Sent whatever its arguments: the server drops those that do not fit and stops.
            try:
                payload = json.dumps(wire, allow_nan=False).encode()
            except (TypeError, ValueError):
                payload = b"{}"
        else:
            parse_command(name, wire)
            payload = json.dumps(wire, allow_nan=False).encode()
        try:
            # Sent again (same request id, run once) if a query ends with no reply at all.
            reply = CommandQuery(self._session, self.keys.cmd(name), payload, self.timeout).reply()
        except zenoh.ZError as e:
            raise ServerTimeout(self.endpoint, f"{name}: the query failed: {e}") from None
        if reply is not None:
            if reply.ok is None:
                err = reply.err
                raise CommandRefused(name, f"server error: {err and err.payload.to_string()}")
            try:
                answer = json.loads(reply.ok.payload.to_bytes())
            except ValueError as e:
                raise SherError(f"{name}: the reply is not JSON: {e}") from None
            if not isinstance(answer, dict) or not isinstance(answer.get("ok"), bool):
                raise SherError(f"{name}: not a command reply: {str(answer)[:200]}")
            tick = answer.get("tick")
            if type(tick) is int:  # A reply of the loop: the states to wait on come after it.
                with self._lock:
                    self._applied_tick = tick
            if not answer["ok"]:
                raise CommandRefused(name, str(answer.get("error") or "no reason given"))
            return {k: v for k, v in answer.items() if k not in ("ok", "tick")}
        why = "the server stopped, or its control loop is stalled"
        if self.secure is not None:
            why += f", or its access control refuses commands from the {self.cert!r} certificate"
        raise ServerTimeout(
            self.endpoint,
            f"{name}: no reply from {self.endpoint} within {self.timeout:g} s ({why})",
        )

    def mode(self, mode: Mode) -> None:
        """Switch the input source: ``hold``, ``gizmo``, ``omni`` or ``trajectory``.

        Entering or leaving omni disengages teleoperation (engaging needs a clutch click).
        """
        self.call("mode", {"mode": mode})

    def estop(self, reason: str | None = None, *, by: str | None = None) -> None:
        """Emergency stop: every motion holds until :meth:`reset`.

        Args:
            reason: Why (shown on the page and recorded in the safety event).
            by: Who pressed it (a script's name).
        """
        self.call("estop", {"reason": reason, "by": by})

    def reset(self) -> None:
        """Leave E-STOP or HALT and hold where the tool is (mode ``hold``)."""
        self.call("reset")

    def ack(self) -> None:
        """Acknowledge latched alarms whose cause has cleared."""
        self.call("ack")

    def goal(self, p_eye_mm: npt.ArrayLike, dir: npt.ArrayLike | None = None) -> None:
        """Move the tip toward a goal (switches to gizmo mode); returns once applied.

        Args:
            p_eye_mm: Tip position, eye frame, mm (within 50 mm of the port).
            dir: Pointing direction, normalized by the server (default: keep the current).
        """
        self.call("goal", {"p_eye_mm": p_eye_mm, "dir": dir})

    def trajectory(
        self,
        path: str | None = None,
        *,
        points: npt.ArrayLike | Sequence[Point] | None = None,
        dir: npt.ArrayLike | None = None,
    ) -> int:
        """Follow a path: a built-in one, a JSON file on the server, or points given here.

        Args:
            path: ``line``, ``arc``, ``circle``, ``spiral``, or a ``.json`` file read by
                the server (a path on the server's host).
            points: Instead of ``path``: an (N, 3) array of tip positions (eye frame, mm),
                or wire-form points ``[{"p_eye_mm": [...], "dir": [...]}, ...]``.
            dir: With an array of points: one direction (3,) for all, or (N, 3); default
                the tip's current direction.

        Returns:
            The number of points the server will follow.
        """
        wire = None if points is None else _points_json(points, dir, self.state.tip.dir)
        return int(self.call("trajectory/start", {"path": path, "points": wire})["points"])

    def stop_trajectory(self) -> None:
        """Stop following the path and hold."""
        self.call("trajectory/stop")

    def scale(self, scale: float) -> None:
        """Set the Omni-to-eye motion scale (0.01 to 1)."""
        self.call("scale", {"scale": scale})

    def max_speed(self, max_speed_mm_s: float) -> None:
        """Set the goal's speed cap, mm/s (0.05 to 50)."""
        self.call("max_speed", {"max_speed_mm_s": max_speed_mm_s})

    def eye_motion(self, motion: str, *, keep_policy: bool = False) -> str | None:
        """Start the patient's scripted eye motion (still, drift, oscillation, saccade,
        scripted) from now. Under the registered RCM policy a moving eye switches it to
        tracked, unless ``keep_policy``; returns the server's note when it did."""
        return self.call("eye/motion", {"motion": motion, "keep_policy": keep_policy or None}).get(
            "note"
        )

    def rcm_policy(self, policy: str) -> None:
        """Switch the RCM policy (registered, adaptive, tracked) live."""
        self.call("rcm/policy", {"policy": policy})

    def task_start(self, fixture: bool | None = None) -> str:
        """Start (or restart) the vessel task's score; the vessel's name."""
        return str(self.call("task/start", {"fixture": fixture})["vessel"])

    def task_stop(self) -> dict:
        """Stop scoring; the final score (``VesselTask.summary``)."""
        reply = dict(self.call("task/stop"))
        reply.pop("ok", None)
        return reply

    def task_fixture(self, on: bool) -> None:
        """Switch the vessel task's guidance fixture."""
        self.call("task/fixture", {"on": on})

    def record_start(self, path: str | None = None) -> str:
        """Start recording poses, state and events to an MCAP file on the server's host.

        Args:
            path: A ``.mcap`` path on the server's host, never overwritten (default:
                ``recordings/sher-<date>-<time>.mcap`` under the server's directory).

        Returns:
            The file's path as the server names it.
        """
        return str(self.call("record/start", {"path": path})["path"])

    def record_stop(self) -> str:
        """Stop recording; the file's path. The server finishes the file just after."""
        return str(self.call("record/stop")["path"])

    def switch_input(self, session: str | None = None) -> str | None:
        """Lock the Omni input onto another bridge's stream (teleop disengages).

        Args:
            session: The bridge session to lock onto (``input.session`` of the state names
                the locked one, the ``foreign_stream`` warning the others; ``"-"`` is the
                session-less stream). None releases the lock: the next stream to appear
                locks.

        Returns:
            The locked session as the server names it (None when released).
        """
        locked = self.call("input/switch", {"session": session}).get("session")
        return None if locked is None else str(locked)

    def engage(self) -> bool:
        """Ask the locked bridge's scripted device (sim, replay) for a clutch click.

        Omni mode only; refused (:class:`CommandRefused`) for a real Omni, whose clutch is
        the hand's. The click engages teleoperation a few ticks later.

        Returns:
            Whether teleoperation was engaged already.
        """
        return bool(self.call("input/engage").get("engaged"))

    @contextmanager
    def record(self, path: str | None = None) -> Iterator[str]:
        """Record for the duration of a ``with`` block; yields the file's path.

        The recording stops when the block ends, also on an exception.
        """
        actual = self.record_start(path)
        try:
            yield actual
        except BaseException:
            try:
                self.record_stop()
            except SherError as e:
                log.warning("stopping the recording %s failed: %s", actual, e)
            raise
        self.record_stop()


__all__ = ["COMMAND_METHODS", "CommandMethods", "Mode", "Point"]
