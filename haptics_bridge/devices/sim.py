"""Simulated Phantom Omni: scripted motion, optional tremor, scripted buttons.

Positions are pure functions of time, so a run is reproducible from its seed
regardless of loop jitter:

* ``hold``: the stylus rests at the workspace centre.
* ``circle``: from 0.8 s (after the default clutch click), over 2 s, the hand goes 30 mm
  down (3.5 mm deeper in the eye at the default scale) while it opens a circle to 10 mm
  radius (1.15 mm at the tip) in the horizontal x-z plane, 0.25 Hz: from the home pose the
  tool circles deep in the eye, within the stages' travel.
* ``figure8``: Lissajous 1:2, 40 mm wide (x), 25 mm tall (y), 1/6 Hz.
* ``random``: band-limited random motion (four sinusoids per axis, 0.05-0.6 Hz,
  random phases) bounded by +/-40 x 30 x 20 mm.

Moving motions also tilt the stylus slowly (+/-0.2 rad about x and y).

Tremor (optional) is a sum of sinusoids between 8 and 12 Hz on each axis with
seeded random frequencies, phases and weights, scaled so the RMS length of the
3D tremor displacement is ``tremor_rms_m``. The default, 0.87 mm at the device,
becomes ~100 µm at the instrument tip after the default motion scale 0.115.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from .base import Buttons, DeviceReading, HapticDevice

Motion = Literal["hold", "circle", "figure8", "random"]
MOTIONS: tuple[Motion, ...] = ("hold", "circle", "figure8", "random")
ButtonName = Literal["clutch", "grip"]

DEFAULT_MOTION_SCALE = 0.115
"""Seed's scale (0.015 m eye / 0.13 m Omni); used to express tremor at the tip."""

DEFAULT_TREMOR_TIP_RMS_M = 100e-6
"""Physiological tremor at the instrument tip, RMS (50-200 µm in the literature)."""


@dataclass(frozen=True)
class ButtonPress:
    """One press of a button held from ``t_down_s`` to ``t_up_s`` (seconds)."""

    button: ButtonName
    t_down_s: float
    t_up_s: float

    def __post_init__(self) -> None:
        if not 0.0 <= self.t_down_s < self.t_up_s:
            raise ValueError(f"press of {self.button} needs 0 <= down < up, got {self}")


DEFAULT_BUTTON_SCHEDULE: tuple[ButtonPress, ...] = (ButtonPress("clutch", 0.5, 0.7),)
"""Click the clutch once shortly after start so the server's teleop engages."""


def parse_button_schedule(text: str) -> tuple[ButtonPress, ...]:
    """Parse ``"clutch:0.5-0.7,grip:2-3"`` into presses (empty text: no presses).

    Raises:
        ValueError: On an unknown button or a malformed interval.
    """
    presses: list[ButtonPress] = []
    for item in filter(None, (s.strip() for s in text.split(","))):
        try:
            name, interval = item.split(":")
            down, up = (float(x) for x in interval.split("-"))
        except ValueError:
            raise ValueError(
                f"bad button press {item!r}: use NAME:DOWN-UP, e.g. clutch:0.5-0.7"
            ) from None
        if name == "clutch":
            presses.append(ButtonPress("clutch", down, up))
        elif name == "grip":
            presses.append(ButtonPress("grip", down, up))
        else:
            raise ValueError(f"unknown button {name!r}: use clutch or grip")
    return tuple(presses)


@dataclass(frozen=True)
class SimOmniConfig:
    """Settings of the simulated Omni.

    Attributes:
        motion: Scripted motion.
        tremor: Add 8-12 Hz tremor.
        tremor_rms_m: RMS length of the tremor displacement at the device.
        seed: Seed for the random motion and the tremor.
        buttons: Scripted button presses, times in seconds since start.
        center_m: Workspace centre in the device frame.
    """

    motion: Motion = "hold"
    tremor: bool = False
    tremor_rms_m: float = DEFAULT_TREMOR_TIP_RMS_M / DEFAULT_MOTION_SCALE
    seed: int = 0
    buttons: tuple[ButtonPress, ...] = DEFAULT_BUTTON_SCHEDULE
    center_m: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if self.motion not in MOTIONS:
            raise ValueError(f"unknown motion {self.motion!r}: use one of {MOTIONS}")
        if not self.tremor_rms_m >= 0.0:
            raise ValueError("tremor_rms_m must be >= 0")


@dataclass
class _SinusoidBank:
    """Per-axis sums of sinusoids: x_k(t) = sum_i a_ki sin(2 pi f_ki t + phi_ki)."""

    amplitude: np.ndarray  # (3, n)
    freq_hz: np.ndarray  # (3, n)
    phase: np.ndarray  # (3, n)

    def __call__(self, t_s: float) -> np.ndarray:
        return np.sum(self.amplitude * np.sin(2 * np.pi * self.freq_hz * t_s + self.phase), axis=1)


def _tremor_bank(rng: np.random.Generator, rms_m: float, n: int = 4) -> _SinusoidBank:
    freq = rng.uniform(8.0, 12.0, size=(3, n))
    phase = rng.uniform(0.0, 2 * np.pi, size=(3, n))
    weight = rng.uniform(0.5, 1.0, size=(3, n))
    # Mean square of sum_i a_i sin(.) with distinct f_i is sum_i a_i^2 / 2.
    amplitude = weight * rms_m / math.sqrt(np.sum(weight**2) / 2.0)
    return _SinusoidBank(amplitude, freq, phase)


def _random_motion_bank(rng: np.random.Generator, n: int = 4) -> _SinusoidBank:
    bound_m = np.array([0.040, 0.030, 0.020])
    weight = rng.uniform(0.5, 1.0, size=(3, n))
    # Amplitudes per axis sum to the bound, so the bound is never exceeded.
    amplitude = weight / weight.sum(axis=1, keepdims=True) * bound_m[:, None]
    freq = rng.uniform(0.05, 0.6, size=(3, n))
    phase = rng.uniform(0.0, 2 * np.pi, size=(3, n))
    return _SinusoidBank(amplitude, freq, phase)


def _quat_tilt(pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """Quaternion of Rot(y, yaw) * Rot(x, pitch), wxyz."""
    cy, sy = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
    cp, sp = math.cos(pitch_rad / 2), math.sin(pitch_rad / 2)
    # (cy + sy j)(cp + sp i) = cy cp + cy sp i + sy cp j - sy sp k
    return np.array([cy * cp, cy * sp, sy * cp, -sy * sp])


@dataclass
class _ForceStats:
    count: int = 0
    last_N: float = 0.0
    max_N: float = 0.0
    sum_sq: float = 0.0
    nonzero: int = 0


class SimOmni(HapticDevice):
    """A simulated Omni driven by a clock; forces are recorded, not rendered.

    Args:
        config: Motion, tremor and button script.
    """

    def __init__(self, config: SimOmniConfig | None = None) -> None:
        self.config = config or SimOmniConfig()
        rng = np.random.default_rng(self.config.seed)
        self._center = np.asarray(self.config.center_m, dtype=float)
        self._random = _random_motion_bank(rng)
        self._tremor = _tremor_bank(rng, self.config.tremor_rms_m) if self.config.tremor else None
        self._force = _ForceStats()

    def voluntary_position(self, t_s: float) -> np.ndarray:
        """Scripted position without tremor, device frame, metres."""
        motion = self.config.motion
        if motion == "hold":
            offset = np.zeros(3)
        elif motion == "circle":
            w = 2 * np.pi * 0.25 * t_s
            # The hand holds still through the default clutch click (0.5-0.7 s).
            u = min(max((t_s - 0.8) / 2.0, 0.0), 1.0)
            ramp = 0.5 * (1.0 - math.cos(math.pi * u))
            r = 0.010 * ramp
            offset = np.array([r * math.sin(w), -0.030 * ramp, r * math.cos(w)])
        elif motion == "figure8":
            w = 2 * np.pi * t_s / 6.0
            offset = np.array([0.040 * math.sin(w), 0.025 * math.sin(2 * w), 0.0])
        else:
            offset = self._random(t_s)
        return self._center + offset

    def tremor_displacement(self, t_s: float) -> np.ndarray:
        """Injected tremor at ``t_s`` (zeros when tremor is off), metres."""
        if self._tremor is None:
            return np.zeros(3)
        return self._tremor(t_s)

    def buttons(self, t_s: float) -> Buttons:
        """Scripted button states at ``t_s``."""
        held = {p.button for p in self.config.buttons if p.t_down_s <= t_s < p.t_up_s}
        return Buttons(clutch="clutch" in held, grip="grip" in held)

    def read(self, t_s: float) -> DeviceReading:
        p = self.voluntary_position(t_s) + self.tremor_displacement(t_s)
        if self.config.motion == "hold":
            q = np.array([1.0, 0.0, 0.0, 0.0])
        else:
            q = _quat_tilt(
                0.2 * math.sin(2 * np.pi * 0.15 * t_s), 0.2 * math.sin(2 * np.pi * 0.1 * t_s)
            )
        return DeviceReading(p, q, self.buttons(t_s))

    def render_force(self, f_N: npt.ArrayLike) -> None:
        magnitude = float(np.linalg.norm(np.asarray(f_N, dtype=float)))
        s = self._force
        s.count += 1
        s.last_N = magnitude
        s.max_N = max(s.max_N, magnitude)
        s.sum_sq += magnitude**2
        s.nonzero += magnitude > 0.0

    def stats(self) -> dict[str, Any]:
        s = self._force
        return {
            "motion": self.config.motion,
            "tremor": self.config.tremor,
            "force_rendered_nonzero": s.nonzero,
            "force_rendered_last_N": round(s.last_N, 6),
            "force_rendered_max_N": round(s.max_N, 6),
            "force_rendered_rms_N": round(math.sqrt(s.sum_sq / s.count), 6) if s.count else 0.0,
        }
