"""The rate limiter's step never enters the lens keep-out nor leaves the retina margin
(issue 12): a property over random starts, goals, rates and speed caps, and the loop at
250 Hz and 1 kHz on the path that made a plain step clamp latch HALT (309df84, reverted)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from server.config import ServerConfig, merge
from server.ik import GoalShaper, IkConfig
from server.loop import ControlLoop
from server.model.eye import register_eye
from server.model.robot_config import RobotConfig
from server.safety import SafetyState

EYE = register_eye(RobotConfig())
SHAPING = IkConfig().shaping
R_MAX = EYE.retina_radius - SHAPING.goal_margin_m


def _level(shaper: GoalShaper, p: np.ndarray) -> float:
    return shaper._lens_level((float(p[0]), float(p[1]), float(p[2])))


def _radius(shaper: GoalShaper, p: np.ndarray) -> float:
    return float(np.linalg.norm(p - np.array(shaper._center)))


coord = st.floats(-1.0, 1.0, allow_nan=False)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    start=st.tuples(coord, coord, coord),
    goals=st.lists(st.tuples(coord, coord, coord), min_size=1, max_size=4),
    rate_hz=st.sampled_from([250.0, 500.0, 1000.0]),
    max_speed=st.sampled_from([0.5, 5.0, 20.0, 50.0]),
)
def test_the_limited_goal_stays_outside_the_keepout_and_inside_the_margin(
    start: tuple[float, float, float],
    goals: list[tuple[float, float, float]],
    rate_hz: float,
    max_speed: float,
) -> None:
    """Starts and requests spread over the lens' neighbourhood and the whole globe: at every
    tick the active goal is outside the grown keep-out and inside the margin. The old
    straight step toward a clamped target cut through the keep-out."""
    shaper = GoalShaper(EYE, SHAPING)
    shaper.set_max_speed(max_speed)
    lens_c = np.array(shaper._lens_center)
    center = np.array(shaper._center)
    # A safe start near the lens (constrain puts it outside the keep-out, inside the margin).
    p0, d0, _ = shaper.constrain(lens_c + np.array(start) * 0.008, np.array([0.0, 0.0, -1.0]))
    assume(_level(shaper, p0) >= 1.0 and _radius(shaper, p0) <= R_MAX + 1e-12)  # Not at c.
    shaper.reset(p0, d0)
    dt = 1.0 / rate_hz
    ticks = int(0.6 * rate_hz)
    for g in goals:
        # Half the requests beside the lens, half anywhere in (or past) the globe.
        base = lens_c if g[0] > 0 else center
        request = base + np.array(g) * (0.008 if g[0] > 0 else 0.012)
        for _ in range(ticks):
            shaped = shaper.shape(request, np.array([0.0, 0.0, -1.0]), dt)
            assert _level(shaper, shaped.p_eye) >= 1.0 - 1e-12, shaped.p_eye
            assert _radius(shaper, shaped.p_eye) <= R_MAX * (1 + 1e-12), shaped.p_eye
            step = float(np.linalg.norm(shaped.p_eye - p0))
            assert step <= max_speed * 1e-3 * dt * (1 + 1e-6) + 1e-12  # Still rate limited.
            p0 = shaped.p_eye


def test_a_goal_started_inside_the_keepout_never_goes_deeper():
    """Reset at a tip inside the grown keep-out (the IK's own keep-out is thinner): the active
    goal may leave it, never sink further into it."""
    shaper = GoalShaper(EYE, SHAPING)
    lens_c = np.array(shaper._lens_center)
    surface, _, _ = shaper.constrain(lens_c + np.array([0.004, 0.0, 0.004]), np.array([0, 0, -1.0]))
    inside = lens_c + (surface - lens_c) * 0.97
    shaper.reset(inside, np.array([0.0, 0.0, -1.0]))
    level = _level(shaper, inside)
    far_side = lens_c - (surface - lens_c)
    for _ in range(2000):
        shaped = shaper.shape(far_side, np.array([0.0, 0.0, -1.0]), 1e-3)
        assert _level(shaper, shaped.p_eye) >= level - 1e-12
        level = min(1.0, max(level, _level(shaper, shaped.p_eye)))


@pytest.mark.parametrize("rate_hz", [250.0, 1000.0])
def test_lens_boundary_to_the_retina_in_the_loop(rate_hz: float):
    """The goal that latched HALT (rcm_error, a false tip force) at 250 Hz with a plain step
    clamp: from the lens keep-out's surface toward a request below the retina. The shaped
    goal never enters the keep-out, and the loop never halts."""
    loop = ControlLoop(merge(ServerConfig(), {"loop": {"rate_hz": rate_hz, "rt_priority": 0}}))
    shaper = loop.arm.shaper
    loop.commands.set_goal([-2.0, 0.0, -4.5])  # Inside the keep-out: held on its surface.
    loop.step(int(2.5 * rate_hz))
    start = loop.snapshot.tip_p_eye
    assert abs(_level(shaper, start) - 1.0) < 0.02, _level(shaper, start)
    loop.commands.set_goal([0.0, 0.0, -30.0])
    worst = math.inf
    slid = False
    for _ in range(int(2.5 * rate_hz)):
        loop.step(1)
        shaped = loop.arm.shaped
        assert shaped is not None
        worst = min(worst, _level(shaper, shaped.p_eye))
        slid |= "lens_path" in shaped.modifications
        assert loop.arm.safety.state < SafetyState.HALT, loop.snapshot.safety.latched
    assert worst >= 1.0 - 1e-12, worst
    assert slid  # The straight step would have cut through the keep-out here.
    assert loop.snapshot.tip_p_eye[2] < start[2] - 5e-3  # On its way down.
