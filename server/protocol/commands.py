"""The command registry's schema half: every command's name, arguments and ranges, once.

A command is a Zenoh query on ``<prefix>/cmd/<name>`` whose payload is a JSON object of
arguments; the reply is ``{"ok": true, ...}`` or ``{"ok": false, "error": "..."}``. The
server validates every query here (:func:`parse_command`) before its control loop applies it;
the web UI builds its controls from the same ranges and the client library its methods from
the same names. Validation is total: any payload gives parsed arguments or a
:class:`CommandError` with a message, never another exception.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

MODES: tuple[str, ...] = ("hold", "gizmo", "omni", "trajectory")
PATH_NAMES: tuple[str, ...] = ("line", "arc", "circle", "spiral")
EYE_MOTIONS: tuple[str, ...] = ("still", "drift", "oscillation", "saccade", "scripted")
"""Patient motions (server/plant/patient.py): none, a slow drift, a small oscillation, one
saccade-like step, or the three together (the eye-motion evaluation's program)."""
RCM_POLICIES: tuple[str, ...] = ("registered", "adaptive", "tracked")
"""Where the RCM goes and where the loop believes the eye is (server/control/rcm_policy.py)."""
MAX_SPEED_RANGE_MM_S: tuple[float, float] = (0.05, 50.0)
MOTION_SCALE_RANGE: tuple[float, float] = (0.01, 1.0)
GOAL_RANGE_MM = 50.0
"""A goal's coordinates are within this of the port (a typo guard; shaping clamps the rest)."""
MAX_COMMAND_BYTES = 1 << 20
"""Command payloads larger than this are refused before parsing (inline trajectories)."""
MAX_POINTS = 20_000
"""Inline trajectory points per command (1 m of path at 0.05 mm spacing)."""
MAX_TEXT = 200
"""Characters in a free-text argument (an E-STOP reason, a file name)."""


class CommandError(ValueError):
    """A command that is unknown or whose arguments do not fit its schema."""


Parser = Callable[[Any, str], Any]


def _finite(x: Any, name: str) -> float:
    if hasattr(x, "item") and getattr(x, "shape", None) == ():
        x = x.item()  # A numpy scalar from an in-process caller.
    if isinstance(x, bool) or not isinstance(x, int | float):
        raise CommandError(f"{name} must be a number, got {_show(x)}")
    try:
        v = float(x)
    except OverflowError:
        raise CommandError(f"{name} is out of range") from None
    if not math.isfinite(v):
        raise CommandError(f"{name} must be finite, got {v}")
    return v


def _show(x: Any) -> str:
    text = repr(x) if not isinstance(x, int) or x.bit_length() < 64 else "a huge integer"
    return text if len(text) <= 60 else text[:57] + "..."


def number(lo: float, hi: float) -> Parser:
    def parse(x: Any, name: str) -> float:
        v = _finite(x, name)
        if not lo <= v <= hi:
            raise CommandError(f"{name} must be in [{lo:g}, {hi:g}], got {v:g}")
        return v

    return parse


def vector3(*, bound: float | None = None, unit: bool = False) -> Parser:
    def parse(x: Any, name: str) -> tuple[float, float, float]:
        if hasattr(x, "tolist") and getattr(x, "ndim", None) == 1:
            x = x.tolist()  # A numpy array from an in-process caller.
        if not isinstance(x, list | tuple) or len(x) != 3:
            raise CommandError(f"{name} must be 3 numbers, got {_show(x)}")
        a, b, c = (_finite(v, name) for v in x)
        if bound is not None and max(abs(a), abs(b), abs(c)) > bound:
            raise CommandError(f"{name} must be within {bound:g} of the origin")
        if unit:
            n = math.sqrt(a * a + b * b + c * c)
            if n < 1e-9:
                raise CommandError(f"{name} must be non-zero")
            a, b, c = a / n, b / n, c / n
        return (a, b, c)

    return parse


def text(*, choices: tuple[str, ...] = (), suffix: str = "") -> Parser:
    def parse(x: Any, name: str) -> str:
        if not isinstance(x, str) or not x or len(x) > MAX_TEXT or "\x00" in x:
            raise CommandError(f"{name} must be a non-empty string of ≤ {MAX_TEXT} characters")
        if choices and x not in choices and not (suffix and x.endswith(suffix)):
            alt = f" or a {suffix} file" if suffix else ""
            raise CommandError(f"{name} must be one of {', '.join(choices)}{alt}, got {_show(x)}")
        if suffix and not choices and not x.endswith(suffix):
            raise CommandError(f"{name} must end in {suffix}, got {_show(x)}")
        return x

    return parse


def flag(x: Any, name: str) -> bool:
    if not isinstance(x, bool):
        raise CommandError(f"{name} must be true or false, got {_show(x)}")
    return x


def points(x: Any, name: str) -> tuple[tuple[tuple[float, ...], tuple[float, ...]], ...]:
    """``[{"p_eye_mm": [x, y, z], "dir": [dx, dy, dz]}, ...]`` → ((p_mm, unit dir), ...)."""
    if not isinstance(x, list) or not x:
        raise CommandError(f"{name} must be a non-empty array of points")
    if len(x) > MAX_POINTS:
        raise CommandError(f"{name} has {len(x)} points > {MAX_POINTS}")
    p_parse, d_parse = vector3(bound=GOAL_RANGE_MM), vector3(unit=True)
    out = []
    for i, item in enumerate(x):
        if not isinstance(item, dict) or set(item) != {"p_eye_mm", "dir"}:
            raise CommandError(f'{name}[{i}] must be {{"p_eye_mm": [..], "dir": [..]}}')
        p = p_parse(item["p_eye_mm"], f"{name}[{i}].p_eye_mm")
        out.append((p, d_parse(item["dir"], f"{name}[{i}].dir")))
    return tuple(out)


SESSION_PATTERN = "^[0-9a-f]{8,64}$"
"""A bridge session id (``server.protocol.omni.SESSION_PATTERN``; this module imports no
other); ``"-"`` names the session-less (v1/v2) stream."""
_SESSION_RE = re.compile(SESSION_PATTERN)


def session_id(x: Any, name: str) -> str:
    """A bridge session id, or ``"-"`` for the session-less stream (returned as ``""``)."""
    if x == "-":
        return ""
    if not isinstance(x, str) or _SESSION_RE.fullmatch(x) is None:
        raise CommandError(f"{name} must be a session id (8-64 hex digits) or '-', got {_show(x)}")
    return x


@dataclass(frozen=True)
class Arg:
    """One argument: its parser, whether it may be left out, and what it means."""

    parse: Parser
    doc: str
    optional: bool = False


@dataclass(frozen=True)
class CommandSpec:
    """One command of the registry.

    Attributes:
        name: The wire name, the key under ``<prefix>/cmd/``.
        args: Argument name → :class:`Arg`.
        doc: One line for the docs and ``--help``.
        moves: Whether it can start motion (refused during E-STOP).
        one_of: Groups of arguments of which exactly one must be given.
        fail_safe: Never refused for its arguments (the E-STOP): arguments that do not fit
            are dropped, the command runs without them and its reply says what was dropped
            (:func:`parse_fail_safe`). Every argument of such a command is optional.
    """

    name: str
    args: dict[str, Arg] = field(default_factory=dict)
    doc: str = ""
    moves: bool = False
    one_of: tuple[str, ...] = ()
    fail_safe: bool = False

    def __post_init__(self) -> None:
        if self.fail_safe and (self.moves or not all(a.optional for a in self.args.values())):
            raise ValueError(f"{self.name}: a fail-safe command moves nothing, needs no argument")


REGISTRY: dict[str, CommandSpec] = {
    s.name: s
    for s in (
        CommandSpec(
            "mode",
            {"mode": Arg(text(choices=MODES), f"one of {', '.join(MODES)}")},
            "switch the input source",
            moves=True,
        ),
        CommandSpec(
            "estop",
            {
                "reason": Arg(text(), "why (shown on the page and in the event)", optional=True),
                "by": Arg(text(), "who pressed it (a page role, a script name)", optional=True),
            },
            "emergency stop: hold still until reset (never refused for its arguments)",
            fail_safe=True,
        ),
        CommandSpec("reset", doc="leave E-STOP and hold where the tool is"),
        CommandSpec("ack", doc="acknowledge latched alarms whose cause has cleared"),
        CommandSpec(
            "goal",
            {
                "p_eye_mm": Arg(vector3(bound=GOAL_RANGE_MM), "tip position, eye frame, mm"),
                "dir": Arg(vector3(unit=True), "pointing direction (kept if left out)", True),
            },
            "a numeric or gizmo goal (switches to gizmo mode)",
            moves=True,
        ),
        CommandSpec(
            "trajectory/start",
            {
                "path": Arg(text(choices=PATH_NAMES, suffix=".json"), "a named path or file", True),
                "points": Arg(points, "inline points", optional=True),
            },
            "follow a path (a built-in one, a JSON file on the server, or inline points)",
            moves=True,
            one_of=("path", "points"),
        ),
        CommandSpec("trajectory/stop", doc="stop following the path and hold"),
        CommandSpec(
            "scale",
            {"scale": Arg(number(*MOTION_SCALE_RANGE), "Omni motion scale")},
            "Omni-to-eye motion scale",
        ),
        CommandSpec(
            "max_speed",
            {"max_speed_mm_s": Arg(number(*MAX_SPEED_RANGE_MM_S), "tip speed cap, mm/s")},
            "the goal's speed cap",
        ),
        CommandSpec(
            "record/start",
            {"path": Arg(text(suffix=".mcap"), "MCAP file (default: a timestamped one)", True)},
            "record poses, state and events to MCAP",
        ),
        CommandSpec("record/stop", doc="stop recording"),
        CommandSpec(
            "input/switch",
            {
                "session": Arg(
                    session_id,
                    "the bridge session to lock onto (left out: release the lock, the next "
                    "stream to appear locks)",
                    optional=True,
                )
            },
            "lock the Omni input onto another bridge's stream (teleop disengages)",
        ),
        CommandSpec(
            "input/engage",
            doc="ask the locked bridge's scripted device (sim, replay) for a clutch click, "
            "in omni mode (a real Omni's clutch is the hand's)",
            moves=True,
        ),
        CommandSpec(
            "eye/motion",
            {
                "motion": Arg(text(choices=EYE_MOTIONS), f"one of {', '.join(EYE_MOTIONS)}"),
                "keep_policy": Arg(
                    flag,
                    "keep the registered RCM policy while the eye moves (an experiment's "
                    "choice: it presses the sclera); left out, a moving eye switches it to "
                    "tracked",
                    optional=True,
                ),
            },
            "start the patient's scripted eye motion (from now; still stops it); under the "
            "registered RCM policy a moving eye switches it to tracked, unless keep_policy",
        ),
        CommandSpec(
            "rcm/policy",
            {"policy": Arg(text(choices=RCM_POLICIES), f"one of {', '.join(RCM_POLICIES)}")},
            "switch the RCM policy live (targets move at a bounded rate)",
        ),
        CommandSpec(
            "task/start",
            {"fixture": Arg(flag, "guidance fixture on (kept if left out)", optional=True)},
            "start (or restart) the vessel-following task's score",
        ),
        CommandSpec("task/stop", doc="stop scoring the vessel task (the score stays shown)"),
        CommandSpec(
            "task/fixture",
            {"on": Arg(flag, "pull the goal toward the vessel's centreline")},
            "switch the vessel task's guidance fixture",
        ),
    )
}


def parse_args(payload: bytes | bytearray | memoryview | str | None) -> dict[str, Any]:
    """A query payload → its JSON object of arguments (empty payload: ``{}``).

    Raises:
        CommandError: If it is too large, not UTF-8 JSON, too deep, or not an object.
    """
    if payload is None or len(payload) == 0:
        return {}
    if len(payload) > MAX_COMMAND_BYTES:
        raise CommandError(f"payload of {len(payload)} bytes > {MAX_COMMAND_BYTES}")
    try:
        raw = payload if isinstance(payload, str) else bytes(payload).decode("utf-8")
        if not raw.strip():
            return {}
        obj = json.loads(raw)
    except (ValueError, RecursionError) as e:  # Decode errors, digit limits, deep nesting.
        raise CommandError(f"arguments are not JSON: {str(e)[:100]}") from None
    if not isinstance(obj, dict):
        raise CommandError(f"arguments must be a JSON object, got {type(obj).__name__}")
    return obj


def parse_command(name: Any, args: Any) -> dict[str, Any]:
    """Check ``args`` against command ``name``'s schema; the parsed arguments.

    Missing optional arguments are ``None``. Raises:
        CommandError: If the command is unknown or an argument is missing, extra or bad.
    """
    spec = REGISTRY.get(name) if isinstance(name, str) else None
    if spec is None:
        raise CommandError(f"unknown command {_show(name)}: one of {', '.join(REGISTRY)}")
    if not isinstance(args, dict):
        raise CommandError("arguments must be a JSON object")
    extra = [k for k in args if k not in spec.args]
    if extra:
        raise CommandError(f"{name}: unknown argument(s) {', '.join(map(_show, extra))}")
    out: dict[str, Any] = {}
    for key, arg in spec.args.items():
        value = args.get(key)
        if value is None:
            if not arg.optional:
                raise CommandError(f"{name}: missing argument {key!r} ({arg.doc})")
            out[key] = None
            continue
        try:
            out[key] = arg.parse(value, key)
        except CommandError:
            raise
        except Exception as e:  # A parser bug must still be an answer, not a crash.
            raise CommandError(f"{name}: bad {key}: {type(e).__name__}") from None
    if spec.one_of and sum(out[k] is not None for k in spec.one_of) != 1:
        raise CommandError(f"{name}: give exactly one of {', '.join(spec.one_of)}")
    return out


MAX_DROPPED_SHOWN = 3
"""Reasons a fail-safe command's reply lists (a hostile payload can have hundreds)."""


def parse_fail_safe(name: str, args: Any) -> tuple[dict[str, Any], str]:
    """A fail-safe command's arguments: each one that fits its schema, and what was dropped.

    Whatever ``args`` is (not an object, unknown keys, bad values), this returns the
    arguments that fit (the others ``None``) and ``""`` or a short account of the rest:
    an E-STOP must stop the robot even when its sender got the arguments wrong.
    """
    spec = REGISTRY[name]
    if not spec.fail_safe:
        raise ValueError(f"{name} is not a fail-safe command")
    out: dict[str, Any] = dict.fromkeys(spec.args)
    if not isinstance(args, dict):
        return out, f"arguments must be a JSON object, got {type(args).__name__}"
    dropped: list[str] = []
    for key, value in args.items():
        arg = spec.args.get(key) if isinstance(key, str) else None
        if arg is None:
            dropped.append(f"unknown argument {_show(key)}")
        elif value is not None:
            try:
                out[key] = arg.parse(value, key)
            except CommandError as e:
                dropped.append(str(e))
            except Exception as e:  # A parser bug drops the argument, never the stop.
                dropped.append(f"bad {key}: {type(e).__name__}")
    shown = "; ".join(dropped[:MAX_DROPPED_SHOWN])
    more = len(dropped) - MAX_DROPPED_SHOWN
    return out, shown + (f"; and {more} more" if more > 0 else "")


__all__ = [
    "EYE_MOTIONS",
    "GOAL_RANGE_MM",
    "MAX_COMMAND_BYTES",
    "MAX_SPEED_RANGE_MM_S",
    "MODES",
    "MOTION_SCALE_RANGE",
    "PATH_NAMES",
    "RCM_POLICIES",
    "REGISTRY",
    "Arg",
    "CommandError",
    "CommandSpec",
    "parse_args",
    "parse_command",
    "parse_fail_safe",
]
