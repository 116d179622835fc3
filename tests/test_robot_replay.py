"""The plant/controller seam: the controller decides from its robot's measurements alone.

A live run on the simulated plant is recorded at the seam (``RecordingRobot``); the same
controller, given the same operator commands at the same ticks, then runs on the recorded
measurements alone (``ReplayRobot``, whose truth is NaN) and must send the very same joint
commands, bit for bit.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from server.config import ServerConfig, merge
from server.loop import ControlLoop
from server.model.eye import register_eye
from server.plant.replay_robot import RecordingRobot, ReplayEnded, ReplayRobot, load, save
from server.plant.robot import Plant, SimRobot

TICKS = 2500


def _drive(loop: ControlLoop) -> list[np.ndarray]:
    """Operator inputs at fixed ticks: a goal near the retina, then the arc path; the
    commanded joints after every tick."""
    target = loop.eye.center_eye + np.array([0.0, 0.0, -(loop.eye.retina_radius - 1.5e-3)])
    out = []
    for k in range(TICKS):
        if k == 0:
            loop.apply("max_speed", {"max_speed_mm_s": 20.0})
            loop.apply("goal", {"p_eye_mm": tuple(target * 1e3), "dir": (0.0, 0.0, -1.0)})
        if k == 300:
            loop.apply("eye/motion", {"motion": "scripted"})
        if k == 1200:
            loop.apply("trajectory/start", {"path": "arc", "points": None})
        loop.step(1)
        out.append(loop.arm.q_cmd.copy())
    return out


def _loop(config: ServerConfig, robot: Plant) -> ControlLoop:
    return ControlLoop(config, robot=robot)


@pytest.mark.parametrize("policy", ["adaptive", "tracked"])
def test_the_controller_on_recorded_measurements_commands_what_it_did_live(
    policy: str, tmp_path: Path
) -> None:
    config = merge(ServerConfig(), {"rcm": {"policy": policy}})
    live = RecordingRobot(SimRobot.from_config(config, register_eye(config.robot)))
    q_live = _drive(_loop(config, live))
    path = tmp_path / "robot.msgpack"
    save(live.recording, path)

    replay = ReplayRobot(load(path))
    q_replay = _drive(_loop(config, replay))

    assert len(q_replay) == len(q_live) == TICKS
    same = [bool(np.array_equal(a, b)) for a, b in zip(q_live, q_replay, strict=True)]
    assert all(same), f"first differing tick: {same.index(False)}"
    sent = np.array(replay.q_cmd)
    assert np.array_equal(sent, np.array(live.recording.q_cmd))
    assert np.array_equal(np.array(replay.qd_cmd), np.array(live.recording.qd_cmd))
    # The run moved, sensed and turned the eye: the seam carried real signals.
    assert np.ptp(sent[:, :5], axis=0).max() > 1e-3
    assert sum(m.fbg is not None for m in live.recording.ticks) == TICKS // 2
    assert not np.array_equal(live.recording.ticks[-1].R_eye_tracked, np.eye(3))


def test_a_replay_ends_with_its_recording() -> None:
    config = ServerConfig()
    live = RecordingRobot(SimRobot.from_config(config, register_eye(config.robot)))
    _loop(config, live).step(3)
    loop = _loop(config, ReplayRobot(live.recording))
    loop.step(3)
    with pytest.raises(ReplayEnded, match="ends after 3 ticks"):
        loop.step(1)


def test_a_recording_refuses_what_it_does_not_carry() -> None:
    import msgspec

    from server.plant.replay_robot import _dec_hook, _enc_hook

    with pytest.raises(TypeError, match="carries no object"):
        msgspec.msgpack.encode({"x": object()}, enc_hook=_enc_hook)
    with pytest.raises(TypeError, match="carries no complex"):
        _dec_hook(complex, [1.0])
    assert _dec_hook(np.ndarray, [1.0, 2.0]).flags.writeable is False
