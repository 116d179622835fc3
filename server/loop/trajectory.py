"""Following a path: the trajectory input source of the control loop.

The head of the queue is the requested goal; it is popped (at most one point per tick) once
the active goal is within one tick's travel of it, so goal shaping and its speed cap set the
pace. Phases: ``approach`` (toward the first point), ``run``, ``done`` (the tip reached the
last point), ``idle`` without a path.
"""

from __future__ import annotations

import math

import numpy as np

from server.ik import ShapedGoal
from server.trajectories import PathPoint

DONE_TOL_M = 5e-5
"""The tip within this of the last point ends the path (the seed's 0.05 mm)."""


class TrajectoryFollower:
    """The path queue and its progress."""

    def __init__(self) -> None:
        self.points: list[PathPoint] = []
        self.index = 0
        self.name: str | None = None
        self.done = False

    def start(self, name: str, points: list[PathPoint]) -> None:
        self.points, self.index, self.name, self.done = points, 0, name, False

    def stop(self) -> None:
        self.points, self.index, self.name, self.done = [], 0, None, False

    @property
    def active(self) -> bool:
        return bool(self.points)

    def goal(self, shaped: ShapedGoal | None, dt: float) -> tuple[np.ndarray, np.ndarray] | None:
        """This tick's requested goal (None without a path)."""
        if not self.points:
            return None
        head = self.points[self.index]
        if shaped is not None and self.index < len(self.points) - 1:
            reach = max(shaped.speed_cap_mm_s * 1e-3 * dt, 1e-7)
            d = head.p_eye - shaped.p_eye
            if math.sqrt(d @ d) <= reach:
                self.index += 1  # One point per tick.
                head = self.points[self.index]
        return head.p_eye, head.dir

    def update_done(self, tip_p_eye: np.ndarray) -> None:
        """Mark the path done once the tip is at its last point."""
        if self.points and not self.done and self.index == len(self.points) - 1:
            d = tip_p_eye - self.points[-1].p_eye
            self.done = bool(math.sqrt(d @ d) < DONE_TOL_M)

    @property
    def phase(self) -> str:
        if not self.points:
            return "idle"
        if self.done:
            return "done"
        return "approach" if self.index == 0 else "run"

    @property
    def progress(self) -> float:
        if not self.points:
            return 0.0
        if self.done:
            return 1.0
        return min(1.0, self.index / max(1, len(self.points) - 1))
