"""What the safety monitor reads and reports: its states, one tick's inputs, condition
reports, latched alarms, events, status and motion decisions."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from enum import IntEnum
from typing import Literal

import numpy as np

from server.safety.thresholds import Level

Verdict = Literal["allow", "retract_only", "refuse"]


class SafetyState(IntEnum):
    """Monitor state; larger is more restrictive."""

    NORMAL = 0
    WARN = 1
    HALT = 2
    ESTOP = 3


@dataclass(frozen=True)
class SafetyInputs:
    """Everything the monitor looks at in one tick.

    Attributes:
        tip_force_mN: Estimated tip force magnitude (ForceEstimate.tip_force_mN).
        sclera_force_mN: Estimated sclera force magnitude.
        estimator_fault: The force estimate is not trustworthy (not ForceEstimate.healthy).
        estimator_fault_reason: Why (ForceEstimate.fault_reason).
        low_observability: ForceEstimate.low_observability.
        rcm_error_mm: Distance of the shaft from the RCM point.
        eye_margin_mm: Distance of the tool to the eye's safe boundary.
        joint_limit_fraction: Min over joints of distance-to-limit / range.
        joint_limit_joint: Which joint that is and where, in words ("q2 (x stage) at 99.1 %
            of its range"); named in the joint-limit warning and alarm.
        ik_guard: The IK guard fired this tick.
        ik_guard_reason: Why.
        input_fault: The operator input is stale or invalid.
        input_fault_reason: Why.
        foreign_stream: Samples or a token of another input stream than the locked one.
        foreign_stream_reason: Which.
        input_lost: In omni mode, the locked input stream is lost (``InputState.LOST``).
        input_lost_reason: Why (the watchdog's reason).
        f_world_tip: Estimated tip force vector (N, world; force on the tool), used by
            `filter_motion` to tell motion away from the tissue; None if unknown.
    """

    tip_force_mN: float
    sclera_force_mN: float
    estimator_fault: bool = False
    estimator_fault_reason: str = ""
    low_observability: bool = False
    rcm_error_mm: float = 0.0
    eye_margin_mm: float = math.inf
    joint_limit_fraction: float = 0.5
    joint_limit_joint: str = ""
    ik_guard: bool = False
    ik_guard_reason: str = ""
    input_fault: bool = False
    input_fault_reason: str = ""
    foreign_stream: bool = False
    foreign_stream_reason: str = ""
    input_lost: bool = False
    input_lost_reason: str = ""
    f_world_tip: np.ndarray | None = None

    def values(self) -> dict[str, float]:
        """The numeric inputs, for event records."""
        return {
            "tip_force_mN": self.tip_force_mN,
            "sclera_force_mN": self.sclera_force_mN,
            "rcm_error_mm": self.rcm_error_mm,
            "eye_margin_mm": self.eye_margin_mm,
            "joint_limit_fraction": self.joint_limit_fraction,
        }


@dataclass(frozen=True)
class ConditionReport:
    """A condition at warn or alarm level in the current tick.

    Attributes:
        name: Condition name, e.g. "tip_force" or "estimator_fault".
        level: "note", "warn" or "alarm" (notes are listed with the warnings).
        value: The monitored value (1.0 for a set flag).
        message: Human-readable explanation.
    """

    name: str
    level: Level
    value: float
    message: str


@dataclass(frozen=True)
class LatchedAlarm:
    """An alarm that latched and has not been acknowledged yet.

    Attributes:
        name: Condition name.
        t: When it latched, s.
        value: Value at latch time.
        message: Explanation at latch time.
    """

    name: str
    t: float
    value: float
    message: str


@dataclass(frozen=True)
class SafetyEvent:
    """One entry of the event log.

    Attributes:
        t: Time, s (the last update's time for commands).
        from_state: State before.
        to_state: State after (equal to from_state for a latch or command without change).
        cause: What happened, human-readable.
        values: The numeric inputs at that time (read-only mapping).
        seq: 1 for the monitor's first event, +1 for each after: readers in other processes
            see each event once by its number, never by object identity.
    """

    t: float
    from_state: SafetyState
    to_state: SafetyState
    cause: str
    values: Mapping[str, float]
    seq: int = 0


@dataclass(frozen=True)
class SafetyStatus:
    """The monitor's output after an update or command.

    Attributes:
        t: Time of the last update, s.
        state: Current state.
        alarms: Conditions at alarm level in the last update.
        warnings: Conditions at warning level in the last update (hysteresis applied), and
            note-level flags (``level == "note"``), which do not make the state WARN.
        latched: Alarms latched until acknowledged.
        events: The bounded event log, oldest first.
    """

    t: float
    state: SafetyState
    alarms: tuple[ConditionReport, ...]
    warnings: tuple[ConditionReport, ...]
    latched: tuple[LatchedAlarm, ...]
    events: tuple[SafetyEvent, ...]


@dataclass(frozen=True)
class MotionDecision:
    """What the control loop may execute of a proposed motion.

    Attributes:
        verdict: "allow" (the proposal unchanged), "retract_only" (only the proposal's
            retraction along the shaft), "refuse" (nothing).
        dp_world_tip: Allowed tip displacement, m, shape (3,).
        d_insertion_m: Allowed insertion change, m (negative retracts).
        reason: Why, human-readable.
    """

    verdict: Verdict
    dp_world_tip: np.ndarray
    d_insertion_m: float
    reason: str
