"""A second robot back-end: recorded measurements fed back to the controller.

``RecordingRobot`` wraps a live plant and keeps what the controller got from it: the tare's
FBG samples, the measurements at rest after the reset, and, per tick, the command it sent
and the measurements that followed. ``ReplayRobot`` plays such a recording back, tick by
tick, to a controller that never sees the plant:

    tick k:  command(q_cmd_k, q̇_cmd_k)  →  measure() = m_k (recorded)

Given the same operator inputs, a controller that decides only from its measurements sends
the recorded commands again, bit for bit (``tests/test_robot_replay.py``). Its ``truth()``
is unknown (NaN): a decision that read the truth would show as a different command. A
recording is saved as MessagePack (``save`` / ``load``), every float64 exact.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import numpy.typing as npt

from server.control.robot_interface import Measurements
from server.plant.robot import Plant, PlantTruth
from server.plant.tissue import ContactTruth
from server.sensing.tool import FbgReading


class ReplayEnded(RuntimeError):
    """Raised when a replayed robot is commanded past the recording's last tick."""


class RobotRecording(msgspec.Struct):
    """What a controller got from its robot in one run.

    Attributes:
        tare: The FBG samples of the tare, in order.
        rest: The measurements after the reset, before the first tick.
        q_cmd: The command of each tick, shape (7,) each.
        qd_cmd: Its velocity, shape (7,) each.
        ticks: The measurements after each tick's command.
    """

    tare: list[FbgReading] = msgspec.field(default_factory=list)
    rest: Measurements | None = None
    q_cmd: list[np.ndarray] = msgspec.field(default_factory=list)
    qd_cmd: list[np.ndarray] = msgspec.field(default_factory=list)
    ticks: list[Measurements] = msgspec.field(default_factory=list)


# Only arrays reach these hooks: every other field of a recording is a msgspec type. Any
# other object is a field this format does not carry, a programming error: a TypeError.


def _enc_hook(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"a robot recording carries no {type(obj).__name__}")


def _dec_hook(kind: type, obj: Any) -> Any:
    if kind is np.ndarray:
        a = np.array(obj, dtype=float)
        a.setflags(write=False)
        return a
    raise TypeError(f"a robot recording carries no {kind.__name__}")


def save(recording: RobotRecording, path: Path) -> None:
    """Write ``recording`` to ``path`` (MessagePack; float64 exact)."""
    path.write_bytes(msgspec.msgpack.encode(recording, enc_hook=_enc_hook))


def load(path: Path) -> RobotRecording:
    """Read a recording that :func:`save` wrote."""
    return msgspec.msgpack.decode(path.read_bytes(), type=RobotRecording, dec_hook=_dec_hook)


class RecordingRobot:
    """A plant that keeps a ``RobotRecording`` of what the controller got from it."""

    def __init__(self, plant: Plant):
        self.plant = plant
        self.recording = RobotRecording()

    @property
    def motion(self) -> str:
        return self.plant.motion

    def measure(self) -> Measurements:
        return self.plant.measure()

    def command(self, q_cmd: np.ndarray, qd_cmd: np.ndarray) -> None:
        self.plant.command(q_cmd, qd_cmd)
        rec = self.recording
        rec.q_cmd.append(np.array(q_cmd, dtype=float))
        rec.qd_cmd.append(np.array(qd_cmd, dtype=float))
        rec.ticks.append(self.plant.measure())

    def reset(self, q: npt.ArrayLike, *, t: float = 0.0, steps: int = 0) -> None:
        self.plant.reset(q, t=t, steps=steps)
        rec = self.recording
        rec.rest = self.plant.measure()
        rec.q_cmd.clear()
        rec.qd_cmd.clear()
        rec.ticks.clear()

    def tare(self, n: int) -> list[FbgReading]:
        self.recording.tare = readings = self.plant.tare(n)
        return readings

    def start_motion(self, motion: str) -> None:
        self.plant.start_motion(motion)

    def truth(self) -> PlantTruth:
        return self.plant.truth()


def _unknown_truth() -> PlantTruth:
    nan3 = np.full(3, math.nan)
    contact = ContactTruth(nan3, nan3, None, math.nan, math.nan, None)
    return PlantTruth(contact, np.full((3, 3), math.nan), nan3)


class ReplayRobot:
    """A robot that measures what a recording says, one recorded tick per command.

    Attributes:
        q_cmd: The commands it was sent, in order.
        qd_cmd: Their velocities.
    """

    def __init__(self, recording: RobotRecording):
        if recording.rest is None:
            raise ValueError("the recording has no measurements at rest (its robot was not reset)")
        self.recording = recording
        self._rest = recording.rest
        self._now = recording.rest
        self._tick = 0
        self._motion = "still"
        self._truth = _unknown_truth()
        self.q_cmd: list[np.ndarray] = []
        self.qd_cmd: list[np.ndarray] = []

    @property
    def motion(self) -> str:
        """The eye motion last asked for (the recording's plant moved as it did)."""
        return self._motion

    def measure(self) -> Measurements:
        return self._now

    def command(self, q_cmd: np.ndarray, qd_cmd: np.ndarray) -> None:
        ticks = self.recording.ticks
        if self._tick >= len(ticks):
            raise ReplayEnded(f"the recording ends after {len(ticks)} ticks")
        self.q_cmd.append(np.array(q_cmd, dtype=float))
        self.qd_cmd.append(np.array(qd_cmd, dtype=float))
        self._now = ticks[self._tick]
        self._tick += 1

    def reset(self, q: npt.ArrayLike, *, t: float = 0.0, steps: int = 0) -> None:
        """Back to the recording's start (its rest measurements)."""
        self._now = self._rest
        self._tick = 0
        self.q_cmd.clear()
        self.qd_cmd.clear()

    def tare(self, n: int) -> list[FbgReading]:
        tare = self.recording.tare
        if len(tare) != n:
            raise ValueError(f"the recording's tare has {len(tare)} samples, not {n}")
        return list(tare)

    def start_motion(self, motion: str) -> None:
        self._motion = motion

    def truth(self) -> PlantTruth:
        return self._truth


__all__ = [
    "RecordingRobot",
    "ReplayEnded",
    "ReplayRobot",
    "RobotRecording",
    "load",
    "save",
]
