"""Thresholds and policy of the safety monitor: the threshold bands and their configuration."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

Level = Literal["note", "warn", "alarm"]
"""A flag's level: "note" is reported (with the warnings) but leaves the state alone."""


class InvalidSafetyConfig(ValueError):
    """Raised when a threshold band or the monitor configuration is inconsistent."""


@dataclass(frozen=True)
class ThresholdBand:
    """Warn and alarm levels of one monitored value, with hysteresis.

    Attributes:
        warn: Warning level.
        alarm: Alarm level.
        hysteresis: How far past a level the value must return to clear it (same unit).
        trip: "above" when large values are bad (forces), "below" when small ones are
            (margins).
    """

    warn: float
    alarm: float
    hysteresis: float
    trip: Literal["above", "below"] = "above"

    def __post_init__(self) -> None:
        if self.hysteresis < 0.0:
            raise InvalidSafetyConfig(f"hysteresis must be >= 0, got {self.hysteresis}")
        ordered = self.warn <= self.alarm if self.trip == "above" else self.warn >= self.alarm
        if not ordered:
            raise InvalidSafetyConfig(
                f"warn {self.warn} must come before alarm {self.alarm} for trip '{self.trip}'"
            )

    def crosses(self, value: float, level: float) -> bool:
        """True when value is at or past level (NaN always crosses)."""
        if math.isnan(value):
            return True
        return value >= level if self.trip == "above" else value <= level

    def cleared(self, value: float, level: float) -> bool:
        """True when value is back past level by more than the hysteresis (never for NaN)."""
        if math.isnan(value):
            return False
        if self.trip == "above":
            return value < level - self.hysteresis
        return value > level + self.hysteresis


@dataclass(frozen=True)
class SafetyConfig:
    """Thresholds and policy of the safety monitor.

    Attributes:
        tip_force_mN: Tip force; 7.5 mN is the retinal damage level (Gupta et al. 1999).
        sclera_force_mN: Sclera force; the project's range is 100-150 mN (Patel et al. 2019
            measured mean sclera forces of 134-146 mN ex vivo).
        rcm_error_mm: Shaft distance from the sclerotomy (RCM) point.
        eye_margin_mm: Distance from the tool to the eye's safe boundary (trips below).
            It agrees with the planner: goal shaping holds the tip ``ik.shaping.goal_margin_m``
            (0.30 mm) inside the retina, the IK's hard floor is ``ik.eye_margin_m`` (0.20 mm).
            The warning is at the floor (the tool was pushed there: the eye moved, a press),
            its clearing (warn + hysteresis, 0.25 mm) below the shaping margin, so a tip
            held where the planner puts it is NORMAL; the alarm is past the floor.
        joint_limit_fraction: Smallest joint distance to its nearest limit, as a fraction of
            the joint's range (0 at the limit; trips below).
        ik_guard_level: Level of the IK guard flag (the IK rejected or clamped a step).
        input_fault_level: Level of the input fault flag (stale or invalid operator input).
        foreign_stream_level: Level of "a second input stream is on the bus" (its samples
            are ignored: a warning, never an alarm, so it cannot halt the robot).
        input_lost_level: Level of "the Omni is lost" in omni mode (its bridge's token went
            away or its stream went silent or slow past the watchdog's limits): teleoperation
            has disengaged and the tool holds; "alarm" halts as well.
        estimator_fault_level: Level of an FBG estimator fault (NaN, dead grating, ...).
        low_observability_level: Level of "tip force magnitude unobservable": a note by
            default (the force is a lower bound then, not a hazard; it comes and goes during
            ordinary motion and would otherwise keep the state at WARN).
        retraction_lateral_ratio: A motion counts as pure retraction when its tip
            displacement off the shaft axis is at most this fraction of the retraction.
        away_cone_deg: Under a tip-force-only alarm, a tip motion within this angle of the
            tip force direction (away from the tissue) is allowed.
        event_log_size: Number of events kept.
    """

    tip_force_mN: ThresholdBand = field(default_factory=lambda: ThresholdBand(5.0, 7.5, 0.5))
    sclera_force_mN: ThresholdBand = field(
        default_factory=lambda: ThresholdBand(100.0, 120.0, 10.0)
    )
    rcm_error_mm: ThresholdBand = field(default_factory=lambda: ThresholdBand(0.03, 0.05, 0.005))
    eye_margin_mm: ThresholdBand = field(
        default_factory=lambda: ThresholdBand(0.2, 0.1, 0.05, trip="below")
    )
    joint_limit_fraction: ThresholdBand = field(
        default_factory=lambda: ThresholdBand(0.05, 0.01, 0.01, trip="below")
    )
    ik_guard_level: Level = "warn"
    input_fault_level: Level = "alarm"
    foreign_stream_level: Level = "warn"
    input_lost_level: Level = "warn"
    estimator_fault_level: Level = "alarm"
    low_observability_level: Level = "note"
    retraction_lateral_ratio: float = 0.05
    away_cone_deg: float = 60.0
    event_log_size: int = 256

    def __post_init__(self) -> None:
        if self.event_log_size < 1:
            raise InvalidSafetyConfig("event_log_size must be at least 1")

    @property
    def joint_keepout_fraction(self) -> float:
        """How close to a limit the planner may take a stage joint, as a fraction of its
        range: past the alarm band by its hysteresis, so the IK's own motion never raises
        the joint-limit alarm (the warn band stays reachable: it is a warning)."""
        band = self.joint_limit_fraction
        return band.alarm + band.hysteresis
