"""Haptic device backends behind one interface (:class:`HapticDevice`)."""

from .base import Buttons, DeviceError, DeviceReading, DeviceUnavailable, HapticDevice
from .openhaptics import OpenHapticsDevice
from .replay import ReplayDevice, ReplayFileError
from .sim import ButtonPress, SimOmni, SimOmniConfig, parse_button_schedule

__all__ = [
    "ButtonPress",
    "Buttons",
    "DeviceError",
    "DeviceReading",
    "DeviceUnavailable",
    "HapticDevice",
    "OpenHapticsDevice",
    "ReplayDevice",
    "ReplayFileError",
    "SimOmni",
    "SimOmniConfig",
    "parse_button_schedule",
]
