"""The Omni stream's wire format, between the haptics bridge and the server.

Both sides import this module (through :mod:`server.protocol`), so the key names (in
:mod:`server.protocol.keys`, re-exported here), the schema version and the JSON layout live
in one place; it imports the standard library only.
Payloads are compact UTF-8 JSON objects:

* ``<prefix>/omni/pose`` (bridge -> server, 1 kHz)::

    {"v": 3, "session": "9c1e4f0a2b7d3e61", "seq": 42, "t_ns": 123456789,
     "p_m": [x, y, z], "q_wxyz": [w, x, y, z], "buttons": {"clutch": false, "grip": false},
     "force_seq": 7}

  Schema v3 adds ``session``: a random id the bridge draws at start and also puts in its
  liveliness token, so the server can lock onto one input stream. v2 added ``force_seq``:
  the newest force ``seq`` the bridge has received (``null`` before the first), so the
  server can time the round trip. v1 and v2 poses (session-less) are still decoded; they
  form one anonymous stream (see ``server.control.input_stream``).

* ``<prefix>/omni/force`` (server -> bridge)::

    {"v": 1, "seq": 7, "f_N": [fx, fy, fz], "engaged": true}

* liveliness tokens ``<prefix>/omni/alive/<session>`` (bridge; a v1/v2 bridge declares
  ``<prefix>/omni/alive``) and ``<prefix>/server/alive`` (server).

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

import msgspec

from server.protocol.commands import SESSION_PATTERN
from server.protocol.keys import (
    DEFAULT_CONNECT,
    DEFAULT_PREFIX,
    SCRIPTED,
    Keys,
    is_session,
    new_session,
)

# The key expressions and session ids moved to `keys`; importers of this module still find
# them.
__all__ = [
    "DEFAULT_CONNECT",
    "DEFAULT_PREFIX",
    "MAX_PAYLOAD_BYTES",
    "MAX_UINT",
    "MCAP_POSE_TOPIC",
    "POSE_JSON_SCHEMA",
    "POSE_VERSION",
    "POSE_VERSIONS",
    "PROTOCOL_VERSION",
    "SCRIPTED",
    "SESSION_PATTERN",
    "ForceMessage",
    "Keys",
    "PayloadError",
    "PayloadFault",
    "PoseMessage",
    "decode_force",
    "decode_pose",
    "encode_force",
    "encode_pose",
    "is_session",
    "new_session",
    "pose_session",
]

PROTOCOL_VERSION = 1
"""Schema version of force payloads (the ``v`` field)."""

POSE_VERSION = 3
"""Schema version the bridge writes in pose payloads (v3: ``session``; v2: ``force_seq``)."""

POSE_VERSIONS = (1, 2, 3)
"""Pose schema versions the server decodes."""

MAX_PAYLOAD_BYTES = 1024
"""Payloads larger than this are refused before parsing (a pose is ~170 bytes)."""

MCAP_POSE_TOPIC = "/sher/omni/pose"
"""MCAP topic under which the server records pose payloads (default prefix)."""

MAX_UINT = 1 << 63
"""Sequence numbers and timestamps are below this (a 64-bit signed integer's range)."""

_NUMBER: dict[str, Any] = {"type": "number"}
POSE_JSON_SCHEMA: dict[str, Any] = {
    "title": "Pose",
    "description": "One <prefix>/omni/pose payload (bridge -> server), device frame, SI units.",
    "type": "object",
    "properties": {
        "v": {"type": "integer", "enum": list(POSE_VERSIONS)},
        "session": {
            "type": "string",
            "pattern": SESSION_PATTERN,
            "description": "v3: the bridge's random session id (also in its liveliness key)",
        },
        "seq": {"type": "integer", "minimum": 0, "description": "per bridge process"},
        "force_seq": {
            "type": ["integer", "null"],
            "minimum": 0,
            "description": "v2: the newest force seq the bridge had received (round trip)",
        },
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
class PoseMessage:
    """One decoded ``omni/pose`` payload (schema-valid, not range-checked).

    Attributes:
        seq: Sequence number, strictly increasing per bridge process.
        t_ns: Sender's ``time.monotonic_ns()`` when the pose was read.
        p_m: Stylus position in the device frame, metres.
        q_wxyz: Stylus orientation in the device frame, unit quaternion wxyz.
        clutch: Clutch button held.
        grip: Grip button held.
        v: Schema version of the payload (1, 2 or 3).
        force_seq: (v2, v3) the newest force ``seq`` the sender had received, None before
            the first (and always in v1).
        session: (v3) the sender's session id; None for a session-less (v1, v2) pose.
    """

    seq: int
    t_ns: int
    p_m: tuple[float, float, float]
    q_wxyz: tuple[float, float, float, float]
    clutch: bool
    grip: bool
    v: int = 1
    force_seq: int | None = None
    session: str | None = None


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
    force_seq: int | None = None,
    session: str | None = None,
    version: int | None = None,
) -> bytes:
    """Serialize a pose payload: v3 with a ``session``, v2 (session-less) without one;
    ``version=1`` writes the oldest schema, without ``force_seq``.

    Raises:
        ValueError: If a vector has the wrong length or a non-finite value, or the session
            does not fit the version.
    """
    if version is None:
        version = POSE_VERSION if session is not None else 2
    if (version >= 3) != (session is not None):
        raise ValueError(f"pose v{version} {'needs' if version >= 3 else 'has no'} a session")
    if session is not None and not is_session(session):
        raise ValueError(f"not a session id: {session!r}")
    p = _floats(p_m, 3, "p_m")
    q = _floats(q_wxyz, 4, "q_wxyz")
    return _ENCODER.encode(
        _Pose(
            v=int(version),
            seq=int(seq),
            t_ns=int(t_ns),
            p_m=(p[0], p[1], p[2]),
            q_wxyz=(q[0], q[1], q[2], q[3]),
            buttons=_Buttons(clutch=bool(clutch), grip=bool(grip)),
            force_seq=(None if force_seq is None else int(force_seq))
            if version >= 2
            else msgspec.UNSET,
            session=msgspec.UNSET if session is None else session,
        )
    )


def encode_force(*, seq: int, f_N: Iterable[float], engaged: bool) -> bytes:
    """Serialize a force payload.

    Raises:
        ValueError: If ``f_N`` has the wrong length or a non-finite value.
    """
    f = _floats(f_N, 3, "f_N")
    return _ENCODER.encode(
        _Force(v=PROTOCOL_VERSION, seq=int(seq), f_N=(f[0], f[1], f[2]), engaged=bool(engaged))
    )


class _Buttons(msgspec.Struct, forbid_unknown_fields=True):
    clutch: bool
    grip: bool


class _Pose(msgspec.Struct, forbid_unknown_fields=True):
    v: int
    seq: int
    t_ns: int
    p_m: tuple[float, float, float]
    q_wxyz: tuple[float, float, float, float]
    buttons: _Buttons
    force_seq: int | msgspec.UnsetType | None = msgspec.UNSET
    session: str | msgspec.UnsetType = msgspec.UNSET


class _SessionOnly(msgspec.Struct):
    session: str | None = None


class _Force(msgspec.Struct, forbid_unknown_fields=True):
    v: int
    seq: int
    f_N: tuple[float, float, float]
    engaged: bool


_ENCODER = msgspec.json.Encoder()
"""Encodes the payload structs (unset fields left out; the finite check is ``_floats``'s)."""
_POSE_DECODER = msgspec.json.Decoder(_Pose)
_FORCE_DECODER = msgspec.json.Decoder(_Force)
_SESSION_DECODER = msgspec.json.Decoder(_SessionOnly)


def pose_session(payload: bytes | bytearray | memoryview | str) -> str | None:
    """The ``session`` a pose payload claims, without checking anything else: None when it
    names none (v1, v2), or is not a JSON object, too large, or its session is malformed.
    Total and cheap: the server uses it to tell its locked stream from any other before it
    validates a sample against that stream."""
    if len(payload) > MAX_PAYLOAD_BYTES:
        return None
    try:
        session = _SESSION_DECODER.decode(payload).session
    except (msgspec.DecodeError, msgspec.ValidationError):
        return None
    return session if is_session(session) else None


def _has_non_finite(obj: Any) -> bool:
    if isinstance(obj, float):
        return not math.isfinite(obj)
    if isinstance(obj, dict):
        return any(_has_non_finite(v) for v in obj.values())
    if isinstance(obj, list):
        return any(_has_non_finite(v) for v in obj)
    return False


def _decode(
    decoder: msgspec.json.Decoder,
    payload: bytes | bytearray | memoryview | str,
    versions: tuple[int, ...] = (PROTOCOL_VERSION,),
) -> Any:
    """One schema decode (msgspec, strict types, unknown fields refused), every failure a
    ``PayloadError`` with its documented fault."""
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise PayloadError(
            PayloadFault.MALFORMED, f"payload of {len(payload)} bytes > {MAX_PAYLOAD_BYTES}"
        )
    if isinstance(payload, memoryview | bytearray):
        payload = bytes(payload)
    try:
        msg = decoder.decode(payload)
    except msgspec.ValidationError as e:
        raise _fault_of(str(e)) from None
    except msgspec.DecodeError as e:
        # NaN and Infinity are not JSON, but Python's encoder writes them: a sender with a
        # non-finite number gets the reason that says so, not "malformed".
        try:
            non_finite = _has_non_finite(json.loads(payload))
        except (ValueError, RecursionError):
            non_finite = False
        if non_finite:
            raise PayloadError(PayloadFault.NON_FINITE, "NaN or infinity in the payload") from None
        raise PayloadError(PayloadFault.MALFORMED, f"not JSON: {e}") from None
    if msg.v not in versions:
        speaks = " or ".join(f"v={v}" for v in versions)
        raise PayloadError(PayloadFault.BAD_VERSION, f"v={msg.v!r}, this end speaks {speaks}")
    if not 0 <= msg.seq < MAX_UINT:
        raise PayloadError(PayloadFault.WRONG_TYPE, "seq must be an integer in [0, 2^63)")
    return msg


def _fault_of(message: str) -> PayloadError:
    """msgspec's validation message → the documented fault."""
    where = message.rsplit(" - at `", 1)[1].rstrip("`") if " - at `" in message else "$"
    if where == "$.v" or ("required field `v`" in message and where == "$"):
        return PayloadError(PayloadFault.BAD_VERSION, f"schema version: {message}")
    if "missing required field" in message:
        return PayloadError(PayloadFault.MISSING_FIELD, message)
    if "unknown field" in message:
        return PayloadError(PayloadFault.UNEXPECTED_FIELD, message)
    if "out of range" in message:
        return PayloadError(PayloadFault.NON_FINITE, message)
    if where == "$":
        return PayloadError(PayloadFault.MALFORMED, f"expected a JSON object: {message}")
    return PayloadError(PayloadFault.WRONG_TYPE, message)


def decode_pose(payload: bytes | bytearray | memoryview | str) -> PoseMessage:
    """Parse and schema-check a pose payload.

    Raises:
        PayloadError: If the payload does not follow the schema.
    """
    msg: _Pose = _decode(_POSE_DECODER, payload, POSE_VERSIONS)
    if not 0 <= msg.t_ns < MAX_UINT:
        raise PayloadError(PayloadFault.WRONG_TYPE, "t_ns must be an integer in [0, 2^63)")
    session = msg.session
    if msg.v >= 3:
        if session is msgspec.UNSET:
            raise PayloadError(PayloadFault.MISSING_FIELD, "v3 needs session")
        if not is_session(session):
            raise PayloadError(PayloadFault.WRONG_TYPE, f"session must match {SESSION_PATTERN}")
    elif session is not msgspec.UNSET:
        raise PayloadError(PayloadFault.UNEXPECTED_FIELD, "session is a v3 field")
    force_seq = msg.force_seq
    if msg.v == 1:
        if force_seq is not msgspec.UNSET:
            raise PayloadError(PayloadFault.UNEXPECTED_FIELD, "force_seq is a v2 field")
        force_seq = None
    elif force_seq is msgspec.UNSET:
        raise PayloadError(PayloadFault.MISSING_FIELD, "v2+ needs force_seq (null before a force)")
    elif force_seq is not None and not 0 <= force_seq < MAX_UINT:
        raise PayloadError(PayloadFault.WRONG_TYPE, "force_seq must be an integer in [0, 2^63)")
    return PoseMessage(
        seq=msg.seq,
        t_ns=msg.t_ns,
        p_m=msg.p_m,
        q_wxyz=msg.q_wxyz,
        clutch=msg.buttons.clutch,
        grip=msg.buttons.grip,
        v=msg.v,
        force_seq=force_seq,
        session=None if session is msgspec.UNSET else session,
    )


def decode_force(payload: bytes | bytearray | memoryview | str) -> ForceMessage:
    """Parse and schema-check a force payload.

    Raises:
        PayloadError: If the payload does not follow the schema.
    """
    msg: _Force = _decode(_FORCE_DECODER, payload)
    return ForceMessage(seq=msg.seq, f_N=msg.f_N, engaged=msg.engaged)
