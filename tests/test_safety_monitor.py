"""Safety monitor: states, latching, hysteresis, acknowledgement, motion filter, ESTOP."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from server.plant.fbg import FbgSimulator, GratingFault, ToolLoads
from server.safety import (
    InvalidSafetyConfig,
    SafetyConfig,
    SafetyInputs,
    SafetyMonitor,
    SafetyState,
    ThresholdBand,
)
from server.sensing import ForceEstimate, ForceEstimator, ToolGeometry

U_TOOL = np.array([0.0, 0.0, -1.0])
"""The tool points down (-z of the shaft frame)."""
F_RETINA = np.array([0.0, 0.003, 0.007])
"""A tip force pushing the tool back up and sideways (the retina's reaction)."""


def quiet(**changes: object) -> SafetyInputs:
    return dataclasses.replace(SafetyInputs(tip_force_mN=1.0, sclera_force_mN=20.0), **changes)


def halted_on_tip_force() -> SafetyMonitor:
    monitor = SafetyMonitor()
    monitor.update(0.0, quiet(tip_force_mN=8.0, f_world_tip=F_RETINA))
    assert monitor.state == SafetyState.HALT
    return monitor


def test_warning_has_hysteresis_and_does_not_latch() -> None:
    monitor = SafetyMonitor()
    states = [
        monitor.update(0.1 * k, quiet(tip_force_mN=f)).state
        for k, f in enumerate([4.9, 5.0, 4.7, 4.6, 4.4, 5.2])
    ]
    W, N = SafetyState.WARN, SafetyState.NORMAL
    assert states == [N, W, W, W, N, W]
    assert monitor.status.warnings[0].name == "tip_force"


def test_alarm_latches_until_acknowledged_below_hysteresis() -> None:
    monitor = SafetyMonitor()
    monitor.update(0.0, quiet(tip_force_mN=3.0))
    status = monitor.update(0.1, quiet(tip_force_mN=7.6))
    assert status.state == SafetyState.HALT
    assert [(a.name, a.t, a.value) for a in status.latched] == [("tip_force", 0.1, 7.6)]
    event = status.events[-1]
    assert (event.from_state, event.to_state) == (SafetyState.NORMAL, SafetyState.HALT)
    assert "tip_force" in event.cause and event.values["tip_force_mN"] == 7.6
    # The force drops below the alarm level but stays in its hysteresis band: still latched.
    assert monitor.update(0.2, quiet(tip_force_mN=7.0)).state == SafetyState.HALT
    status = monitor.acknowledge()
    assert status.state == SafetyState.HALT and "still active: tip_force" in status.events[-1].cause
    # Below 7.5 - 0.5 mN: acknowledgement clears it; 6 mN is still a warning.
    monitor.update(0.3, quiet(tip_force_mN=6.0))
    assert monitor.state == SafetyState.HALT
    status = monitor.acknowledge()
    assert status.state == SafetyState.WARN and not status.latched
    assert monitor.update(0.4, quiet(tip_force_mN=1.0)).state == SafetyState.NORMAL


def test_a_brief_spike_stays_latched_without_acknowledgement() -> None:
    monitor = SafetyMonitor()
    monitor.update(0.0, quiet(sclera_force_mN=125.0))
    for k in range(1, 20):
        assert monitor.update(0.01 * k, quiet()).state == SafetyState.HALT


@pytest.mark.parametrize(
    ("name", "inputs"),
    [
        ("tip_force", quiet(tip_force_mN=7.5)),
        ("tip_force", quiet(tip_force_mN=math.nan)),
        ("sclera_force", quiet(sclera_force_mN=120.0)),
        ("sclera_force", quiet(sclera_force_mN=math.inf)),
        ("rcm_error", quiet(rcm_error_mm=0.06)),
        ("eye_margin", quiet(eye_margin_mm=0.05)),
        ("joint_limit", quiet(joint_limit_fraction=0.0)),
        ("estimator_fault", quiet(estimator_fault=True, estimator_fault_reason="grating")),
        ("input_fault", quiet(input_fault=True, input_fault_reason="omni stale")),
    ],
)
def test_each_alarm_condition_halts(name: str, inputs: SafetyInputs) -> None:
    monitor = SafetyMonitor()
    status = monitor.update(0.0, inputs)
    assert status.state == SafetyState.HALT
    assert [a.name for a in status.latched] == [name]
    assert monitor.acknowledge().state == SafetyState.HALT  # condition still present
    monitor.update(0.1, quiet())
    assert monitor.acknowledge().state == SafetyState.NORMAL


@pytest.mark.parametrize(
    "inputs",
    [
        quiet(sclera_force_mN=105.0),
        quiet(rcm_error_mm=0.035),
        quiet(eye_margin_mm=0.15),
        quiet(joint_limit_fraction=0.03),
        quiet(ik_guard=True, ik_guard_reason="step clamped"),
    ],
)
def test_warning_conditions_warn_without_halting(inputs: SafetyInputs) -> None:
    status = SafetyMonitor().update(0.0, inputs)
    assert status.state == SafetyState.WARN and not status.latched


def test_low_observability_is_a_note_by_default() -> None:
    """Reported with the warnings, at level "note", without leaving NORMAL or logging."""
    monitor = SafetyMonitor()
    status = monitor.update(0.0, quiet(low_observability=True))
    assert status.state == SafetyState.NORMAL and not status.events
    assert [(w.name, w.level) for w in status.warnings] == [("low_observability", "note")]
    # Beside a real warning, the event's cause names only the warning.
    status = monitor.update(0.1, quiet(low_observability=True, rcm_error_mm=0.035))
    assert status.state == SafetyState.WARN
    assert "rcm_error" in status.events[-1].cause
    assert "unobservable" not in status.events[-1].cause
    # As configured before, it still warns.
    warn = SafetyMonitor(SafetyConfig(low_observability_level="warn"))
    assert warn.update(0.0, quiet(low_observability=True)).state == SafetyState.WARN


def test_ik_guard_can_be_configured_as_alarm() -> None:
    monitor = SafetyMonitor(SafetyConfig(ik_guard_level="alarm"))
    status = monitor.update(0.0, quiet(ik_guard=True, ik_guard_reason="no solution"))
    assert status.state == SafetyState.HALT and status.alarms[0].message == "no solution"


def test_a_lost_omni_warns_by_default_and_halts_when_configured() -> None:
    """The Omni lost in omni mode is a warning that says so, cleared when it is back;
    ``input_lost_level = "alarm"`` halts (and latches) instead."""
    monitor = SafetyMonitor()
    lost = quiet(input_lost=True, input_lost_reason="bridge liveliness token lost")
    status = monitor.update(0.0, lost)
    assert status.state == SafetyState.WARN and not status.latched
    assert [w.name for w in status.warnings] == ["input_lost"]
    assert status.warnings[0].message.startswith("Omni lost: bridge liveliness token lost")
    assert monitor.update(0.1, quiet()).state == SafetyState.NORMAL
    halting = SafetyMonitor(SafetyConfig(input_lost_level="alarm"))
    status = halting.update(0.0, lost)
    assert status.state == SafetyState.HALT and status.latched[0].name == "input_lost"


def test_normal_and_warn_allow_any_motion() -> None:
    monitor = SafetyMonitor()
    deeper = np.array([0.0, 0.0, -1e-5])
    assert monitor.filter_motion(deeper, 1e-5, u_world_tool=U_TOOL).verdict == "allow"
    monitor.update(0.0, quiet(tip_force_mN=6.0))
    decision = monitor.filter_motion(deeper, 1e-5, u_world_tool=U_TOOL)
    assert decision.verdict == "allow"
    np.testing.assert_array_equal(decision.dp_world_tip, deeper)


def test_halt_refuses_motion_into_the_retina() -> None:
    monitor = halted_on_tip_force()
    decision = monitor.filter_motion(np.array([0.0, 0.0, -1e-5]), 1e-5, u_world_tool=U_TOOL)
    assert decision.verdict == "refuse"
    np.testing.assert_array_equal(decision.dp_world_tip, np.zeros(3))
    assert decision.d_insertion_m == 0.0
    # Sliding along the retina is not "away" either.
    tangential = np.cross(F_RETINA, [1.0, 0.0, 0.0])
    tangential *= 1e-5 / np.linalg.norm(tangential)
    assert monitor.filter_motion(tangential, 0.0, u_world_tool=U_TOOL).verdict == "refuse"


def test_halt_allows_retraction_along_the_shaft() -> None:
    monitor = halted_on_tip_force()
    retract = monitor.filter_motion(np.array([0.0, 0.0, 2e-5]), -2e-5, u_world_tool=U_TOOL)
    assert retract.verdict == "allow"
    # A retraction mixed with a sideways move against the tip force: only the retraction.
    mixed = monitor.filter_motion(np.array([0.0, -2e-5, 1e-5]), -1e-5, u_world_tool=U_TOOL)
    assert mixed.verdict == "retract_only"
    np.testing.assert_allclose(mixed.dp_world_tip, [0.0, 0.0, 1e-5])
    assert mixed.d_insertion_m == -1e-5


def test_tip_alarm_allows_moving_away_from_the_tissue_only() -> None:
    monitor = halted_on_tip_force()
    away = 1e-5 * F_RETINA / np.linalg.norm(F_RETINA)
    assert monitor.filter_motion(away, 0.0, u_world_tool=U_TOOL).verdict == "allow"
    # With the sclera also over its limit, moving the tip away could load the sclera more.
    monitor.update(0.1, quiet(tip_force_mN=8.0, sclera_force_mN=130.0, f_world_tip=F_RETINA))
    assert monitor.filter_motion(away, 0.0, u_world_tool=U_TOOL).verdict == "refuse"


def test_estop_freezes_everything_until_reset() -> None:
    monitor = SafetyMonitor()
    monitor.update(0.0, quiet())
    status = monitor.estop()
    assert status.state == SafetyState.ESTOP and status.events[-1].cause.startswith("estop")
    retract = monitor.filter_motion(np.array([0.0, 0.0, 1e-5]), -1e-5, u_world_tool=U_TOOL)
    assert retract.verdict == "refuse" and not np.any(retract.dp_world_tip)
    assert monitor.update(0.1, quiet()).state == SafetyState.ESTOP
    assert monitor.acknowledge().state == SafetyState.ESTOP
    assert monitor.reset().state == SafetyState.NORMAL
    assert monitor.filter_motion(np.zeros(3), 1e-5, u_world_tool=U_TOOL).verdict == "allow"


def test_reset_keeps_alarms_latched_during_estop() -> None:
    monitor = SafetyMonitor()
    monitor.estop()
    monitor.update(0.0, quiet(tip_force_mN=9.0))
    monitor.update(0.1, quiet())
    assert monitor.state == SafetyState.ESTOP
    assert monitor.reset().state == SafetyState.HALT
    assert monitor.acknowledge().state == SafetyState.NORMAL


def test_event_log_is_bounded_and_immutable() -> None:
    monitor = SafetyMonitor(SafetyConfig(event_log_size=4))
    for k in range(10):
        monitor.update(k * 0.1, quiet(tip_force_mN=6.0 if k % 2 else 1.0))
    events = monitor.status.events
    assert len(events) == 4 and isinstance(events, tuple)
    assert [e.t for e in events] == pytest.approx([0.6, 0.7, 0.8, 0.9])
    assert [e.to_state for e in events] == [SafetyState.NORMAL, SafetyState.WARN] * 2
    with pytest.raises(dataclasses.FrozenInstanceError):
        events[0].cause = "edited"  # type: ignore[misc]
    with pytest.raises(TypeError):
        events[0].values["tip_force_mN"] = 0.0  # type: ignore[index]


def test_time_must_not_go_backwards() -> None:
    monitor = SafetyMonitor()
    monitor.update(1.0, quiet())
    with pytest.raises(ValueError, match="backwards"):
        monitor.update(0.5, quiet())


def test_threshold_bands_are_validated() -> None:
    with pytest.raises(InvalidSafetyConfig):
        ThresholdBand(warn=8.0, alarm=7.5, hysteresis=0.5)
    with pytest.raises(InvalidSafetyConfig):
        ThresholdBand(warn=0.1, alarm=0.5, hysteresis=0.1, trip="below")
    with pytest.raises(InvalidSafetyConfig):
        ThresholdBand(warn=5.0, alarm=7.5, hysteresis=-1.0)


def as_inputs(est: ForceEstimate) -> SafetyInputs:
    return SafetyInputs(
        tip_force_mN=est.tip_force_mN,
        sclera_force_mN=est.sclera_force_mN,
        estimator_fault=not est.healthy,
        estimator_fault_reason=est.fault_reason,
        low_observability=est.low_observability,
        f_world_tip=est.f_world_tip,
    )


@pytest.mark.parametrize("kind", ["nan", "zero"])
def test_faulty_grating_through_the_estimator_is_an_alarm(kind: GratingFault) -> None:
    sim = FbgSimulator()
    estimator = ForceEstimator(sim.truth)
    g = ToolGeometry.on_straight_shaft(
        np.eye(3), np.zeros(3), np.array([0.0, 0.0, -0.004]), l_I_II_m=0.0245
    )
    loads = ToolLoads(f_world_tip=np.array([0.002, 0.0, 0.0]))
    monitor = SafetyMonitor()
    t = 0.0
    for _ in range(50):
        t += 1e-3
        monitor.update(t, as_inputs(estimator.estimate(sim.read(t, g, loads), g)))
    assert monitor.state == SafetyState.NORMAL
    sim.inject_fault("I", 0, kind)
    for _ in range(estimator.config.stuck_window + 1):
        t += 1e-3
        status = monitor.update(t, as_inputs(estimator.estimate(sim.read(t, g, loads), g)))
    assert status.state == SafetyState.HALT
    assert "estimator_fault" in [a.name for a in status.alarms]
