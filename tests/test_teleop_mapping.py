"""Teleop mapping: engagement, clutch re-anchoring, live scale change, frames."""

from __future__ import annotations

import math

import numpy as np
import pytest

from server.teleop.mapping import (
    GoalPose,
    TeleopGoal,
    TeleopMapper,
    rotate_by_swing,
    rotation_from_wxyz,
)
from server.teleop.teleop_config import MappingConfig, TremorFilterConfig
from server.teleop.validation import DeviceSample

GOAL0 = GoalPose(np.array([0.001, 0.002, -0.004]), np.array([0.0, 0.0, -1.0]))
IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


def quat_axis_angle(axis: list[float], angle_rad: float) -> np.ndarray:
    a = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    return np.concatenate([[math.cos(angle_rad / 2)], math.sin(angle_rad / 2) * a])


class Operator:
    """Feeds a mapper 1 kHz samples and plays the server's side (current goal)."""

    def __init__(self, mapper: TeleopMapper) -> None:
        self.mapper = mapper
        self.seq = 0
        self.goal: GoalPose = GOAL0
        self.outputs: list[TeleopGoal | None] = []

    def sample(
        self, p_m: np.ndarray, *, clutch: bool = False, q: np.ndarray = IDENTITY, grip: bool = False
    ) -> TeleopGoal | None:
        s = DeviceSample(self.seq, self.seq * 1_000_000, np.asarray(p_m, float), q, clutch, grip)
        self.seq += 1
        out = self.mapper.update(s, self.goal)
        if out is not None:
            self.goal = out
        self.outputs.append(out)
        return out

    def click(self, p_m: np.ndarray) -> TeleopGoal | None:
        for _ in range(100):
            self.sample(p_m, clutch=True)
        return self.sample(p_m)


def circle(t_s: float) -> np.ndarray:
    w = 2 * np.pi * 0.25 * t_s
    return 0.03 * np.array([math.cos(w), math.sin(w), 0.0])


def goal_steps_mm(outputs: list[TeleopGoal | None]) -> np.ndarray:
    p = np.array([o.p_eye for o in outputs if o is not None])
    return 1e3 * np.linalg.norm(np.diff(p, axis=0), axis=1)


def test_engages_only_after_first_clutch_press_and_release() -> None:
    op = Operator(TeleopMapper())
    for k in range(500):
        assert op.sample(circle(k * 1e-3)) is None
    assert not op.mapper.engaged
    p = circle(0.5)
    for _ in range(50):
        assert op.sample(p, clutch=True) is None  # pressed, not yet released
    out = op.sample(p)
    assert op.mapper.engaged and out is not None
    np.testing.assert_allclose(out.p_eye, GOAL0.p_eye, atol=1e-15)
    np.testing.assert_allclose(out.dir_eye, GOAL0.dir_eye, atol=1e-15)


def test_clutch_holds_goal_and_release_reanchors_without_jump() -> None:
    op = Operator(TeleopMapper())
    op.click(circle(0.0))
    t = 0.0
    for _ in range(1000):  # track one second
        t += 1e-3
        op.sample(circle(t))
    held = op.goal
    # Clutch held while the hand travels ~50 mm elsewhere: the goal holds.
    for k in range(500):
        out = op.sample(circle(t) + np.array([0.0, 0.0, 0.1 * k * 1e-3]), clutch=True)
        assert out is not None and out.clutched
        np.testing.assert_array_equal(out.p_eye, held.p_eye)
    offset = np.array([0.0, 0.0, 0.05])
    n_before = len(op.outputs)
    for _ in range(500):  # release and keep moving
        t += 1e-3
        op.sample(circle(t) + offset)
    steps = goal_steps_mm(op.outputs[n_before - 1 :])
    print(f"largest goal step across clutch release: {steps.max() * 1e3:.2f} µm")
    assert steps.max() <= 0.01
    release = op.outputs[n_before]
    assert release is not None
    assert np.linalg.norm(release.p_eye - held.p_eye) * 1e3 <= 0.01


def test_scale_change_live_without_jump() -> None:
    op = Operator(TeleopMapper())
    op.click(circle(0.0))
    t = 0.0
    for _ in range(1000):
        t += 1e-3
        op.sample(circle(t))
    n = len(op.outputs)
    op.mapper.set_motion_scale(0.05)
    for _ in range(1000):
        t += 1e-3
        op.sample(circle(t))
    steps = goal_steps_mm(op.outputs[n - 200 :])
    assert steps.max() <= 0.01
    assert op.mapper.motion_scale == 0.05
    # After the change the goal moves at the new scale: ~0.05 x 0.047 m/s per ms.
    after = goal_steps_mm(op.outputs[-300:])
    before = goal_steps_mm(op.outputs[n - 300 : n])
    assert np.mean(after) / np.mean(before) == pytest.approx(0.05 / 0.115, rel=0.02)
    with pytest.raises(ValueError):
        op.mapper.set_motion_scale(0.0)


def test_position_mapping_axes_and_scale() -> None:
    op = Operator(TeleopMapper(filter_config=TremorFilterConfig(enabled=False)))
    op.click(np.zeros(3))
    for d_dev, d_eye in [
        ([0.01, 0, 0], [1, 0, 0]),  # right -> eye +x
        ([0, 0.01, 0], [0, 0, 1]),  # up -> eye +z
        ([0, 0, 0.01], [0, -1, 0]),  # toward the operator -> eye -y
    ]:
        out = op.sample(np.array(d_dev, float))
        assert out is not None
        np.testing.assert_allclose(
            out.p_eye - GOAL0.p_eye, 0.115 * 0.01 * np.array(d_eye), atol=1e-15
        )


def test_orientation_follows_stylus_relative_to_anchor_and_ignores_roll() -> None:
    op = Operator(TeleopMapper(filter_config=TremorFilterConfig(enabled=False)))
    op.click(np.zeros(3))
    # Tilt the stylus 10 deg about device x: the goal direction turns 10 deg about eye x.
    out = op.sample(np.zeros(3), q=quat_axis_angle([1, 0, 0], math.radians(10)))
    assert out is not None
    expected = rotation_from_wxyz(quat_axis_angle([1, 0, 0], math.radians(10))) @ GOAL0.dir_eye
    np.testing.assert_allclose(out.dir_eye, expected, atol=1e-12)
    # Rolling the stylus about its own axis (device z) leaves the direction alone.
    out = op.sample(np.zeros(3), q=quat_axis_angle([0, 0, 1], math.radians(40)))
    assert out is not None
    np.testing.assert_allclose(out.dir_eye, GOAL0.dir_eye, atol=1e-12)
    assert np.linalg.norm(out.dir_eye) == pytest.approx(1.0)


def test_disengage_needs_a_fresh_clutch() -> None:
    op = Operator(TeleopMapper())
    op.click(np.zeros(3))
    assert op.mapper.engaged
    op.sample(np.zeros(3), clutch=True)  # operator is holding the clutch...
    op.mapper.disengage("input lost")  # ...when the watchdog disengages
    assert not op.mapper.engaged and op.mapper.disengage_reason == "input lost"
    assert op.sample(np.zeros(3)) is None  # releasing that old press does not engage
    assert op.sample(np.zeros(3)) is None
    assert op.click(np.zeros(3)) is not None
    assert op.mapper.engaged


def test_hold_reanchors_after_stale_input() -> None:
    op = Operator(TeleopMapper())
    op.click(np.zeros(3))
    for k in range(300):
        op.sample(np.array([k * 1e-5, 0.0, 0.0]))
    last = op.goal
    op.mapper.hold()  # the stream stalls while the hand moves 5 mm
    out = op.sample(np.array([0.008, 0.0, 0.0]))
    assert out is not None
    assert np.linalg.norm(out.p_eye - last.p_eye) <= 1e-12


def test_tremor_reduced_at_the_goal() -> None:
    rng = np.random.default_rng(1)
    freqs = rng.uniform(8, 12, size=(3, 4))
    phases = rng.uniform(0, 2 * np.pi, size=(3, 4))
    amp = 0.87e-3 / math.sqrt(3 * 4 / 2)

    def tremor(t: float) -> np.ndarray:
        return np.sum(amp * np.sin(2 * np.pi * freqs * t + phases), axis=1)

    results = {}
    for enabled in (False, True):
        op = Operator(TeleopMapper(filter_config=TremorFilterConfig(enabled=enabled)))
        op.click(np.zeros(3))
        for k in range(3000):
            op.sample(tremor(k * 1e-3))
        p = np.array([o.p_eye for o in op.outputs[-1000:] if o is not None])
        results[enabled] = np.sqrt(np.mean(np.sum((p - p.mean(axis=0)) ** 2, axis=1)))
    print(
        f"tip tremor RMS: raw {results[False] * 1e6:.1f} µm, filtered {results[True] * 1e6:.1f} µm"
    )
    assert results[False] == pytest.approx(100e-6, rel=0.15)
    assert results[True] < results[False] / 5.6  # >= 15 dB


def test_rotation_helpers() -> None:
    a = np.array([0.0, 0.0, 1.0])
    b = np.array([0.0, 1.0, 0.0])
    np.testing.assert_allclose(rotate_by_swing(a, a, b), b, atol=1e-12)
    np.testing.assert_allclose(rotate_by_swing(a, a, -a), -a, atol=1e-12)
    np.testing.assert_allclose(rotate_by_swing(b, a, a), b)
    R = rotation_from_wxyz(quat_axis_angle([1, 2, 3], 0.7))
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)


def test_mapping_config_checks_rotation() -> None:
    with pytest.raises(ValueError, match="orthonormal"):
        MappingConfig(R_eye_device=((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 2.0)))
    with pytest.raises(ValueError, match="det"):
        MappingConfig(R_eye_device=((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, -1.0)))
