"""The Omni stream's wire format, between the haptics bridge and the server.

Both sides import this module (through :mod:`server.protocol`), so the key names, the schema
version and the JSON layout live in one place; it imports the standard library only.
Payloads are compact UTF-8 JSON objects:

* ``<prefix>/omni/pose`` (bridge -> server, 1 kHz)::

    {"v": 1, "seq": 42, "t_ns": 123456789, "p_m": [x, y, z],
     "q_wxyz": [w, x, y, z], "buttons": {"clutch": false, "grip": false}}

* ``<prefix>/omni/force`` (server -> bridge)::

    {"v": 1, "seq": 7, "f_N": [fx, fy, fz], "engaged": true}

* liveliness tokens ``<prefix>/omni/alive`` (bridge) and
  ``<prefix>/server/alive`` (server).

The decoders here check the schema only (JSON, version, field names, types,
shapes, finiteness). Range checks that depend on the device or on the stream
history (workspace, unit quaternion, sequence, jumps) belong to the receiver,
see ``server.teleop.validation``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

PROTOCOL_VERSION = 1
"""Schema version carried in the ``v`` field of every payload."""

DEFAULT_PREFIX = "sher"
"""Default key prefix."""

DEFAULT_CONNECT = "tcp/127.0.0.1:7447"
"""Default Zenoh endpoint the bridge connects to (the server listens there)."""

MAX_PAYLOAD_BYTES = 1024
"""Payloads larger than this are refused before parsing (a pose is ~170 bytes)."""

MCAP_POSE_TOPIC = "/sher/omni/pose"
"""MCAP topic under which the server records pose payloads (default prefix)."""

MAX_UINT = 1 << 63
"""Sequence numbers and timestamps are below this (a 64-bit signed integer's range)."""

_KEY_FORBIDDEN = set("*$?#")

_NUMBER: dict[str, Any] = {"type": "number"}
POSE_JSON_SCHEMA: dict[str, Any] = {
    "title": "Pose",
    "description": "One <prefix>/omni/pose payload (bridge -> server), device frame, SI units.",
    "type": "object",
    "properties": {
        "v": {"type": "integer", "const": PROTOCOL_VERSION},
        "seq": {"type": "integer", "minimum": 0, "description": "per bridge process"},
        "t_ns": {"type": "integer", "minimum": 0, "description": "sender's monotonic_ns"},
        "p_m": {"type": "array", "items": _NUMBER, "minItems": 3, "maxItems": 3},
        "q_wxyz": {"type": "array", "items": _NUMBER, "minItems": 4, "maxItems": 4},
        "buttons": {
            "type": "object",
            "properties": {"clutch": {"type": "boolean"}, "grip": {"type": "boolean"}},
            "required": ["clutch", "grip"],
            "additionalProperties": False,
        },
    },
    "required": ["v", "seq", "t_ns", "p_m", "q_wxyz", "buttons"],
    "additionalProperties": False,
}
"""JSON Schema of the pose payload (what :func:`decode_pose` accepts, less finiteness,
which JSON itself guarantees); the recordings' ``/sher/omni/pose`` channel carries it."""


class PayloadFault(StrEnum):
    """Why a payload failed schema decoding."""

    MALFORMED = "malformed"
    """Not UTF-8 JSON, not an object, or too large."""
    BAD_VERSION = "bad_version"
    """Missing or unsupported ``v``."""
    MISSING_FIELD = "missing_field"
    """A required field is absent."""
    UNEXPECTED_FIELD = "unexpected_field"
    """A field the schema does not define is present."""
    WRONG_TYPE = "wrong_type"
    """A field has the wrong JSON type or shape."""
    NON_FINITE = "non_finite"
    """A number is NaN or infinite."""


class PayloadError(ValueError):
    """A payload does not follow the wire schema.

    Attributes:
        fault: Which rule was broken.
        detail: Human-readable description naming the field.
    """

    def __init__(self, fault: PayloadFault, detail: str) -> None:
        super().__init__(f"{fault.value}: {detail}")
        self.fault = fault
        self.detail = detail


@dataclass(frozen=True)
class Keys:
    """Zenoh key expressions for one key prefix.

    Attributes:
        prefix: Key prefix, default ``"sher"``. Must be a plain key (no
            wildcards) without leading or trailing ``/``.
    """

    prefix: str = DEFAULT_PREFIX

    def __post_init__(self) -> None:
        p = self.prefix
        if not p or p.startswith("/") or p.endswith("/") or "//" in p:
            raise ValueError(f"invalid key prefix {p!r}: use e.g. 'sher' or 'lab/sher'")
        if _KEY_FORBIDDEN & set(p):
            raise ValueError(f"invalid key prefix {p!r}: wildcards and '$?#' are not allowed")

    @property
    def pose(self) -> str:
        """Pose stream, bridge -> server."""
        return f"{self.prefix}/omni/pose"

    @property
    def force(self) -> str:
        """Force feedback, server -> bridge."""
        return f"{self.prefix}/omni/force"

    @property
    def bridge_alive(self) -> str:
        """Liveliness token of the bridge."""
        return f"{self.prefix}/omni/alive"

    @property
    def server_alive(self) -> str:
        """Liveliness token of the server."""
        return f"{self.prefix}/server/alive"

    @property
    def state(self) -> str:
        """Telemetry, server -> everyone, 100 Hz."""
        return f"{self.prefix}/state"

    def cmd(self, name: str) -> str:
        """One command's queryable, e.g. ``sher/cmd/goal``."""
        return f"{self.prefix}/cmd/{name}"

    @property
    def cmd_all(self) -> str:
        """Every command's queryable (what the server declares)."""
        return f"{self.prefix}/cmd/**"

    @property
    def bus_stats(self) -> str:
        """The server bus's counters (diagnostics)."""
        return f"{self.prefix}/bus/stats"

    @property
    def mcap_pose_topic(self) -> str:
        """MCAP topic of recorded pose payloads."""
        return f"/{self.pose}"


@dataclass(frozen=True)
class PoseMessage:
    """One decoded ``omni/pose`` payload (schema-valid, not range-checked).

    Attributes:
        seq: Sequence number, strictly increasing per bridge process.
        t_ns: Sender's ``time.monotonic_ns()`` when the pose was read.
        p_m: Stylus position in the device frame, metres.
        q_wxyz: Stylus orientation in the device frame, unit quaternion wxyz.
        clutch: Clutch button held.
        grip: Grip button held.
    """

    seq: int
    t_ns: int
    p_m: tuple[float, float, float]
    q_wxyz: tuple[float, float, float, float]
    clutch: bool
    grip: bool


@dataclass(frozen=True)
class ForceMessage:
    """One decoded ``omni/force`` payload.

    Attributes:
        seq: Sequence number, strictly increasing per server process.
        f_N: Force to render, device frame, newtons.
        engaged: Whether the server's teleoperation is engaged.
    """

    seq: int
    f_N: tuple[float, float, float]
    engaged: bool


def _dumps(obj: dict[str, Any]) -> bytes:
    # allow_nan=False: a sender never puts NaN/inf on the wire.
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()


def _floats(values: Iterable[float], n: int, name: str) -> list[float]:
    out = [float(v) for v in values]
    if len(out) != n:
        raise ValueError(f"{name} needs {n} values, got {len(out)}")
    if not all(math.isfinite(v) for v in out):
        raise ValueError(f"{name} must be finite, got {out}")
    return out


def encode_pose(
    *,
    seq: int,
    t_ns: int,
    p_m: Iterable[float],
    q_wxyz: Iterable[float],
    clutch: bool,
    grip: bool,
) -> bytes:
    """Serialize a pose payload.

    Raises:
        ValueError: If a vector has the wrong length or a non-finite value.
    """
    return _dumps(
        {
            "v": PROTOCOL_VERSION,
            "seq": int(seq),
            "t_ns": int(t_ns),
            "p_m": _floats(p_m, 3, "p_m"),
            "q_wxyz": _floats(q_wxyz, 4, "q_wxyz"),
            "buttons": {"clutch": bool(clutch), "grip": bool(grip)},
        }
    )


def encode_force(*, seq: int, f_N: Iterable[float], engaged: bool) -> bytes:
    """Serialize a force payload.

    Raises:
        ValueError: If ``f_N`` has the wrong length or a non-finite value.
    """
    return _dumps(
        {"v": PROTOCOL_VERSION, "seq": int(seq), "f_N": _floats(f_N, 3, "f_N"), "engaged": engaged}
    )


def _load_object(payload: bytes | bytearray | memoryview | str) -> dict[str, Any]:
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise PayloadError(
            PayloadFault.MALFORMED, f"payload of {len(payload)} bytes > {MAX_PAYLOAD_BYTES}"
        )
    try:
        text = payload if isinstance(payload, str) else bytes(payload).decode("utf-8")
        obj = json.loads(text)
    except (ValueError, RecursionError) as e:  # JSONDecodeError, UnicodeDecodeError, int digits
        raise PayloadError(PayloadFault.MALFORMED, f"not JSON: {e}") from None
    if not isinstance(obj, dict):
        raise PayloadError(
            PayloadFault.MALFORMED, f"expected a JSON object, got {type(obj).__name__}"
        )
    if "v" not in obj:
        raise PayloadError(PayloadFault.BAD_VERSION, "missing schema version 'v'")
    v = obj["v"]
    if type(v) is not int or v != PROTOCOL_VERSION:
        raise PayloadError(
            PayloadFault.BAD_VERSION, f"v={v!r}, this end speaks v={PROTOCOL_VERSION}"
        )
    return obj


def _check_fields(obj: dict[str, Any], fields: set[str], where: str) -> None:
    missing = fields - obj.keys()
    if missing:
        raise PayloadError(PayloadFault.MISSING_FIELD, f"{where} lacks {sorted(missing)}")
    extra = obj.keys() - fields
    if extra:
        raise PayloadError(PayloadFault.UNEXPECTED_FIELD, f"{where} has unknown {sorted(extra)}")


def _get_uint(obj: dict[str, Any], name: str) -> int:
    value = obj[name]
    # bool is an int subclass in Python: refuse it explicitly.
    if type(value) is not int or not 0 <= value < MAX_UINT:
        raise PayloadError(PayloadFault.WRONG_TYPE, f"{name} must be an integer in [0, 2^63)")
    return value


def _get_bool(obj: dict[str, Any], name: str) -> bool:
    value = obj[name]
    if type(value) is not bool:
        raise PayloadError(PayloadFault.WRONG_TYPE, f"{name} must be true or false")
    return value


def _get_vector(obj: dict[str, Any], name: str, n: int) -> tuple[float, ...]:
    value = obj[name]
    if not isinstance(value, list) or len(value) != n:
        raise PayloadError(PayloadFault.WRONG_TYPE, f"{name} must be a list of {n} numbers")
    if not all(type(x) in (int, float) for x in value):
        raise PayloadError(PayloadFault.WRONG_TYPE, f"{name} must hold numbers only")
    try:
        out = tuple(float(x) for x in value)
    except OverflowError:
        raise PayloadError(PayloadFault.NON_FINITE, f"{name} has a number out of range") from None
    if not all(math.isfinite(x) for x in out):
        raise PayloadError(PayloadFault.NON_FINITE, f"{name} has NaN or infinity: {list(out)}")
    return out


_POSE_FIELDS = {"v", "seq", "t_ns", "p_m", "q_wxyz", "buttons"}
_BUTTON_FIELDS = {"clutch", "grip"}
_FORCE_FIELDS = {"v", "seq", "f_N", "engaged"}


def decode_pose(payload: bytes | bytearray | memoryview | str) -> PoseMessage:
    """Parse and schema-check a pose payload.

    Raises:
        PayloadError: If the payload does not follow the schema.
    """
    obj = _load_object(payload)
    _check_fields(obj, _POSE_FIELDS, "pose")
    buttons = obj["buttons"]
    if not isinstance(buttons, dict):
        raise PayloadError(PayloadFault.WRONG_TYPE, "buttons must be an object")
    _check_fields(buttons, _BUTTON_FIELDS, "buttons")
    p = _get_vector(obj, "p_m", 3)
    q = _get_vector(obj, "q_wxyz", 4)
    return PoseMessage(
        seq=_get_uint(obj, "seq"),
        t_ns=_get_uint(obj, "t_ns"),
        p_m=(p[0], p[1], p[2]),
        q_wxyz=(q[0], q[1], q[2], q[3]),
        clutch=_get_bool(buttons, "clutch"),
        grip=_get_bool(buttons, "grip"),
    )


def decode_force(payload: bytes | bytearray | memoryview | str) -> ForceMessage:
    """Parse and schema-check a force payload.

    Raises:
        PayloadError: If the payload does not follow the schema.
    """
    obj = _load_object(payload)
    _check_fields(obj, _FORCE_FIELDS, "force")
    f = _get_vector(obj, "f_N", 3)
    return ForceMessage(
        seq=_get_uint(obj, "seq"), f_N=(f[0], f[1], f[2]), engaged=_get_bool(obj, "engaged")
    )
