"""Device frame -> eye frame teleoperation mapping with clutch and re-anchoring.

Position (relative to the anchor taken when tracking (re)starts)::

    p_eye = p_eye_anchor + s * R_eye_device @ (p_dev - p_dev_anchor)

with ``s`` the motion scale (seed: 0.015 m eye / 0.13 m Omni = 0.115) and
``p_dev`` the tremor-filtered stylus position.

Pointing direction: the stylus direction ``d_dev = R(q) @ stylus_axis``
(tremor-filtered, renormalized) is compared with its value at the anchor;
the minimal rotation taking one to the other (no twist about the stylus, so
stylus roll is ignored) is expressed in the eye frame and applied to the
goal direction at the anchor.

Engagement and clutch:

* Teleoperation engages only after a clutch press followed by a release,
  and the same after every ``disengage()``. Until then ``update`` returns None.
* While the clutch is held the goal holds; on release the tremor filters
  restart at the hand's new position and the mapping re-anchors at the goal
  the caller passes, so the goal neither jumps nor drifts.
* ``set_motion_scale`` and ``hold`` (stale input) re-anchor on the next
  update in the same way; ``hold`` also restarts the tremor filters on the
  fresh sample so old state cannot pull the goal.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np
import numpy.typing as npt

from .teleop_config import MappingConfig, TremorFilterConfig
from .tremor_filter import TremorFilter
from .validation import DeviceSample


@dataclass(frozen=True)
class GoalPose:
    """A tip goal in the eye frame.

    Attributes:
        p_eye: Tip position, metres, shape (3,).
        dir_eye: Unit pointing direction, shape (3,).
    """

    p_eye: np.ndarray
    dir_eye: np.ndarray


@dataclass(frozen=True)
class TeleopGoal(GoalPose):
    """The goal requested by the operator.

    Attributes:
        clutched: The clutch is held: the goal is being held.
        grip: The grip button is held.
    """

    clutched: bool
    grip: bool


def rotation_from_wxyz(q_wxyz: npt.ArrayLike) -> np.ndarray:
    """Rotation matrix of a unit quaternion (wxyz)."""
    R = np.empty(9)
    mujoco.mju_quat2Mat(R, np.asarray(q_wxyz, dtype=float))
    return R.reshape(3, 3)


def rotate_by_swing(v: npt.ArrayLike, a: npt.ArrayLike, b: npt.ArrayLike) -> np.ndarray:
    """Rotate ``v`` by the smallest rotation taking unit ``a`` onto unit ``b`` (Rodrigues).

    In Python floats: on 3-vectors numpy's per-call overhead (np.cross ~20 µs) is the cost.
    """
    a0, a1, a2 = np.asarray(a, dtype=float).tolist()
    b0, b1, b2 = np.asarray(b, dtype=float).tolist()
    v0, v1, v2 = np.asarray(v, dtype=float).tolist()
    n0, n1, n2 = a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0  # a × b
    s = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
    c = a0 * b0 + a1 * b1 + a2 * b2
    if s < 1e-12:
        if c > 0:
            return np.array([v0, v1, v2])
        # Opposite vectors: half a turn about an axis perpendicular to a (a × the basis
        # vector along a's smallest component).
        i = min(range(3), key=lambda k: abs((a0, a1, a2)[k]))
        e = [0.0, 0.0, 0.0]
        e[i] = 1.0
        k0, k1, k2 = a1 * e[2] - a2 * e[1], a2 * e[0] - a0 * e[2], a0 * e[1] - a1 * e[0]
        kn = math.sqrt(k0 * k0 + k1 * k1 + k2 * k2)
        k0, k1, k2 = k0 / kn, k1 / kn, k2 / kn
        kv = k0 * v0 + k1 * v1 + k2 * v2
        return np.array([2 * k0 * kv - v0, 2 * k1 * kv - v1, 2 * k2 * kv - v2])
    k0, k1, k2 = n0 / s, n1 / s, n2 / s
    kv = (k0 * v0 + k1 * v1 + k2 * v2) * (1 - c)
    return np.array(
        [
            v0 * c + (k1 * v2 - k2 * v1) * s + k0 * kv,
            v1 * c + (k2 * v0 - k0 * v2) * s + k1 * kv,
            v2 * c + (k0 * v1 - k1 * v0) * s + k2 * kv,
        ]
    )


def _unit(v: np.ndarray) -> np.ndarray:
    """v / |v| for a 3-vector, on plain floats (a 1-D ``v @ v`` costs more than the rest)."""
    x, y, z = v.tolist()
    n = math.sqrt(x * x + y * y + z * z)
    if not n > 0 or not math.isfinite(n):
        raise ValueError(f"cannot normalize {v}")
    return np.array((x / n, y / n, z / n))


class TeleopMapper:
    """Maps validated device samples to eye-frame goals.

    Args:
        config: Scale, frame rotation and stylus axis.
        filter_config: Tremor filter applied to position and stylus direction.
    """

    def __init__(
        self,
        config: MappingConfig | None = None,
        filter_config: TremorFilterConfig | None = None,
    ) -> None:
        self.config = config or MappingConfig()
        self.R_eye_device = np.asarray(self.config.R_eye_device, dtype=float)
        self._stylus_axis = _unit(np.asarray(self.config.stylus_axis, dtype=float))
        self._stylus_xyz: tuple[float, float, float] = tuple(self._stylus_axis.tolist())
        self._R_rows: list[list[float]] = self.R_eye_device.tolist()
        self._scale = self.config.motion_scale
        self.position_filter = TremorFilter(filter_config)
        self.direction_filter = TremorFilter(filter_config)
        self._engaged = False
        self._clutched = False
        self._press_seen = False
        self._prev_clutch = False
        self._reanchor = False
        self._restart_filters = False
        self._anchor_p_dev = np.zeros(3)
        self._anchor_d_eye = np.zeros(3)
        """The stylus direction at the anchor, in the eye frame."""
        self._anchor_goal: GoalPose | None = None
        self._last: TeleopGoal | None = None
        self.disengage_reason: str | None = "waiting for the first clutch press and release"

    @property
    def engaged(self) -> bool:
        """Whether device motion drives the goal (also while clutched)."""
        return self._engaged

    @property
    def clutched(self) -> bool:
        """Whether the clutch is held while engaged."""
        return self._engaged and self._clutched

    @property
    def motion_scale(self) -> float:
        """Current motion scale (eye metres per device metre)."""
        return self._scale

    @property
    def last_goal(self) -> TeleopGoal | None:
        """The last goal ``update`` returned while engaged."""
        return self._last

    def set_motion_scale(self, scale: float) -> None:
        """Change the motion scale live; the next update re-anchors, so no jump.

        Raises:
            ValueError: If ``scale`` is not a positive finite number.
        """
        if not (math.isfinite(scale) and scale > 0):
            raise ValueError(f"motion scale must be > 0, got {scale}")
        self._scale = float(scale)
        self._reanchor = True

    def hold(self) -> None:
        """Input went stale: keep the goal and re-anchor on the next fresh sample."""
        self._reanchor = True
        self._restart_filters = True

    def disengage(self, reason: str) -> None:
        """Stop teleoperation; engaging again needs a fresh clutch press and release."""
        self._engaged = False
        self._clutched = False
        self._press_seen = False
        self._last = None
        self.disengage_reason = reason

    def _stylus_direction(self, sample: DeviceSample) -> tuple[float, float, float]:
        """``rotation_from_wxyz(q) @ stylus_axis``, on plain floats."""
        w, x, y, z = sample.q_wxyz.tolist()
        a0, a1, a2 = self._stylus_xyz
        return (
            (1 - 2 * (y * y + z * z)) * a0 + 2 * (x * y - w * z) * a1 + 2 * (x * z + w * y) * a2,
            2 * (x * y + w * z) * a0 + (1 - 2 * (x * x + z * z)) * a1 + 2 * (y * z - w * x) * a2,
            2 * (x * z - w * y) * a0 + 2 * (y * z + w * x) * a1 + (1 - 2 * (x * x + y * y)) * a2,
        )

    def _to_eye(self, v: Sequence[float]) -> tuple[float, float, float]:
        """``R_eye_device @ v`` on plain floats."""
        v0, v1, v2 = v
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = self._R_rows
        return (
            r00 * v0 + r01 * v1 + r02 * v2,
            r10 * v0 + r11 * v1 + r12 * v2,
            r20 * v0 + r21 * v1 + r22 * v2,
        )

    def _anchor(self, goal: GoalPose, p_dev: np.ndarray, d_dev: np.ndarray) -> None:
        self._anchor_goal = GoalPose(
            np.array(goal.p_eye, dtype=float), _unit(np.array(goal.dir_eye, dtype=float))
        )
        self._anchor_p_dev = p_dev.copy()
        self._anchor_d_eye = np.array(self._to_eye(d_dev.tolist()))
        self._reanchor = False

    def update(self, sample: DeviceSample, current_goal: GoalPose) -> TeleopGoal | None:
        """Process one validated sample.

        Args:
            sample: The newest accepted device sample.
            current_goal: The goal the robot is being driven to now; used
                only when the mapping (re-)anchors.

        Returns:
            The requested goal, or None while teleoperation is not engaged.
        """
        pressed = sample.clutch and not self._prev_clutch
        released = self._prev_clutch and not sample.clutch
        self._prev_clutch = sample.clutch
        d_raw = self._stylus_direction(sample)

        if not self._engaged:
            self._press_seen |= pressed
            if not (released and self._press_seen):
                return None
            self._engaged = True
            self._clutched = False
            self._press_seen = False
            self.disengage_reason = None
            self._reanchor = self._restart_filters = True

        if sample.clutch:
            self._clutched = True
            held = self._last or TeleopGoal(
                np.array(current_goal.p_eye, dtype=float),
                _unit(np.array(current_goal.dir_eye, dtype=float)),
                clutched=True,
                grip=sample.grip,
            )
            self._last = TeleopGoal(held.p_eye, held.dir_eye, clutched=True, grip=sample.grip)
            return self._last
        if self._clutched:
            # The hand moved while clutched: restart the filters where it is now.
            self._clutched = False
            self._reanchor = self._restart_filters = True
        if self._restart_filters:
            self.position_filter.reset(sample.p_m)
            self.direction_filter.reset(d_raw)
            self._restart_filters = False
        p_dev = self.position_filter.step(sample.p_m)
        d_dev = _unit(self.direction_filter.step(d_raw))
        if self._reanchor:
            self._anchor(current_goal, p_dev, d_dev)

        anchor = self._anchor_goal
        assert anchor is not None
        k = self._scale
        (d0, d1, d2), (a0, a1, a2) = p_dev.tolist(), self._anchor_p_dev.tolist()
        m0, m1, m2 = self._to_eye((d0 - a0, d1 - a1, d2 - a2))
        g0, g1, g2 = anchor.p_eye.tolist()
        p_eye = np.array((g0 + k * m0, g1 + k * m1, g2 + k * m2))
        dir_eye = _unit(
            rotate_by_swing(anchor.dir_eye, self._anchor_d_eye, self._to_eye(d_dev.tolist()))
        )
        self._last = TeleopGoal(p_eye, dir_eye, clutched=False, grip=sample.grip)
        return self._last
