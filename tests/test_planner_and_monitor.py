"""The planner and the monitor agree on joint limits: the IK stops each stage joint short of
the safety monitor's joint-limit alarm band (its keep-out is past the band by the band's
hysteresis), and a joint that ends near its limit is named in the alarm."""

from __future__ import annotations

import msgspec
import numpy as np
import pytest

from server.config import ServerConfig
from server.ik import IkConfig, TipIK
from server.ik.joint_limit import CommandedJointLimit
from server.model.eye import register_eye
from server.model.robot_config import JOINT_LABELS, RobotConfig
from server.safety import SafetyConfig, SafetyInputs, SafetyMonitor, SafetyState

ROBOT = RobotConfig()
SAFETY = SafetyConfig()
KEEP = SAFETY.joint_keepout_fraction
MARGIN = np.array([KEEP] * 5 + [0.0] * 2)
LO, HI = np.array(ROBOT.lower()), np.array(ROBOT.upper())


def fraction(q: np.ndarray) -> float:
    """The monitor's input, as the loop computes it: q1..q5's nearest range end / range."""
    return float(np.min(np.minimum(q[:5] - LO[:5], HI[:5] - q[:5]) / (HI[:5] - LO[:5])))


def test_the_keepout_is_past_the_alarm_band() -> None:
    band = SAFETY.joint_limit_fraction
    assert band.alarm < KEEP < band.warn
    # Tightening the band in the configuration moves the keep-out with it: one number.
    tighter = SafetyConfig(joint_limit_fraction=type(band)(0.1, 0.04, 0.02, trip="below"))
    assert tighter.joint_keepout_fraction == pytest.approx(0.06)


@pytest.mark.parametrize("joint", range(5))
@pytest.mark.parametrize("side", [-1.0, 1.0])
def test_driving_each_stage_joint_to_its_limit_stops_out_of_the_alarm_band(
    joint: int, side: float
) -> None:
    """Full speed toward a limit for 2 s of 1 ms ticks: the joint settles on the keep-out's
    edge, and the monitor fed that pose warns at most, never halts."""
    limit = CommandedJointLimit(ROBOT, margin=MARGIN)
    q = np.zeros(7)
    for _ in range(2000):
        lb, ub = limit.bounds(q, 1e-3)
        q[joint] += ub[joint] if side > 0 else lb[joint]
    edge = limit.upper_keep[joint] if side > 0 else limit.lower_keep[joint]
    assert q[joint] == pytest.approx(edge, abs=1e-12)
    status = SafetyMonitor().update(0.0, SafetyInputs(1.0, 20.0, joint_limit_fraction=fraction(q)))
    assert fraction(q) == pytest.approx(KEEP)
    assert status.state == SafetyState.WARN and not status.alarms


def test_inside_the_keepout_a_joint_may_leave_never_deeper_and_past_the_limit_is_pushed_back():
    limit = CommandedJointLimit(ROBOT, margin=MARGIN)
    q = np.zeros(7)
    q[0] = HI[0] - 0.5 * KEEP * (HI[0] - LO[0])  # Inside the keep-out (a reset left it there).
    lb, ub = limit.bounds(q, 1e-3)
    assert ub[0] == 0.0 and lb[0] < 0.0
    q[0] = HI[0] + 1e-5  # Past the hard limit (numerical overshoot): back, as without one.
    lb, ub = limit.bounds(q, 1e-3)
    assert ub[0] == pytest.approx(-1e-5, abs=1e-15) and lb[0] <= ub[0]
    # The snake (q6, q7) keeps its whole ±45°: the monitor does not watch it.
    assert limit.upper_keep[5:].tolist() == HI[5:].tolist()


def test_the_ik_keeps_its_stage_joints_out_of_the_band_for_any_goal() -> None:
    """Real QPs from poses near the keep-out's edges toward random goals in the eye: every
    stage joint stays on the allowed side of its edge (to the solver's 1e-9)."""
    eye = register_eye(ROBOT)
    ik = TipIK(ROBOT, IkConfig(), eye, joint_margin=MARGIN)
    keep_lo, keep_hi = ik.joint_limit.lower_keep, ik.joint_limit.upper_keep
    rng = np.random.default_rng(7)
    stepped = 0
    for _ in range(60):
        q = np.zeros(7)
        j = int(rng.integers(5))
        q[j] = keep_hi[j] - 1e-6 if rng.random() < 0.5 else keep_lo[j] + 1e-6
        ik.reset(q)
        p0, d0 = ik.tip_pose()
        for _ in range(20):
            goal = p0 + rng.normal(0.0, 0.002, 3)
            result = ik.step(goal, d0, 1e-3)
            q_new = result.q
            assert np.all(q_new[:5] >= keep_lo[:5] - 1e-9), (j, q_new)
            assert np.all(q_new[:5] <= keep_hi[:5] + 1e-9), (j, q_new)
            stepped += result.ok
    assert stepped > 0


def test_the_alarm_names_the_joint_and_where_it_is() -> None:
    """The loop's joint-limit report: which joint and where in its range."""
    from server.loop import ControlLoop

    loop = ControlLoop(ServerConfig())
    measured = loop.arm.kin.measured
    q = measured.q.copy()
    q[1] = HI[1] - 0.009 * (HI[1] - LO[1])  # As the robot measures it.
    loop.arm.kin.update(msgspec.structs.replace(measured, q=q))
    band = loop.arm.safety.config.joint_limit_fraction
    nearest, text = loop.arm.sensing.joint_limit(band.warn + band.hysteresis)
    loop.arm.kin.update(measured)
    assert nearest == pytest.approx(0.009)
    assert text == f"{JOINT_LABELS[1]} at 99.1 % of its range"
    status = SafetyMonitor().update(
        0.0, SafetyInputs(1.0, 20.0, joint_limit_fraction=nearest, joint_limit_joint=text)
    )
    assert status.state == SafetyState.HALT
    assert status.alarms[0].message.startswith("joint_limit: q2 (x stage) at 99.1 % of its range")


def test_the_retina_levels_agree_with_the_planner() -> None:
    """Shaping holds the tip at the goal margin; the IK's floor is below it; the warning sits
    at the floor and clears below the goal margin, so a tip held by the planner is NORMAL."""
    config = ServerConfig()
    band = config.safety.eye_margin_mm
    goal_mm = config.ik.shaping.goal_margin_m * 1e3
    floor_mm = config.ik.eye_margin_m * 1e3
    assert band.alarm < band.warn <= floor_mm < band.warn + band.hysteresis < goal_mm


@pytest.mark.parametrize("run", ["spiral", "vessel"])
def test_the_spiral_and_the_vessel_task_end_without_a_warning(run: str) -> None:
    """Both go to the planner's retina margin (the spiral's end, the whole vessel task):
    before, they sat in amber WARN for good (warn at 0.5 mm, the tip held at 0.30)."""
    from server.eval.eye_motion import follower_points
    from server.loop import ControlLoop

    loop = ControlLoop(ServerConfig())
    loop.step(10)
    if run == "spiral":
        assert loop.apply("trajectory/start", {"path": "spiral", "points": None})["ok"]
    else:  # The scripted follower of `python -m server.eval --task vessel`.
        points = follower_points(loop, loop.arm.task.vessel)
        assert loop.apply("task/start", {"fixture": False})["ok"]
        follow = {"points": points, "path": None, "label": "vessel"}
        assert loop.apply("trajectory/start", follow)["ok"]
    warned: set[str] = set()
    min_retina = np.inf
    for _ in range(600):  # 60 s of 1 ms ticks at most.
        snap = loop.step(100)
        warned |= {w.name for w in snap.safety.warnings if w.level == "warn"}
        min_retina = min(min_retina, snap.retina_dist_mm)
        if snap.trajectory_phase == "done":
            break
    assert min_retina < 0.5, "the run never came near the retina: nothing was tested"
    assert "eye_margin" not in warned, f"warned {warned} (closest {min_retina:.3f} mm)"
    assert snap.safety.state == SafetyState.NORMAL, snap.safety.warnings
