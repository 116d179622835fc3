"""Safety supervision: the monitor's state machine, thresholds and motion filter."""

from __future__ import annotations

from .monitor import SafetyMonitor
from .monitor_io import (
    ConditionReport,
    LatchedAlarm,
    MotionDecision,
    SafetyEvent,
    SafetyInputs,
    SafetyState,
    SafetyStatus,
)
from .thresholds import InvalidSafetyConfig, SafetyConfig, ThresholdBand

__all__ = [
    "ConditionReport",
    "InvalidSafetyConfig",
    "LatchedAlarm",
    "MotionDecision",
    "SafetyConfig",
    "SafetyEvent",
    "SafetyInputs",
    "SafetyMonitor",
    "SafetyState",
    "SafetyStatus",
    "ThresholdBand",
]
