"""Safety monitor: supervises forces, RCM, eye margin, joint limits and inputs each tick.

States, in increasing severity:

    NORMAL  nothing to report.
    WARN    a warning level is crossed (or a warn-level flag is set); motion is unrestricted.
            A note-level flag is reported with the warnings but changes no state.
    HALT    an alarm has latched; `filter_motion` refuses every motion except retraction along
            the shaft and, for a tip-force-only alarm, motion away from the tissue.
    ESTOP   the operator pressed stop; every motion is refused until `reset()`.

A threshold band trips at its level and clears only past the level minus the hysteresis
(plus, for "below" bands), so a noisy value near a threshold does not chatter. Alarms latch:
they stay latched after the value falls until `acknowledge()`, which clears exactly those
whose condition has cleared past the hysteresis level. NaN, and an infinity on the bad
side, are alarms.
Every state change, new latch and operator command is a `SafetyEvent`, kept in a bounded
log that each `SafetyStatus` carries as a tuple.
"""

from __future__ import annotations

import math
from collections import deque
from types import MappingProxyType

import numpy as np
import numpy.typing as npt

from server.safety.monitor_io import (
    ConditionReport,
    LatchedAlarm,
    MotionDecision,
    SafetyEvent,
    SafetyInputs,
    SafetyState,
    SafetyStatus,
)
from server.safety.thresholds import Level, SafetyConfig, ThresholdBand


class SafetyMonitor:
    """State machine NORMAL -> WARN -> HALT -> ESTOP over `SafetyInputs`; see module doc."""

    def __init__(self, config: SafetyConfig | None = None) -> None:
        """Start in NORMAL with an empty log.

        Args:
            config: Thresholds and policy; defaults when None.
        """
        self.config = config or SafetyConfig()
        self._t = 0.0
        self._inputs: SafetyInputs | None = None
        self._state = SafetyState.NORMAL
        self._estop = False
        self._warn_active: set[str] = set()
        self._latched: dict[str, LatchedAlarm] = {}
        self._alarms: tuple[ConditionReport, ...] = ()
        self._warnings: tuple[ConditionReport, ...] = ()
        self._events: deque[SafetyEvent] = deque(maxlen=self.config.event_log_size)
        self._events_tuple: tuple[SafetyEvent, ...] | None = None
        self._event_seq = 0

    @property
    def state(self) -> SafetyState:
        """Current state."""
        return self._state

    @property
    def status(self) -> SafetyStatus:
        """Current status (immutable snapshot)."""
        return SafetyStatus(
            t=self._t,
            state=self._state,
            alarms=self._alarms,
            warnings=self._warnings,
            latched=tuple(self._latched.values()),
            events=self._event_log(),
        )

    def _event_log(self) -> tuple[SafetyEvent, ...]:
        """The event log as a tuple, rebuilt only when an event is added (not every tick)."""
        if self._events_tuple is None:
            self._events_tuple = tuple(self._events)
        return self._events_tuple

    def update(self, t: float, inputs: SafetyInputs) -> SafetyStatus:
        """Evaluate one tick.

        Args:
            t: Time, s; must not decrease.
            inputs: This tick's measurements and flags.

        Returns:
            The new status.
        """
        if t < self._t:
            raise ValueError(f"time went backwards: {t} < {self._t}")
        self._t = t
        self._inputs = inputs
        alarms, warnings = self._evaluate(inputs)
        self._alarms, self._warnings = tuple(alarms), tuple(warnings)
        new = [a for a in alarms if a.name not in self._latched]
        for a in new:
            self._latched[a.name] = LatchedAlarm(a.name, t, a.value, a.message)
        if new:
            cause = "alarm: " + "; ".join(a.message for a in new)
        elif warns := [w for w in warnings if w.level != "note"]:
            cause = "warning: " + "; ".join(w.message for w in warns)
        else:
            cause = "warnings cleared"
        self._transition(cause, force_event=bool(new))
        return self.status

    def estop(self, reason: str = "operator emergency stop") -> SafetyStatus:
        """Enter ESTOP: every motion is refused until `reset()`."""
        self._estop = True
        self._transition(f"estop: {reason}", force_event=True)
        return self.status

    def note(self, cause: str) -> None:
        """Log an event that changes no state: a command worth remembering beside the alarms
        (the RCM policy a moving eye switched)."""
        self._transition(cause, force_event=True)

    def reset(self) -> SafetyStatus:
        """Leave ESTOP. Latched alarms stay latched (HALT) until acknowledged."""
        was = self._estop
        self._estop = False
        self._transition("reset" if was else "reset (not in ESTOP)", force_event=True)
        return self.status

    def acknowledge(self) -> SafetyStatus:
        """Clear the latched alarms whose condition has cleared past its hysteresis level.

        Alarms whose condition is still present stay latched; the event says which.
        """
        cleared = [n for n in self._latched if self._condition_cleared(n)]
        kept = [n for n in self._latched if n not in cleared]
        for n in cleared:
            del self._latched[n]
        cause = "acknowledge: cleared " + (", ".join(cleared) or "nothing")
        if kept:
            cause += "; still active: " + ", ".join(kept)
        self._transition(cause, force_event=True)
        return self.status

    def filter_motion(
        self, dp_world_tip: npt.ArrayLike, d_insertion_m: float, *, u_world_tool: npt.ArrayLike
    ) -> MotionDecision:
        """Decide how much of a proposed motion the control loop may execute.

        NORMAL and WARN allow everything; ESTOP refuses everything. In HALT a pure retraction
        (d_insertion_m < 0, tip moving along -u_world_tool) is allowed; if the only latched
        alarm is the tip force and the tip moves within `away_cone_deg` of the last tip force
        direction (away from the tissue) the motion is allowed; otherwise only the
        proposal's retraction component is (none when it does not retract).

        Args:
            dp_world_tip: Proposed tip displacement this tick, m, shape (3,).
            d_insertion_m: Proposed change of insertion depth along the shaft, m.
            u_world_tool: Direction the tool points (into the eye, -z of the shaft frames).

        Returns:
            The decision, with the displacement and insertion change to execute.
        """
        dp = np.asarray(dp_world_tip, dtype=float)
        u = np.asarray(u_world_tool, dtype=float)
        u_norm = math.sqrt(float(u @ u)) if u.shape == (3,) else 0.0
        if dp.shape != (3,) or u_norm == 0.0:
            raise ValueError("dp_world_tip and u_world_tool must be 3-vectors, u non-zero")
        u = u / u_norm
        if self._state == SafetyState.ESTOP:
            return MotionDecision("refuse", np.zeros(3), 0.0, "ESTOP: all motion frozen")
        if self._state < SafetyState.HALT:
            return MotionDecision("allow", dp.copy(), d_insertion_m, self._state.name)
        latched = ", ".join(self._latched)
        w = dp - d_insertion_m * u
        lateral = math.sqrt(float(w @ w))
        if d_insertion_m < 0.0 and lateral <= self.config.retraction_lateral_ratio * abs(
            d_insertion_m
        ):
            return MotionDecision("allow", dp.copy(), d_insertion_m, f"HALT ({latched}): retract")
        if self._moves_away_from_tip_force(dp):
            return MotionDecision(
                "allow", dp.copy(), d_insertion_m, "HALT (tip_force): moving away from tissue"
            )
        if d_insertion_m < 0.0:
            return MotionDecision(
                "retract_only",
                d_insertion_m * u,
                d_insertion_m,
                f"HALT ({latched}): only the retraction along the shaft is executed",
            )
        return MotionDecision(
            "refuse", np.zeros(3), 0.0, f"HALT ({latched}): only retraction is allowed"
        )

    def _moves_away_from_tip_force(self, dp: np.ndarray) -> bool:
        if set(self._latched) != {"tip_force"} or self._inputs is None:
            return False
        f = self._inputs.f_world_tip
        if f is None or not np.isfinite(f).all():
            return False
        f_norm = math.sqrt(float(f @ f))
        if f_norm == 0.0:
            return False
        norm = math.sqrt(float(dp @ dp))
        cos_limit = math.cos(math.radians(self.config.away_cone_deg))
        return norm > 0.0 and float(dp @ f) / (norm * f_norm) >= cos_limit

    def _bands(self, inputs: SafetyInputs) -> list[tuple[str, ThresholdBand, float, str]]:
        c = self.config
        return [
            ("tip_force", c.tip_force_mN, inputs.tip_force_mN, "mN"),
            ("sclera_force", c.sclera_force_mN, inputs.sclera_force_mN, "mN"),
            ("rcm_error", c.rcm_error_mm, inputs.rcm_error_mm, "mm"),
            ("eye_margin", c.eye_margin_mm, inputs.eye_margin_mm, "mm"),
            ("joint_limit", c.joint_limit_fraction, inputs.joint_limit_fraction, "of range"),
        ]

    def _flags(self, inputs: SafetyInputs) -> list[tuple[str, Level, bool, str]]:
        c = self.config
        return [
            (
                "estimator_fault",
                c.estimator_fault_level,
                inputs.estimator_fault,
                inputs.estimator_fault_reason or "force estimator fault",
            ),
            (
                "input_fault",
                c.input_fault_level,
                inputs.input_fault,
                inputs.input_fault_reason or "operator input fault",
            ),
            (
                "foreign_stream",
                c.foreign_stream_level,
                inputs.foreign_stream,
                inputs.foreign_stream_reason or "foreign input stream ignored",
            ),
            (
                "input_lost",
                c.input_lost_level,
                inputs.input_lost,
                (
                    f"Omni lost: {inputs.input_lost_reason or 'no input'}; teleoperation "
                    "disengaged, the tool holds"
                )
                if inputs.input_lost
                else "",  # Formatted only when raised: this list is built every tick.
            ),
            ("ik_guard", c.ik_guard_level, inputs.ik_guard, inputs.ik_guard_reason or "IK guard"),
            (
                "low_observability",
                c.low_observability_level,
                inputs.low_observability,
                "tip force magnitude unobservable (contact normal near the shaft axis)",
            ),
        ]

    def _evaluate(
        self, inputs: SafetyInputs
    ) -> tuple[list[ConditionReport], list[ConditionReport]]:
        alarms: list[ConditionReport] = []
        warnings: list[ConditionReport] = []
        for name, band, value, unit in self._bands(inputs):
            bound = "≥" if band.trip == "above" else "≤"
            # The joint-limit band names its joint (the loop says which, once it is near).
            joint = name == "joint_limit" and inputs.joint_limit_joint
            name_text = f"{name}: {inputs.joint_limit_joint}," if joint else name
            if band.crosses(value, band.alarm):
                msg = f"{name_text} {value:.3g} {unit} {bound} alarm {band.alarm:g}"
                alarms.append(ConditionReport(name, "alarm", value, msg))
            if band.crosses(value, band.warn) or (
                name in self._warn_active and not band.cleared(value, band.warn)
            ):
                self._warn_active.add(name)
                msg = f"{name_text} {value:.3g} {unit} {bound} warn {band.warn:g}"
                warnings.append(ConditionReport(name, "warn", value, msg))
            else:
                self._warn_active.discard(name)
        for name, level, active, msg in self._flags(inputs):
            if active:
                report = ConditionReport(name, level, 1.0, msg)
                (alarms if level == "alarm" else warnings).append(report)
        return alarms, warnings

    def _condition_cleared(self, name: str) -> bool:
        if self._inputs is None:
            return False
        for band_name, band, value, _ in self._bands(self._inputs):
            if band_name == name:
                return band.cleared(value, band.alarm)
        return not any(n == name and active for n, _, active, _ in self._flags(self._inputs))

    def _transition(self, cause: str, *, force_event: bool) -> None:
        if self._estop:
            new = SafetyState.ESTOP
        elif self._latched:
            new = SafetyState.HALT
        elif any(w.level != "note" for w in self._warnings):
            new = SafetyState.WARN
        else:
            new = SafetyState.NORMAL
        if new != self._state or force_event:
            values = self._inputs.values() if self._inputs is not None else {}
            self._event_seq += 1
            self._events.append(
                SafetyEvent(
                    self._t, self._state, new, cause, MappingProxyType(values), self._event_seq
                )
            )
            self._events_tuple = None
        self._state = new


__all__ = ["SafetyMonitor"]
