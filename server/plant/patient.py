"""The patient's eye motion: the orbit's rest pose as a function of time (the plant's part).

The globe turns about its centre (``server/model/mjcf.py``: three hinges on the orbit's
spring-damper, ``OrbitConfig``). The patient moves the orbit's rest pose (the spring's
reference), and the globe follows through the spring-damper, against the tool's sclera
force. The eye frame the controller maps its goals through is ``server.model.eye.EyeFrame``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from server.protocol.commands import EYE_MOTIONS

MOTIONS = EYE_MOTIONS


@dataclass(frozen=True)
class PatientMotionConfig:
    """The scripted patient motion: the orbit's rest pose as a function of time.

    Axes are world axes at the registered pose (gimbal angles of the orbit's hinges). About
    y the port (straight above the centre) moves along x; about x, along y. A turn about z
    (the port's own axis) does not move the port and is left out.
    """

    motion: str = "still"
    """One of ``MOTIONS``."""
    drift_deg: float = 3.0
    drift_s: float = 8.0
    """The drift ramps (smoothly) to ``drift_deg`` about ``drift_axis`` over this time."""
    drift_axis: tuple[float, float, float] = (0.0, 1.0, 0.0)
    oscillation_deg: float = 1.0
    oscillation_hz: float = 0.25
    oscillation_axis: tuple[float, float, float] = (1.0, 0.0, 0.0)
    saccade_deg: float = 5.0
    saccade_at_s: float = 9.0
    """When the saccade-like step starts (in ``scripted``; ``saccade`` alone starts at 0.5 s)."""
    saccade_s: float = 0.05
    """Its duration: a minimum-jerk step."""
    saccade_axis: tuple[float, float, float] = (0.0, 1.0, 0.0)


def _ramp(x: float) -> float:
    """Minimum-jerk step 0 → 1 over x in [0, 1]."""
    x = min(max(x, 0.0), 1.0)
    return x * x * x * (10.0 + x * (-15.0 + 6.0 * x))


class PatientMotion:
    """The orbit's rest pose (gimbal angles, rad) at time ``t`` since the motion started."""

    def __init__(self, config: PatientMotionConfig):
        if config.motion not in MOTIONS:
            raise ValueError(f"patient motion must be one of {', '.join(MOTIONS)}")
        self.config = config
        self.motion = config.motion
        self.t0 = 0.0

    def start(self, motion: str, t: float) -> None:
        if motion not in MOTIONS:
            raise ValueError(f"patient motion must be one of {', '.join(MOTIONS)}")
        self.motion, self.t0 = motion, t

    def rest_angles(self, t: float) -> np.ndarray:
        c, m = self.config, self.motion
        s = t - self.t0
        out = np.zeros(3)
        if m == "still":
            return out
        deg = math.pi / 180.0
        if m in ("drift", "scripted"):
            out += c.drift_deg * deg * _ramp(s / c.drift_s) * np.asarray(c.drift_axis)
        if m in ("oscillation", "scripted"):
            w = 2.0 * math.pi * c.oscillation_hz
            out += c.oscillation_deg * deg * math.sin(w * s) * np.asarray(c.oscillation_axis)
        if m in ("saccade", "scripted"):
            at = c.saccade_at_s if m == "scripted" else 0.5
            out += c.saccade_deg * deg * _ramp((s - at) / c.saccade_s) * np.asarray(c.saccade_axis)
        return out


__all__ = ["MOTIONS", "PatientMotion", "PatientMotionConfig"]
