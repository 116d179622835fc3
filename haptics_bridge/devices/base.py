"""The small interface every haptic device backend implements."""

from __future__ import annotations

import abc
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt


class DeviceError(RuntimeError):
    """A device backend cannot deliver input (the bridge exits non-zero)."""


class DeviceUnavailable(DeviceError):
    """The device, its driver or its library is missing or failed to open."""


class Buttons(NamedTuple):
    """Stylus button states.

    Attributes:
        clutch: Clutch held: the robot goal holds while the operator repositions.
        grip: Grip (second stylus button) held.
    """

    clutch: bool = False
    grip: bool = False


class DeviceReading(NamedTuple):
    """One read of the device, unpackable as ``p_m, q_wxyz, buttons``.

    Attributes:
        p_m: Stylus position in the device frame, metres, shape (3,).
        q_wxyz: Stylus orientation in the device frame, unit quaternion, shape (4,).
        buttons: Button states.
    """

    p_m: np.ndarray
    q_wxyz: np.ndarray
    buttons: Buttons


class HapticDevice(abc.ABC):
    """A pose source that may render force.

    The device frame follows OpenHaptics: x to the operator's right, y up,
    z toward the operator, origin near the centre of the workspace. The
    stylus tip points along -z of the stylus frame.
    """

    @abc.abstractmethod
    def read(self, t_s: float) -> DeviceReading:
        """Read the current pose and buttons.

        Args:
            t_s: Seconds since the bridge started its loop. Scripted and
                recorded devices use it as their clock; a real device ignores it.
        """

    @abc.abstractmethod
    def render_force(self, f_N: npt.ArrayLike) -> None:
        """Command a force on the stylus, device frame, newtons (already saturated)."""

    @property
    def finished(self) -> bool:
        """True when the source has no more input (end of a recording)."""
        return False

    def stats(self) -> dict[str, Any]:
        """Backend-specific counters for the bridge's status lines."""
        return {}

    def close(self) -> None:  # noqa: B027 (optional hook, most backends hold nothing)
        """Release the device; called once at shutdown after a zero force."""
