"""Following a path: the trajectory input source of the control loop.

The head of the queue is the requested goal. Goal shaping turns it into its *shaped* goal
(clamped into the eye, out of the lens keep-out, above the retina margin; the direction
into the cones); the head is popped (at most one point per tick) once the active
(rate-limited) goal is within one tick's travel of that shaped goal, so goal shaping and its
speed cap set the pace, and a point that shaping must clamp is passed at its clamped place
instead of stopping the path there. Phases: ``approach`` (toward the first point), ``run``,
``done`` (the tip settled at the last point's shaped goal), ``idle`` without a path.
"""

from __future__ import annotations

import math

import numpy as np

from server.control.paths import PathPoint
from server.ik import ShapedGoal

DONE_TOL_M = 5e-5
"""The tip within this of the last point's shaped goal, settled, ends the path (the seed's
0.05 mm)."""
SETTLED_M = 1e-6
"""Settled: the tip moved less than this between two checks (10 ms apart in the loop)."""


class TrajectoryFollower:
    """The path queue and its progress."""

    def __init__(self) -> None:
        self.points: list[PathPoint] = []
        self.index = 0
        self.name: str | None = None
        self.done = False
        self.target: np.ndarray | None = None
        """The head's shaped goal (position, eye frame), once goal shaping has seen it."""
        self.target_dir: np.ndarray | None = None
        self._last_tip: np.ndarray | None = None

    def start(self, name: str, points: list[PathPoint]) -> None:
        self.points, self.index, self.name, self.done = points, 0, name, False
        self.target = self.target_dir = self._last_tip = None

    def stop(self) -> None:
        self.start("", [])
        self.name = None

    @property
    def active(self) -> bool:
        return bool(self.points)

    def _observe(self, shaped: ShapedGoal | None) -> None:
        """Take the head's shaped goal from the tick that shaped it."""
        if shaped is None or self.target is not None:
            return
        head = self.points[self.index]
        # Only the tick that requested this very point shaped it (not the previous source).
        d = shaped.requested_dir - head.dir
        if np.array_equal(shaped.requested_p_eye, head.p_eye) and float(d @ d) < 1e-18:
            self.target, self.target_dir = shaped.target_p_eye, shaped.target_dir

    def goal(self, shaped: ShapedGoal | None, dt: float) -> tuple[np.ndarray, np.ndarray] | None:
        """This tick's requested goal (None without a path)."""
        if not self.points:
            return None
        self._observe(shaped)
        head = self.points[self.index]
        if shaped is not None and self.target is not None and self.index < len(self.points) - 1:
            reach = max(shaped.speed_cap_mm_s * 1e-3 * dt, 1e-7)
            d = self.target - shaped.p_eye
            if math.sqrt(d @ d) <= reach:
                self.index += 1  # One point per tick.
                self.target = self.target_dir = None
                head = self.points[self.index]
        return head.p_eye, head.dir

    def at_end(self, tip_p_eye: np.ndarray, tol_m: float = DONE_TOL_M) -> bool:
        """At the last point with the tip within ``tol_m`` of its shaped goal."""
        if not self.points or self.index < len(self.points) - 1 or self.target is None:
            return False
        d = tip_p_eye - self.target
        return bool(math.sqrt(d @ d) < tol_m)

    def update_done(self, tip_p_eye: np.ndarray, tol_m: float = DONE_TOL_M) -> None:
        """Mark the path done once the tip has settled at its last point's shaped goal."""
        if not self.points or self.done:
            return
        last, self._last_tip = self._last_tip, np.array(tip_p_eye, dtype=float)
        if last is None or not self.at_end(tip_p_eye, tol_m):
            return
        d = tip_p_eye - last
        self.done = bool(math.sqrt(d @ d) < SETTLED_M)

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
