"""Safety levels of displayed values and their colours (one palette for scene and panel)."""

from __future__ import annotations

import math
from typing import Literal

from server.safety import SafetyState, ThresholdBand

Level = Literal["normal", "warn", "alarm"]

RGB: dict[Level, tuple[int, int, int]] = {
    "normal": (46, 160, 67),
    "warn": (235, 150, 0),
    "alarm": (214, 40, 40),
}

GREY: tuple[int, int, int] = (128, 128, 128)
"""Stale data: whatever its level, a value no longer measured is drawn grey."""

STATE_RGB: dict[SafetyState, tuple[int, int, int]] = {
    SafetyState.NORMAL: RGB["normal"],
    SafetyState.WARN: RGB["warn"],
    SafetyState.HALT: RGB["alarm"],
    SafetyState.ESTOP: (140, 20, 20),
}

STATE_NOTIFICATION_COLOR: dict[SafetyState, Literal["green", "yellow", "red"]] = {
    SafetyState.NORMAL: "green",
    SafetyState.WARN: "yellow",
    SafetyState.HALT: "red",
    SafetyState.ESTOP: "red",
}


def level_of(value: float, band: ThresholdBand) -> Level:
    """The band's level of ``value`` without hysteresis (display only; NaN is an alarm)."""
    if math.isnan(value):
        return "alarm"
    if band.crosses(value, band.alarm):
        return "alarm"
    if band.crosses(value, band.warn):
        return "warn"
    return "normal"


def css(rgb: tuple[int, int, int]) -> str:
    return f"rgb({rgb[0]},{rgb[1]},{rgb[2]})"
