"""Input watchdog in simulated time: hold after 20 ms, disengage after 250 ms or liveliness loss."""

from __future__ import annotations

import numpy as np
import pytest

from server.teleop.mapping import GoalPose, TeleopMapper
from server.teleop.teleop_config import WatchdogConfig
from server.teleop.validation import DeviceSample
from server.teleop.watchdog import InputState, InputWatchdog


def feed(wd: InputWatchdog, t0: float, t1: float, dt: float = 1e-3) -> float:
    """Samples every dt from t0 to t1 (inclusive), each checked; returns the last time."""
    t = t0
    while t <= t1 + 1e-12:
        wd.on_sample(t)
        assert wd.check(t).state is InputState.OK
        t += dt
    return t - dt


def test_no_input_before_first_sample() -> None:
    wd = InputWatchdog()
    status = wd.check(5.0)
    assert status.state is InputState.NO_INPUT and status.input_age_s is None


def test_hold_then_disengage_on_gap() -> None:
    wd = InputWatchdog()
    t_last = feed(wd, 0.0, 1.0)
    assert wd.check(t_last + 0.0199).state is InputState.OK
    hold = wd.check(t_last + 0.0201)
    assert hold.state is InputState.HOLD and hold.changed
    assert hold.input_age_s == pytest.approx(0.0201)
    assert wd.check(t_last + 0.2499).state is InputState.HOLD
    lost = wd.check(t_last + 0.2501)
    assert lost.state is InputState.LOST and lost.changed and "250 ms" in (lost.reason or "")
    assert not wd.check(t_last + 0.3).changed
    # Fresh samples bring the stream back.
    wd.on_sample(t_last + 0.4)
    assert wd.check(t_last + 0.4).state is InputState.OK


def test_thresholds_configurable() -> None:
    wd = InputWatchdog(WatchdogConfig(hold_after_s=0.005, disengage_after_s=0.050))
    wd.on_sample(0.0)
    assert wd.check(0.006).state is InputState.HOLD
    assert wd.check(0.051).state is InputState.LOST
    with pytest.raises(ValueError):
        WatchdogConfig(hold_after_s=0.3, disengage_after_s=0.2)


def test_liveliness_loss_disengages_at_once() -> None:
    wd = InputWatchdog()
    wd.on_liveliness(True)
    t = feed(wd, 0.0, 0.1)
    wd.on_liveliness(False)
    wd.on_sample(t + 0.001)  # even with a fresh sample
    status = wd.check(t + 0.001)
    assert status.state is InputState.LOST and status.reason == "bridge liveliness token lost"
    wd.on_liveliness(True)
    assert wd.check(t + 0.002).state is InputState.OK


def test_disengage_from_watchdog_requires_fresh_clutch() -> None:
    """The integration sequence: LOST disengages the mapper; samples alone do not re-engage."""
    wd, mapper = InputWatchdog(), TeleopMapper()
    goal = GoalPose(np.zeros(3), np.array([0.0, 0.0, -1.0]))
    seq = 0

    def tick(t: float, *, clutch: bool = False, sample: bool = True) -> object:
        nonlocal seq
        if sample:
            wd.on_sample(t)
        status = wd.check(t)
        if status.state is InputState.LOST and mapper.engaged:
            mapper.disengage(status.reason or "")
        elif status.state is InputState.HOLD:
            mapper.hold()
        elif status.state is InputState.OK and sample:
            seq += 1
            s = DeviceSample(seq, 0, np.zeros(3), np.array([1.0, 0, 0, 0]), clutch, False)
            return mapper.update(s, goal)
        return None

    t = 0.0
    for k in range(20):
        tick(t := t + 1e-3, clutch=k < 10)
    assert mapper.engaged
    for _ in range(300):  # 300 ms without samples
        tick(t := t + 1e-3, sample=False)
    assert not mapper.engaged and "no device input" in (mapper.disengage_reason or "")
    for _ in range(100):
        t += 1e-3
        assert tick(t) is None
    for k in range(20):
        tick(t := t + 1e-3, clutch=k < 10)
    assert mapper.engaged
