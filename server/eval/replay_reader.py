"""A recorded session read for ``--replay``: the pose payloads, each with the tick that
consumes it, and the recorded states and events (MCAP from the server, or JSON lines).

In an MCAP recording the states' (log_time, tick) pairs map the server's clock onto its
ticks (linear between states, 1 tick per ms before the first and after the last); a
JSON-lines file's poses are placed by their sender's ``t_ns`` (relative to the first).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import msgspec
import numpy as np

from server.model.robot_config import JOINT_NAMES
from server.protocol.recording import (
    TOPIC_EVENTS,
    TOPIC_POSE,
    TOPIC_STATE,
    RecordingError,
    jsonl_poses,
    load_recording,
    wire_pose,
)


class _Tip(msgspec.Struct):
    p_eye_mm: tuple[float, float, float]


class _Safety(msgspec.Struct):
    state: str


class _Input(msgspec.Struct):
    bridge_alive: bool | None = None


_NQ = len(JOINT_NAMES)


class _RecordedState(msgspec.Struct):
    """What the replay reads of a recorded state (the recorder leaves out null fields)."""

    tick: Annotated[int, msgspec.Meta(ge=0, lt=2**53)]
    t: float
    q: Annotated[list[float], msgspec.Meta(min_length=_NQ, max_length=_NQ)]
    tip: _Tip
    safety: _Safety
    input: _Input = msgspec.field(default_factory=_Input)
    mode: str | None = None
    max_speed_mm_s: float | None = None
    motion_scale: float | None = None
    engaged: bool = False


_STATE_DECODER = msgspec.json.Decoder(_RecordedState)
MAX_TICKS = 10_000_000
"""Longest recording replayed, in ticks (2.8 h at 1 kHz)."""


def _recorded_state(data: bytes, where: str) -> dict:
    """A recorded state as a dict, once the fields the replay reads are checked."""
    try:  # JSON has no NaN or infinity, and msgspec refuses numbers past a float's range.
        _STATE_DECODER.decode(data)
    except (msgspec.DecodeError, RecursionError) as e:
        raise RecordingError(f"{where}: not a recorded state: {e}") from None
    return json.loads(data)


TAIL_S = 1.0
"""JSON lines: ticks replayed after the last pose."""


@dataclass(frozen=True)
class Recording:
    poses: list[tuple[int, bytes]]
    """(tick that consumes it, payload), in order."""
    states: list[dict]
    """The recorded states (decoded), in order; empty for JSON lines."""
    events: list[dict]
    kind: str
    first_tick: int
    last_tick: int


def _ticks_of(ns: np.ndarray, state_ns: np.ndarray, state_tick: np.ndarray, dt: float):
    """Ticks completed at each of the server-clock times ``ns`` (interpolated)."""
    per_ns = 1e-9 / dt
    done = np.interp(ns, state_ns, state_tick)
    before = ns < state_ns[0]
    done[before] = state_tick[0] - (state_ns[0] - ns[before]) * per_ns
    after = ns > state_ns[-1]
    done[after] = state_tick[-1] + (ns[after] - state_ns[-1]) * per_ns
    return done


def read_recording(path: Path, dt: float) -> Recording:
    load_recording(path)  # Checks every pose payload; a clear error otherwise.
    if path.suffix != ".mcap":
        return _read_jsonl(path, dt)
    from mcap.reader import make_reader

    poses: list[tuple[int, bytes]] = []
    states: list[tuple[int, dict]] = []
    events: list[dict] = []
    try:
        with path.open("rb") as f:
            for _, channel, message in make_reader(f).iter_messages(log_time_order=True):
                if channel.topic == TOPIC_POSE:
                    poses.append((message.log_time, wire_pose(bytes(message.data))))
                elif channel.topic == TOPIC_STATE:
                    where = f"{path}: state {len(states)}"
                    states.append((message.log_time, _recorded_state(message.data, where)))
                elif channel.topic == TOPIC_EVENTS:
                    events.append(json.loads(message.data))
    except RecordingError:
        raise
    except Exception as e:  # Whatever part of the reader failed: see _iter_mcap.
        raise RecordingError(f"{path}: not a readable MCAP file: {type(e).__name__}: {e}") from e
    if not states:
        raise RecordingError(f"{path}: no {TOPIC_STATE} messages (not a server recording?)")
    s_ns = np.array([t for t, _ in states], dtype=float)
    s_tick = np.array([s["tick"] for _, s in states], dtype=float)
    if np.any(np.diff(s_tick) <= 0) or np.any(np.diff(s_ns) < 0):
        raise RecordingError(f"{path}: the states' ticks or times go backwards")
    if (span := s_tick[-1] - s_tick[0]) > MAX_TICKS:
        raise RecordingError(f"{path}: the states span {span:.0f} ticks > {MAX_TICKS}")
    done = _ticks_of(np.array([t for t, _ in poses], dtype=float), s_ns, s_tick, dt)
    first = int(s_tick[0])
    ticks = [max(first + 1, math.floor(d) + 1) for d in done]
    return Recording(
        poses=[(k, p) for k, (_, p) in zip(ticks, poses, strict=True)],
        states=[s for _, s in states],
        events=events,
        kind="mcap",
        first_tick=first,
        last_tick=int(s_tick[-1]),
    )


def _read_jsonl(path: Path, dt: float) -> Recording:
    payloads = [data for _, data in jsonl_poses(path)]
    t_ns = np.array([json.loads(p)["t_ns"] for p in payloads], dtype=float)
    ticks = [math.floor((t - t_ns[0]) * 1e-9 / dt) + 1 for t in t_ns]
    return Recording(
        poses=list(zip(ticks, payloads, strict=True)),
        states=[],
        events=[],
        kind="jsonl",
        first_tick=0,
        last_tick=ticks[-1] + int(TAIL_S / dt),
    )


__all__ = ["MAX_TICKS", "TAIL_S", "Recording", "read_recording"]
