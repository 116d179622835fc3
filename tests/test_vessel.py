"""The vessel task: the file format, the score against hand-made tip tracks, the fixture."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from server.control.vessel_task import (
    DEFAULT_VESSEL,
    VesselError,
    VesselTask,
    VesselTaskConfig,
    default_vessel,
    load_vessel,
    parse_vessel,
)
from server.model.eye import register_eye
from server.model.robot_config import RobotConfig

EYE = register_eye(RobotConfig())
C = EYE.center_eye
R = EYE.retina_radius


def _on_sphere(x_mm: float, y_mm: float) -> np.ndarray:
    v = np.array([x_mm * 1e-3, y_mm * 1e-3, -R])
    return C + R * v / np.linalg.norm(v)


def _straight() -> dict:
    """A vessel along y at x = 0, through the posterior pole."""
    pts = [(_on_sphere(0.0, y) * 1e3).tolist() for y in np.linspace(-2.0, 2.0, 41)]
    return {"name": "straight", "diameter_mm": 0.1, "branches": [{"points_eye_mm": pts}]}


def _lift(p_surface: np.ndarray, height: float) -> np.ndarray:
    u = (p_surface - C) / np.linalg.norm(p_surface - C)
    return C + u * (R - height)


def test_the_shipped_vessel_loads_on_the_retina():
    v = default_vessel(EYE)
    assert len(v.branches) == 2 and 0.1e-3 <= v.diameter_m <= 0.15e-3
    for b in v.branches:
        assert np.allclose(np.linalg.norm(b - C, axis=1), R, atol=1e-12)
    assert load_vessel(DEFAULT_VESSEL, EYE).length_m == pytest.approx(v.length_m)


@pytest.mark.parametrize(
    ("mutate", "fragment"),
    [
        (lambda o: o.pop("branches"), "branches"),
        (lambda o: o.update(extra=1), "a vessel is"),
        (lambda o: o.update(diameter_mm=float("nan")), "finite"),
        (lambda o: o.update(diameter_mm=5.0), "diameter_mm"),
        (lambda o: o["branches"][0]["points_eye_mm"].__setitem__(3, [0, 0]), "[x, y, z]"),
        (lambda o: o["branches"][0]["points_eye_mm"].__setitem__(3, [0, 0, -11.5]), "off the"),
        (lambda o: o["branches"][0].update(points_eye_mm=[[0, 0, -22.25]]), "2 to"),
        (lambda o: o["branches"][0]["points_eye_mm"].__setitem__(3, [0, "a", 0]), "finite"),
    ],
)
def test_bad_vessels_are_refused_with_the_place(mutate, fragment: str):
    obj = _straight()
    mutate(obj)
    with pytest.raises(VesselError, match=fragment.replace("[", r"\[").replace("]", r"\]")):
        parse_vessel(obj, EYE)


def test_a_file_that_is_not_json_is_a_vessel_error(tmp_path: Path):
    f = tmp_path / "v.json"
    f.write_text("{not json")
    with pytest.raises(VesselError):
        load_vessel(f, EYE)


def test_a_vessel_file_is_read_bounded_and_never_blocks(tmp_path: Path):
    """A FIFO named as the vessel is refused at once (it blocked the reader until a writer
    came); a file over the limit is refused unread (one was read whole, then cut)."""
    import os
    import threading

    from server.control.vessel_task import MAX_VESSEL_FILE_BYTES

    fifo = tmp_path / "v.json"
    os.mkfifo(fifo)
    got: list[BaseException] = []

    def load() -> None:
        try:
            load_vessel(fifo, EYE)
        except VesselError as e:
            got.append(e)

    reader = threading.Thread(target=load, daemon=True)
    reader.start()
    reader.join(10.0)
    if reader.is_alive():  # Unblock the stuck reader before failing.
        os.close(os.open(fifo, os.O_WRONLY | os.O_NONBLOCK))
    assert not reader.is_alive() and "not a regular file" in str(got[0])
    big = tmp_path / "big.json"
    big.write_bytes(b" " * (MAX_VESSEL_FILE_BYTES + 1) + b"{}")
    with pytest.raises(VesselError, match=f"bytes > {MAX_VESSEL_FILE_BYTES}"):
        load_vessel(big, EYE)


def test_round_trip_through_json():
    v = parse_vessel(_straight(), EYE)
    again = parse_vessel(json.loads(json.dumps(v.to_json())), EYE)
    assert np.allclose(again.branches[0], v.branches[0], atol=1e-9)


def _task() -> VesselTask:
    return VesselTask(parse_vessel(_straight(), EYE), EYE, VesselTaskConfig())


def test_score_of_a_track_beside_the_vessel():
    """A tip 0.3 mm up and 30 µm to the side (along the surface) along half the vessel."""
    task = _task()
    offset = 0.03  # mm
    ys = np.linspace(-2.0, 0.0, 201)
    for k, y in enumerate(ys):
        tip = _lift(_on_sphere(offset, y), 0.3e-3)
        task.update(k * 1e-3, tip, tip_force_mN=0.2, sclera_force_mN=10.0 + k * 0.01)
    s = task.summary()
    # The chord between the surface points: the arc of 30 µm at 10.75 mm, to 1e-6 mm.
    assert s["lateral_mean_mm"] == pytest.approx(offset, abs=2e-4)
    assert s["lateral_max_mm"] == pytest.approx(offset, abs=2e-4)
    assert s["height_mean_mm"] == pytest.approx(0.3, abs=1e-9)
    # Covered: samples within one diameter (0.1 mm) of the track, which ends at y = 0.
    assert s["progress"] == pytest.approx((2.0 + math.sqrt(0.1**2 - offset**2)) / 4.0, abs=0.005)
    assert s["peak_tip_force_mN"] == 0.2 and s["peak_sclera_force_mN"] == pytest.approx(12.0)
    assert s["duration_s"] == pytest.approx(0.2)
    assert s["alarms"] == 0 and s["ticks_scored"] == 201


def test_ticks_too_high_or_off_the_vessel_do_not_count_but_alarms_do():
    task = _task()
    task.update(0.0, _lift(_on_sphere(0.0, 0.0), 2e-3), tip_force_mN=0.0, sclera_force_mN=0.0)
    task.update(0.001, _lift(_on_sphere(3.0, 0.0), 0.3e-3), tip_force_mN=0, sclera_force_mN=0)
    assert task.n == 0 and math.isfinite(task.lateral_now)
    latched = (("tip_force", 0.5),)
    task.update(
        0.002, _lift(_on_sphere(0, 0), 3e-4), tip_force_mN=8, sclera_force_mN=0, latched=latched
    )
    task.update(
        0.003, _lift(_on_sphere(0, 0), 3e-4), tip_force_mN=8, sclera_force_mN=0, latched=latched
    )
    assert task.alarms == 1 and task.n == 2


def test_fixture_pulls_the_goal_toward_the_centreline_at_its_height():
    task = _task()
    goal = _lift(_on_sphere(0.1, 0.5), 0.3e-3)
    pulled = task.fixture_goal(goal)
    on_line = _lift(_on_sphere(0.0, 0.5), 0.3e-3)
    assert np.linalg.norm(pulled - on_line) == pytest.approx(
        (1.0 - task.fixture_gain) * np.linalg.norm(goal - on_line), rel=0.05
    )
    far = _lift(_on_sphere(1.0, 0.5), 0.3e-3)  # Outside the capture: left alone.
    assert np.array_equal(task.fixture_goal(far), far)
