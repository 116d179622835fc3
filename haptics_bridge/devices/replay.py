"""Replay a recorded pose stream with its original timing.

Two file formats are read:

* MCAP (``.mcap``), as written by the server's recorder: JSON messages on the
  topic ``/sher/omni/pose`` whose data are pose payloads.
* JSON lines (any other suffix): one pose payload per line; blank lines and
  lines starting with ``#`` are skipped.

Timing comes from the payloads' ``t_ns`` (the original sender's clock), taken
relative to the first record. ``read(t)`` holds the newest record at or
before ``t`` (zero-order hold); the bridge gives the stream fresh sequence
numbers. The device is ``finished`` once ``t`` passes the last record.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from server.protocol import MCAP_POSE_TOPIC, PayloadError, PoseMessage, decode_pose
from server.protocol.recording import wire_pose

from .base import Buttons, DeviceError, DeviceReading, HapticDevice


class ReplayFileError(DeviceError):
    """The recording cannot be read or holds no valid pose stream."""


def _iter_mcap(path: Path, topic: str) -> Iterator[tuple[str, bytes]]:
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    try:
        with path.open("rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            if summary is not None:
                topics = sorted({c.topic for c in summary.channels.values()})
                if topic not in topics:
                    raise ReplayFileError(f"{path}: no topic {topic!r} (topics: {topics})")
            for i, (_, _, message) in enumerate(reader.iter_messages(topics=[topic])):
                yield f"message {i}", wire_pose(message.data)
    except (McapError, struct.error, EOFError, ValueError) as e:
        raise ReplayFileError(f"{path}: not a readable MCAP file: {e}") from e


def _iter_jsonl(path: Path) -> Iterator[tuple[str, bytes]]:
    with path.open("rb") as f:
        for lineno, line in enumerate(f, start=1):
            line = line.strip()
            if line and not line.startswith(b"#"):
                yield f"line {lineno}", wire_pose(line)  # Lines exported from a recording too.


def load_recording(path: str | Path, *, topic: str = MCAP_POSE_TOPIC) -> list[PoseMessage]:
    """Read and schema-check every pose of a recording.

    Args:
        path: ``.mcap`` file or JSON-lines file.
        topic: MCAP topic holding the pose payloads.

    Raises:
        ReplayFileError: If the file is missing, unreadable, empty, holds an
            invalid payload, or its timestamps go backwards.
    """
    path = Path(path)
    if not path.is_file():
        raise ReplayFileError(f"recording {path} not found")
    records = _iter_mcap(path, topic) if path.suffix == ".mcap" else _iter_jsonl(path)
    poses: list[PoseMessage] = []
    for where, data in records:
        try:
            pose = decode_pose(data)
        except PayloadError as e:
            raise ReplayFileError(f"{path}: {where}: invalid pose payload: {e}") from None
        if poses and pose.t_ns < poses[-1].t_ns:
            raise ReplayFileError(f"{path}: {where}: t_ns goes backwards (mixed streams?)")
        poses.append(pose)
    if not poses:
        raise ReplayFileError(f"{path}: no pose records")
    return poses


class ReplayDevice(HapticDevice):
    """Plays a recording; forces are dropped (the bridge still counts them).

    Args:
        path: Recording to play (see module docstring for formats).
        topic: MCAP topic of the pose payloads.
    """

    def __init__(self, path: str | Path, *, topic: str = MCAP_POSE_TOPIC) -> None:
        poses = load_recording(path, topic=topic)
        self.path = Path(path)
        t0 = poses[0].t_ns
        self._t_s = np.array([(p.t_ns - t0) * 1e-9 for p in poses])
        self._p_m = np.array([p.p_m for p in poses])
        self._q_wxyz = np.array([p.q_wxyz for p in poses])
        self._buttons = [Buttons(p.clutch, p.grip) for p in poses]
        self._finished = False

    @property
    def duration_s(self) -> float:
        """Time from the first to the last record."""
        return float(self._t_s[-1])

    @property
    def n_records(self) -> int:
        """Number of records in the recording."""
        return len(self._buttons)

    @property
    def finished(self) -> bool:
        return self._finished

    def read(self, t_s: float) -> DeviceReading:
        i = max(int(np.searchsorted(self._t_s, t_s, side="right")) - 1, 0)
        self._finished = t_s > self._t_s[-1]
        return DeviceReading(self._p_m[i].copy(), self._q_wxyz[i].copy(), self._buttons[i])

    def render_force(self, f_N: npt.ArrayLike) -> None:
        """A recording cannot render force: the command is dropped."""

    def stats(self) -> dict[str, Any]:
        return {"file": str(self.path), "records": self.n_records, "duration_s": self.duration_s}
