"""Safety supervision: the monitor's state machine, thresholds and motion filter."""

from __future__ import annotations

from .monitor import (
    ConditionReport,
    InvalidSafetyConfig,
    LatchedAlarm,
    MotionDecision,
    SafetyConfig,
    SafetyEvent,
    SafetyInputs,
    SafetyMonitor,
    SafetyState,
    SafetyStatus,
    ThresholdBand,
)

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
