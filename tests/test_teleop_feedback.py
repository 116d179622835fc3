"""Force feedback: gains, frame, saturation, rate limit, zero when disengaged or stale."""

from __future__ import annotations

import numpy as np
import pytest

from server.teleop.feedback import ForceFeedback
from server.teleop.teleop_config import FeedbackConfig

ZERO = np.zeros(3)
DT = 1e-3


def run(fb: ForceFeedback, n: int, **kwargs: object) -> list[np.ndarray]:
    args: dict = {
        "requested_p_eye": ZERO,
        "shaped_p_eye": ZERO,
        "tip_force_eye_N": ZERO,
        "dt_s": DT,
        "engaged": True,
        "stale": False,
    }
    args.update(kwargs)
    return [fb.compute(**args) for _ in range(n)]


def test_tip_force_gain_and_device_frame() -> None:
    fb = ForceFeedback()
    # 7.5 mN pushing the tip up (eye +z) -> 1.5 N pushing the stylus up (device +y).
    f = run(fb, 200, tip_force_eye_N=np.array([0.0, 0.0, 7.5e-3]))[-1]
    np.testing.assert_allclose(f, [0.0, 1.5, 0.0], atol=1e-12)
    # Eye +y (away from the operator) is device -z.
    fb.reset()
    f = run(fb, 200, tip_force_eye_N=np.array([0.0, 5e-3, 0.0]))[-1]
    np.testing.assert_allclose(f, [0.0, 0.0, -1.0], atol=1e-12)


def test_fixture_spring_toward_shaped_goal() -> None:
    fb = ForceFeedback(FeedbackConfig(fixture_stiffness_N_per_mm=2.0))
    # Goal shaping pulled the goal 0.1 mm back along eye -x: 0.2 N along device -x.
    f = run(
        fb,
        100,
        requested_p_eye=np.array([0.0101, 0.0, 0.0]),
        shaped_p_eye=np.array([0.0100, 0.0, 0.0]),
    )[-1]
    np.testing.assert_allclose(f, [-0.2, 0.0, 0.0], atol=1e-9)
    # While clutched the fixture term is dropped.
    fb.reset()
    f = run(
        fb,
        100,
        requested_p_eye=np.array([0.0101, 0.0, 0.0]),
        shaped_p_eye=np.array([0.0100, 0.0, 0.0]),
        clutched=True,
    )[-1]
    np.testing.assert_allclose(f, ZERO)


def test_saturation_at_3_3_N() -> None:
    fb = ForceFeedback()
    forces = run(fb, 500, tip_force_eye_N=np.array([0.1, 0.05, -0.2]))  # ~46 N unsaturated
    mags = np.linalg.norm(forces, axis=1)
    assert mags.max() == pytest.approx(3.3, abs=1e-12)
    assert np.all(mags <= 3.3 + 1e-12)
    direction = forces[-1] / mags[-1]
    expected = fb.R_eye_device.T @ np.array([0.1, 0.05, -0.2])
    np.testing.assert_allclose(direction, expected / np.linalg.norm(expected), atol=1e-12)


def test_rate_limit() -> None:
    cfg = FeedbackConfig(max_force_rate_N_s=50.0)
    fb = ForceFeedback(cfg)
    forces = [ZERO, *run(fb, 100, tip_force_eye_N=np.array([0.0, 0.0, 0.01]))]
    steps = np.linalg.norm(np.diff(forces, axis=0), axis=1)
    assert steps.max() == pytest.approx(50.0 * DT, rel=1e-9)
    # 2 N reached after 40 ms, not before.
    assert np.linalg.norm(forces[39]) < 2.0 and np.linalg.norm(forces[41]) == pytest.approx(2.0)


def test_zero_when_disengaged_or_stale_and_restart_from_zero() -> None:
    fb = ForceFeedback()
    tip = np.array([0.0, 0.0, 0.01])
    assert np.linalg.norm(run(fb, 100, tip_force_eye_N=tip)[-1]) == pytest.approx(2.0)
    np.testing.assert_array_equal(run(fb, 1, tip_force_eye_N=tip, engaged=False)[-1], ZERO)
    f = run(fb, 1, tip_force_eye_N=tip)[-1]
    assert np.linalg.norm(f) == pytest.approx(0.05)  # ramps up again from zero
    np.testing.assert_array_equal(run(fb, 1, tip_force_eye_N=tip, stale=True)[-1], ZERO)
    np.testing.assert_array_equal(fb.last_force_N, ZERO)


def test_non_finite_input_gives_zero() -> None:
    fb = ForceFeedback()
    run(fb, 10, tip_force_eye_N=np.array([0.0, 0.0, 0.01]))
    f = run(fb, 1, tip_force_eye_N=np.array([np.nan, 0.0, 0.0]))[-1]
    np.testing.assert_array_equal(f, ZERO)
