"""Replay a recorded pose stream with its original timing.

Two file formats are read (by :func:`server.protocol.recording.load_recording`):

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

from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from server.protocol import MCAP_POSE_TOPIC
from server.protocol.recording import RecordingError, load_recording

from .base import Buttons, DeviceError, DeviceReading, HapticDevice


class ReplayFileError(DeviceError):
    """The recording cannot be read or holds no valid pose stream."""


class ReplayDevice(HapticDevice):
    """Plays a recording; forces are dropped (the bridge still counts them).

    Args:
        path: Recording to play (see module docstring for formats).
        topic: MCAP topic of the pose payloads.
    """

    def __init__(self, path: str | Path, *, topic: str = MCAP_POSE_TOPIC) -> None:
        try:
            poses = load_recording(path, topic=topic)
        except RecordingError as e:
            raise ReplayFileError(str(e)) from e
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
