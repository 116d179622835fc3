"""The rate limiter's step never enters the lens keep-out or the retina margin (issue 12)."""

from __future__ import annotations

import math

import numpy as np

from server.eye import register_eye
from server.ik import GoalShaper, IkConfig
from server.robot_config import RobotConfig

CONFIG = RobotConfig()
EYE = register_eye(CONFIG)
IK = IkConfig()
DT = 1e-3


def _level(shaper: GoalShaper, p: np.ndarray) -> float:
    return shaper._lens_level(tuple(p.tolist()))


def _segment_through_keepout(shaper: GoalShaper, rng: np.random.Generator):
    """A start and a target, both safe (outside the grown keep-out, inside the margin),
    whose straight segment passes through the keep-out."""
    c = np.array(shaper._lens_center)
    r_max = EYE.retina_radius - IK.shaping.goal_margin_m
    center = np.array(shaper._center)
    for _ in range(20000):
        v = rng.normal(size=3)
        v /= np.linalg.norm(v)
        w = rng.normal(size=3) * 0.3
        a, b = c + v * 0.007 + w * 1e-3, c - v * 0.007 + w * 1e-3
        if min(_level(shaper, a), _level(shaper, b)) < 1.1:
            continue
        if max(np.linalg.norm(a - center), np.linalg.norm(b - center)) > r_max - 1e-4:
            continue
        mid = [_level(shaper, a + (b - a) * s) for s in np.linspace(0, 1, 41)]
        if min(mid) < 0.8:
            return a, b
    raise AssertionError("no segment through the keep-out found")


def test_rate_limited_step_never_enters_the_lens_keepout():
    """Old code: the P step moved in a straight line through the keep-out toward a target on
    its far side (the target itself was outside, so only later shaping pushed it out)."""
    rng = np.random.default_rng(3)
    worst_level, worst_r = math.inf, -math.inf
    r_max = EYE.retina_radius - IK.shaping.goal_margin_m
    for _ in range(5):
        shaper = GoalShaper(EYE, IK.shaping)
        shaper.set_max_speed(20.0)
        start, target = _segment_through_keepout(shaper, rng)
        d = -start / np.linalg.norm(start)
        shaper.reset(start, d)
        for _ in range(3000):
            g = shaper.shape(target, d, DT)
            worst_level = min(worst_level, _level(shaper, g.p_eye))
            worst_r = max(worst_r, float(np.linalg.norm(g.p_eye - np.array(shaper._center))))
    assert worst_level >= 1.0 - 1e-9, worst_level
    assert worst_r <= r_max + 1e-9, worst_r


def test_step_clamped_toward_a_target_beyond_the_retina():
    """A request beyond the retina: every active goal stays inside the margin."""
    shaper = GoalShaper(EYE, IK.shaping)
    center = np.array(shaper._center)
    r_max = EYE.retina_radius - IK.shaping.goal_margin_m
    start = center + np.array([0.0, 0.0, 0.0])
    d = np.array([0.0, 0.0, -1.0])
    shaper.reset(start, d)
    target = center + np.array([0.0, 0.0, -0.02])
    for _ in range(5000):
        g = shaper.shape(target, d, DT)
        assert np.linalg.norm(g.p_eye - center) <= r_max + 1e-9
