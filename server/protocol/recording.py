"""What a recording holds: MCAP topics and one JSON Schema per channel (Foxglove-ready).

A recording (``record/start``) is an MCAP file with JSON messages on three topics. Each
channel carries a JSON Schema (schema encoding ``jsonschema``), so Foxglove's plot and raw
panels offer typed fields (``/sher/state.forces.tip_mN``) instead of untyped JSON.

The schemas are derived from the wire types, never written twice: the state's from
:class:`~server.protocol.state.State`, the events' from
:class:`~server.protocol.state.SafetyEventMsg` (the same object as ``safety.events[i]``), the
pose's from :data:`~server.protocol.omni.POSE_JSON_SCHEMA` beside its codec. They are
rewritten into the subset of JSON Schema that Foxglove's schema reader (``parseJsonSchema``
of its MCAP support) turns into typed fields: every reference inlined, every field exactly
one ``type`` (the reader rejects ``["number", "null"]`` and ``anyOf``), fixed-length tuples
as ``items`` with ``minItems``/``maxItems``, and every object with a ``properties`` map.

A field the wire may set to ``null`` (no force estimate yet, no bridge, no recording) is
therefore typed by its value's type and left out of ``required``, and the recorder leaves
it out of the message while it is null (:func:`recorded_json`): Foxglove shows a gap.

A recording's pose stream is read back here too (:func:`load_recording`), by the bridge's
replay device and by the server's ``--replay`` evaluation: an MCAP file as the recorder
writes it, or JSON lines (one pose payload per line; blank lines and lines starting with
``#`` skipped).
"""

from __future__ import annotations

import copy
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import msgspec

from server.protocol.omni import (
    MAX_PAYLOAD_BYTES,
    MCAP_POSE_TOPIC,
    POSE_JSON_SCHEMA,
    PayloadError,
    PoseMessage,
    decode_pose,
)
from server.protocol.state import SafetyEventMsg, State

TOPIC_POSE = MCAP_POSE_TOPIC
"""Every accepted Omni pose payload, byte for byte as received (less null fields)."""
TOPIC_STATE = "/sher/state"
"""Each new ``sher/state`` message once, the same JSON."""
TOPIC_EVENTS = "/sher/events"
"""Each new safety event, as in ``safety.events`` of the state."""

JsonSchema = dict[str, Any]


class RecordingError(ValueError):
    """A recording cannot be read or holds no valid pose stream."""


class SchemaShapeError(ValueError):
    """A type whose JSON Schema has a shape the Foxglove subset cannot express."""


def struct_schema(struct: type) -> JsonSchema:
    """A msgspec type's JSON Schema, rewritten into the Foxglove subset (see the module).

    Raises:
        SchemaShapeError: If a field is a union other than ``T | None`` or a tuple of mixed
            types.
    """
    raw = msgspec.json.schema(struct)
    defs = raw.get("$defs", {})
    return _simplify(raw, defs, struct.__name__)


def _simplify(node: JsonSchema, defs: dict[str, JsonSchema], where: str) -> JsonSchema:
    if "$ref" in node:
        name = node["$ref"].rsplit("/", 1)[-1]
        return _simplify(defs[name], defs, where)
    if "anyOf" in node:
        options = [o for o in node["anyOf"] if o != {"type": "null"}]
        if len(options) != 1 or len(options) == len(node["anyOf"]):
            raise SchemaShapeError(f"{where}: only `T | None` unions are supported")
        out = _simplify(options[0], defs, where)
        out["type"] = [out["type"], "null"]
        return out
    out = {k: v for k, v in node.items() if k not in ("$defs", "prefixItems")}
    kind = node.get("type")
    if kind == "object":
        props = node.get("properties", {})
        out["properties"] = {k: _simplify(v, defs, f"{where}.{k}") for k, v in props.items()}
        extra = node.get("additionalProperties")
        if isinstance(extra, dict):
            out["additionalProperties"] = _simplify(extra, defs, f"{where}.*")
    elif kind == "array":
        items = node.get("prefixItems")
        if items is not None:
            simple = [_simplify(i, defs, f"{where}[]") for i in items]
            if any(s != simple[0] for s in simple):
                raise SchemaShapeError(f"{where}: tuples of mixed types are not supported")
            out["items"] = simple[0]
        elif isinstance(node.get("items"), dict):
            out["items"] = _simplify(node["items"], defs, f"{where}[]")
    return out


def _nulls_optional(node: JsonSchema) -> JsonSchema:
    """``"type": [T, "null"]`` → ``T``, and such fields (or arrays of such items) leave
    ``required``: in a recording they are absent while null (see :func:`recorded_json`)."""
    out = dict(node)
    if isinstance(out.get("items"), dict):
        out["items"] = _nulls_optional(out["items"])
    if isinstance(out.get("additionalProperties"), dict):
        out["additionalProperties"] = _nulls_optional(out["additionalProperties"])
    if "properties" in out:
        nullable: set[str] = set()
        props = {}
        for name, sub in out["properties"].items():
            kind, items = sub.get("type"), sub.get("items")
            if isinstance(kind, list) or (
                isinstance(items, dict) and isinstance(items.get("type"), list)
            ):
                nullable.add(name)
            props[name] = _nulls_optional(sub)
        out["properties"] = props
        if "required" in out:
            out["required"] = [r for r in out["required"] if r not in nullable]
    kind = out.get("type")
    if isinstance(kind, list):
        (out["type"],) = [k for k in kind if k != "null"]
    return out


def channel_schemas() -> dict[str, tuple[str, JsonSchema]]:
    """Topic → (schema name, JSON Schema) for every channel of a recording."""
    return {
        TOPIC_POSE: ("sher.omni.Pose", _nulls_optional(copy.deepcopy(POSE_JSON_SCHEMA))),
        TOPIC_STATE: ("sher.State", _nulls_optional(struct_schema(State))),
        TOPIC_EVENTS: ("sher.SafetyEvent", _nulls_optional(struct_schema(SafetyEventMsg))),
    }


def _without_nulls(value: Any) -> Any:
    if isinstance(value, dict):
        return {
            k: _without_nulls(v)
            for k, v in value.items()
            if v is not None and not (isinstance(v, list) and None in v)
        }
    if isinstance(value, list):
        return [_without_nulls(v) for v in value]
    return value


MAX_LINE_BYTES = 64 * 1024
"""Longest line a JSON-lines recording may hold (a pose payload is at most 1 KB; comments
may be longer)."""
MAX_RECORDS = 10_000_000
"""Most pose records a recording may hold to be read back: 2.8 h at 1 kHz (about 5 GB in
memory as pose messages)."""


def recorded_json(data: bytes) -> bytes:
    """A JSON message as its channel records it: every null field (and every array holding
    a null) left out, so the message matches its channel's schema. Messages without a null
    are recorded byte for byte."""
    if b"null" not in data:
        return data
    return json.dumps(_without_nulls(json.loads(data)), separators=(",", ":")).encode()


def schema_bytes(schema: JsonSchema) -> bytes:
    """A schema as the bytes an MCAP schema record holds (compact UTF-8 JSON)."""
    return json.dumps(schema, separators=(",", ":")).encode()


def wire_pose(data: bytes) -> bytes:
    """A recorded pose payload back in its wire form: a v2+ pose recorded before the first
    force has no ``force_seq`` (:func:`recorded_json` left its null out); it gets it back."""
    if b'"force_seq"' in data or len(data) > MAX_PAYLOAD_BYTES:
        return data  # Complete, or too long: the pose decoder says so.
    try:
        obj = json.loads(data)
    except (ValueError, RecursionError):  # Not JSON, or nested past the parser's depth.
        return data  # The pose decoder says so.
    if not isinstance(obj, dict) or not isinstance(obj.get("v"), int) or obj["v"] < 2:
        return data
    obj["force_seq"] = None
    return json.dumps(obj, separators=(",", ":")).encode()


def _iter_mcap(path: Path, topic: str) -> Iterator[tuple[str, bytes]]:
    from mcap.reader import make_reader

    try:
        with path.open("rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            if summary is not None:
                topics = sorted({c.topic for c in summary.channels.values()})
                if topic not in topics:
                    raise RecordingError(f"{path}: no topic {topic!r} (topics: {topics})")
            for i, (_, _, message) in enumerate(reader.iter_messages(topics=[topic])):
                yield f"message {i}", wire_pose(message.data)
    except RecordingError:
        raise
    except Exception as e:
        # A damaged file fails anywhere in the MCAP reader, with the error of whichever part
        # read it (McapError, zstandard's ZstdError, lz4's RuntimeError, a KeyError, a record
        # length past the end): each is "not readable", never a traceback.
        raise RecordingError(f"{path}: not a readable MCAP file: {type(e).__name__}: {e}") from e


def jsonl_poses(path: Path) -> Iterator[tuple[str, bytes]]:
    """(``line N``, wire pose payload) for each record of a JSON-lines file.

    Raises:
        RecordingError: If a line is longer than :data:`MAX_LINE_BYTES` (read no further:
            a file of one endless line is not held in memory).
    """
    with path.open("rb") as f:
        lineno = 0
        while line := f.readline(MAX_LINE_BYTES + 1):
            lineno += 1
            if len(line) > MAX_LINE_BYTES:
                raise RecordingError(f"{path}: line {lineno} is longer than {MAX_LINE_BYTES} bytes")
            line = line.strip()
            if line and not line.startswith(b"#"):
                yield f"line {lineno}", wire_pose(line)  # Lines exported from a recording too.


def load_recording(path: str | Path, *, topic: str = MCAP_POSE_TOPIC) -> list[PoseMessage]:
    """Read and schema-check every pose of a recording.

    Args:
        path: ``.mcap`` file or JSON-lines file (any other suffix).
        topic: MCAP topic holding the pose payloads.

    Raises:
        RecordingError: If the file is missing, unreadable, empty, holds an invalid
            payload, or its timestamps go backwards.
    """
    path = Path(path)
    if not path.exists():
        raise RecordingError(f"recording {path} not found")
    if not path.is_file():  # A FIFO or a device would block the reader or never end.
        raise RecordingError(f"recording {path} is not a regular file")
    records = _iter_mcap(path, topic) if path.suffix == ".mcap" else jsonl_poses(path)
    poses: list[PoseMessage] = []
    for where, data in records:
        if len(poses) >= MAX_RECORDS:
            raise RecordingError(f"{path}: more than {MAX_RECORDS} pose records")
        try:
            pose = decode_pose(data)
        except PayloadError as e:
            raise RecordingError(f"{path}: {where}: invalid pose payload: {e}") from None
        if poses and pose.t_ns < poses[-1].t_ns:
            raise RecordingError(f"{path}: {where}: t_ns goes backwards (mixed streams?)")
        poses.append(pose)
    if not poses:
        raise RecordingError(f"{path}: no pose records")
    return poses


__all__ = [
    "MAX_LINE_BYTES",
    "MAX_RECORDS",
    "TOPIC_EVENTS",
    "TOPIC_POSE",
    "TOPIC_STATE",
    "JsonSchema",
    "RecordingError",
    "SchemaShapeError",
    "channel_schemas",
    "jsonl_poses",
    "load_recording",
    "recorded_json",
    "schema_bytes",
    "struct_schema",
    "wire_pose",
]
