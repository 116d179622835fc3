"""The evaluation CLI, run as a user would, with its numbers checked against bounds and
against an independent recomputation from samples.csv."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from server.eval.samples import COLUMNS, read_samples

CENTER = np.array([0.0, 0.0, -11.5])
"""The globe centre in the eye frame (mm) with the default registration."""
RETINA_MM = 10.75
GOAL_MARGIN_MM = 0.3
DOWN = [0.0, 0.0, -1.0]


def _eval(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "server.eval", *args],
        capture_output=True,
        text=True,
        timeout=900,
        cwd=cwd,
    )


def _path_file(tmp_path: Path, name: str, points: list[list[float]], d=DOWN) -> Path:
    f = tmp_path / f"{name}.json"
    f.write_text(json.dumps({"points": [{"p_eye_mm": p, "dir": d} for p in points]}))
    return f


def _run(tmp_path: Path, path: str, *args: str, rc: int | None = 0, plots: bool = False):
    out = tmp_path / ("o_" + Path(path).stem)
    res = _eval(
        "--path", path, "--out", str(out), *([] if plots else ["--no-plots"]), *args, cwd=tmp_path
    )
    if rc is not None:
        assert res.returncode == rc, res.stderr + res.stdout
    s = json.loads((out / "summary.json").read_text())
    return s, out, res


def check_against_samples(s: dict, out: Path) -> dict[str, np.ndarray]:
    """summary.json's numbers and verdict, recomputed from samples.csv alone."""
    a = read_samples(out / "samples.csv")
    assert len(a["t_s"]) == s["ticks"]
    tip = np.stack([a[f"tip_{k}_mm"] for k in "xyz"], axis=1)
    active = np.stack([a[f"active_{k}_mm"] for k in "xyz"], axis=1)
    err = np.linalg.norm(tip - active, axis=1)
    assert err.max() == pytest.approx(s["pos_err_mm"]["max"], abs=2e-6)
    assert np.max(a["dir_err_deg"]) == pytest.approx(s["dir_err_deg"]["max"], abs=2e-4)
    # Reached: the tip within the tolerance of the point's shaped goal, once it was the goal.
    index = a["path_index"].astype(int)
    shaped = np.stack([a[f"shaped_{k}_mm"] for k in "xyz"], axis=1)
    reached = unreachable = 0
    for i in range(s["points"]):
        ticks = np.flatnonzero(index == i)
        if not len(ticks):
            # Popped on the first tick: only the first point, where the approach settled.
            assert i == 0
            reached += 1
            continue
        # The shaped goal of point i: the one shaped on its last tick as the head.
        target = shaped[ticks[-1]]
        closest = np.linalg.norm(tip[ticks[0] :] - target, axis=1).min()
        if closest <= s["tolerance_mm"] + 1e-9:
            reached += 1
        else:
            unreachable += 1
    assert (reached, unreachable) == (s["points_reached"], s["points_unreachable"])
    ok = (
        s["completed"]
        and err.max() <= s["tolerance_mm"]
        and np.max(a["dir_err_deg"]) <= s["dir_tolerance_deg"]
        and unreachable == 0
    )
    assert s["within_tolerance"] == ok
    return a


@pytest.mark.parametrize("path", ["line", "arc"])
def test_path_at_5_mm_s_meets_the_targets(path: str, tmp_path: Path):
    s, out, _ = _run(tmp_path, path, "--max-speed", "5", plots=True)
    assert s["completed"] and s["within_tolerance"] and s["path"] == path and s["ticks"] > 500
    assert s["points_reached"] == s["points"] and s["points_clamped"] == 0
    assert s["pos_err_mm"]["max"] <= 0.01  # Seed tolerance 0.05 mm; aim 0.01 mm.
    assert s["dir_err_deg"]["max"] <= 1.5
    assert s["rcm_err_mm"]["max"] <= 0.01
    assert s["violations"] == {"eye_margin": 0, "joint_limit": 0, "joint_velocity": 0}
    assert s["traverse_s"] >= s["path_length_mm"] / 5.0 - 0.01
    # The time model is close to the run (and the timeout is 3 x it + 5 s).
    assert s["time_model"]["nominal_s"] == pytest.approx(s["traverse_s"], rel=0.25)
    for name in (
        "samples.csv",
        "report.md",
        "path_3d.png",
        "path_top.png",
        "path_axes.png",
        "tip_error.png",
        "ik_time.png",
    ):
        assert (out / name).stat().st_size > 0, name
    header = (out / "samples.csv").read_text().splitlines()[0].split(",")
    assert header == COLUMNS
    a = check_against_samples(s, out)
    # Full precision: positions are not rounded to a fixed number of decimals.
    assert any(len(str(v)) > 12 for v in a["q3"][:50])
    assert "seed" in (out / "report.md").read_text()


def _retina_point(y: float, standoff: float, x: float = 0.5) -> list[float]:
    r = RETINA_MM - standoff
    return [x, y, CENTER[2] - math.sqrt(r * r - y * y - x * x)]


def test_clamped_middle_point_is_passed_at_its_shaped_goal(tmp_path: Path):
    pts = [[0.5, y, -20.0] for y in (-2.0, -1.5, -1.0, -0.5, 0.0, 0.5, 1.0, 1.5, 2.0)]
    pts[4] = [0.5, 0.0, -23.0]  # Below the retina: clamped to the margin.
    s, out, _ = _run(tmp_path, str(_path_file(tmp_path, "mid", pts)))
    assert s["completed"] and s["within_tolerance"] and s["stopped_early"] is None
    assert s["points_clamped"] == 1 and s["points_reached"] == 9 and s["points_not_run"] == 0
    c = s["clamped"][0]
    assert c["index"] == 4 and "retina_margin" in c["reason"]
    expected = np.array(pts[4]) - CENTER
    shaped = CENTER + expected / np.linalg.norm(expected) * (RETINA_MM - GOAL_MARGIN_MM)
    assert c["distance_mm"] == pytest.approx(np.linalg.norm(np.array(pts[4]) - shaped), abs=1e-6)
    assert c["shaped_mm"] == pytest.approx(shaped.tolist(), abs=1e-6)
    a = check_against_samples(s, out)
    # The clamped point's ticks carry the modification in the samples.
    mods = a["modifications"][a["path_index"] == 4]
    assert any("retina_margin" in m for m in mods)


def test_clamped_last_point_completes(tmp_path: Path):
    pts = [[0.5, y, -20.0] for y in (-2.0, -1.0, 0.0, 1.0)] + [[0.5, 2.0, -23.0]]
    s, out, _ = _run(tmp_path, str(_path_file(tmp_path, "last", pts)))
    assert s["completed"] and s["within_tolerance"]
    assert [c["index"] for c in s["clamped"]] == [4]
    assert s["points_reached"] == 5
    check_against_samples(s, out)


def test_one_point_path(tmp_path: Path):
    s, out, res = _run(tmp_path, str(_path_file(tmp_path, "one", [[0.5, 0.0, -15.0]])))
    assert s["completed"] and s["within_tolerance"] and s["points_reached"] == 1
    assert "Traceback" not in res.stderr
    check_against_samples(s, out)


def test_start_outside_the_eye_is_approached_through_its_shaped_point(tmp_path: Path):
    pts = [[0.5, 0.0, -25.0], [0.5, 1.0, -20.0], [0.5, 2.0, -20.0]]
    s, out, _ = _run(tmp_path, str(_path_file(tmp_path, "outside", pts)))
    assert s["approach"]["clamped"] and "retina_margin" in s["approach"]["modifications"]
    assert s["approach"]["distance_mm"] > 2.0
    assert s["completed"] and s["within_tolerance"] and s["points_reached"] == 3
    check_against_samples(s, out)


def test_unreachable_start_is_refused_at_once(tmp_path: Path):
    # Past the lens on the far side: shaping keeps it in the eye, but the snake cannot get
    # there through the port.
    f = _path_file(tmp_path, "far", [[-9.0, 0.0, -9.1], [-9.0, 1.0, -9.1]])
    res = _eval("--path", str(f), "--out", str(tmp_path / "o"), "--stall", "1", cwd=tmp_path)
    assert res.returncode == 2, res.stderr
    assert "cannot be reached" in res.stderr and "tip stopped" in res.stderr
    assert not (tmp_path / "o").exists()


def test_path_that_cannot_be_followed_stops_early_with_the_point_and_why(tmp_path: Path):
    pts = [[x / 2, 0.0, -8.0] for x in range(2, -14, -1)]  # Into and under the lens.
    s, out, _ = _run(tmp_path, str(_path_file(tmp_path, "lens", pts)), "--stall", "1", rc=1)
    assert not s["completed"] and not s["within_tolerance"]
    stop = s["stopped_early"]
    assert stop is not None and 0 < stop["index"] < len(pts)
    assert "stalled" in stop["reason"] and f"point {stop['index']}" in stop["reason"]
    assert s["points_unreachable"] > 0 and any("lens" in c["reason"] for c in s["clamped"])
    assert f"stopped at point {stop['index']}" in (out / "report.md").read_text()
    check_against_samples(s, out)


def test_slow_zone_sweep_completes_within_the_time_model(tmp_path: Path):
    pts = [_retina_point(-2.0 + 0.1 * k, 0.4) for k in range(41)]  # 0.4 mm above the retina
    s, _, _ = _run(tmp_path, str(_path_file(tmp_path, "slow", pts)))
    assert s["completed"] and s["within_tolerance"]
    # The old timeout (3 x length / max speed + 5 s) would have cut this run off.
    assert s["traverse_s"] > 3 * s["path_length_mm"] / 5.0 + 5.0
    assert s["time_model"]["slow_zone_s"] > 0.5 * s["traverse_s"]
    assert s["time_model"]["nominal_s"] == pytest.approx(s["traverse_s"], rel=0.2)


def test_timeout_option_stops_the_run_with_the_point(tmp_path: Path):
    s, _, _ = _run(tmp_path, "line", "--timeout", "0.5", rc=1)
    assert not s["completed"] and s["traverse_s"] is None
    assert "timeout" in s["stopped_early"]["reason"] and s["points_not_run"] > 0


def test_speed_the_joints_cannot_follow_fails_the_verdict(tmp_path: Path):
    f = _path_file(tmp_path, "two", [[0.5, -3.0, -13.5], [0.5, 3.0, -13.5]])
    s, out, res = _run(tmp_path, str(f), "--max-speed", "40", rc=1)
    assert s["completed"]  # It gets there, late and off the line: the verdict says so.
    assert not s["within_tolerance"] and s["pos_err_mm"]["max"] > 1.0
    assert any("position error" in x for x in s["verdict_failures"])
    assert "FAIL" in res.stdout
    check_against_samples(s, out)
    # A looser tolerance passes the position part.
    s2, _, _ = _run(tmp_path, str(f), "--max-speed", "40", "--tolerance", "5", rc=None)
    assert not any("position error" in x for x in s2["verdict_failures"])


@pytest.mark.timeout(1500)  # Six runs; slow on a loaded 2-core machine.
def test_speed_sweep_shows_the_queue_and_the_joint_knee(tmp_path: Path):
    out = tmp_path / "sweep"
    res = _eval("--path", "line", "--sweep-speeds", "5,20,40", "--out", str(out), cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    s = json.loads((out / "summary.json").read_text())
    dense = {x["max_speed_mm_s"]: x["traverse_s"] for x in s["sweep"]}
    two = {x["max_speed_mm_s"]: x for x in s["sweep_two_point"]}
    L = s["path_length_mm"]
    # Dense line: below the commanded speed at every speed (the queue's pacing).
    assert dense[5.0] > dense[20.0] > dense[40.0]
    assert dense[5.0] > 1.2 * L / 5.0
    # Two-point line: length/speed up to the knee, then flat (the joints).
    assert two[5.0]["traverse_s"] == pytest.approx(L / 5.0, rel=0.05)
    assert two[40.0]["traverse_s"] == pytest.approx(two[20.0]["traverse_s"], rel=0.1)
    assert L / two[40.0]["traverse_s"] < 25.0
    assert two[5.0]["within_tolerance"] and not two[40.0]["within_tolerance"]
    for x in (*s["sweep"], *s["sweep_two_point"]):
        samples = out / x["samples"]  # relative to the output directory
        assert samples.stat().st_size > 0
    assert (out / "sweep.png").stat().st_size > 0
    text = (out / "report.md").read_text()
    assert "Two-point line" in text and "queue's pacing" in text


@pytest.mark.parametrize(
    ("content", "fragment"),
    [
        ("{}", '"points"'),
        ('{"points": []}', "non-empty"),
        ('{"points": [{"p_eye_mm": [0, 0, NaN], "dir": [0, 0, -1]}]}', "NaN or infinite"),
        ("not json", "not JSON"),
        ("", "not JSON"),
        ('{"points": [{"p_eye_mm": [0, 0], "dir": [0, 0, -1]}]}', "3 entries"),
        ('{"points": [{"dir": [0, 0, -1]}]}', "needs"),
        ('{"points": [{"p_eye_mm": [0, 0, -9], "dir": [0, 0, 0]}]}', "non-zero"),
        ('{"points": [{"p_eye_mm": [0, 0, -90], "dir": [0, 0, -1]}]}', "within 50"),
    ],
)
def test_bad_path_file_is_a_clear_error(content: str, fragment: str, tmp_path: Path):
    f = tmp_path / "bad.json"
    f.write_text(content)
    res = _eval("--path", str(f), "--out", str(tmp_path / "o"), cwd=tmp_path)
    assert res.returncode == 2
    assert "error:" in res.stderr and fragment in res.stderr
    assert "Traceback" not in res.stderr
    assert not (tmp_path / "o").exists()


def test_help_documents_the_exit_status(tmp_path: Path):
    res = _eval("--help", cwd=tmp_path)
    assert res.returncode == 0
    for text in ("exit status", "0  pass", "1  tolerance missed", "2  bad input", "--replay"):
        assert text in res.stdout, text


@pytest.mark.parametrize("scenario", ["retina-press", "sclera-push"])
def test_force_scenarios_meet_the_targets(scenario: str, tmp_path: Path):
    out = tmp_path / scenario
    res = _eval("--scenario", scenario, "--out", str(out), cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["tip_force_err_mN"]["rms"] <= 0.3
    assert s["sclera_force_err_mN"]["rms"] <= 3.0
    margin = 0.5 if scenario == "retina-press" else 5.0
    thr = s["alarm_threshold_mN"]
    assert s["true_force_at_alarm_mN"] is not None
    assert s["true_force_at_alarm_mN"] <= thr + margin
    assert s["max_true_after_alarm_mN"] <= thr + margin
    assert s["alarm_latency_ms"] is not None
    assert any(e["to"] == "HALT" for e in s["events"])
    assert s["events"][-1]["to"] in ("NORMAL", "WARN")  # Acknowledged after retreating.
    assert (out / "forces.png").stat().st_size > 0
    if scenario == "sclera-push":
        assert s["sclera_dist_err_mm"]["rms"] is not None and s["sclera_dist_err_mm"]["rms"] < 2.0
    # The samples hold the forces (estimate and truth) and the safety state of every tick.
    a = read_samples(out / "samples.csv")
    assert len(a["t_s"]) == s["ticks"]
    key = "tip_force_true_mN" if scenario == "retina-press" else "sclera_force_true_mN"
    assert a[key].max() == pytest.approx(s["max_true_force_mN"], abs=1e-3)
    assert "HALT" in set(a["safety_state"])


def test_eye_motion_scenario_meets_the_targets(tmp_path: Path):
    """The scripted patient motion under each RCM policy (ground truth throughout)."""
    out = tmp_path / "eye"
    res = _eval("--scenario", "eye-motion", "--out", str(out), "--no-plots", cwd=tmp_path)
    assert res.returncode == 0, res.stderr + res.stdout
    s = json.loads((out / "summary.json").read_text())
    keys = {
        "sclera_force_max_mN",
        "sclera_force_rms_mN",
        "halts",
        "tip_err_eye_rms_mm",
        "retina_violations",
    }
    assert set(s["policies"]) == {"registered", "adaptive", "tracked"}
    for p in s["policies"].values():
        assert keys <= set(p)
    reg, ada, trk = (s["policies"][k] for k in ("registered", "adaptive", "tracked"))
    assert reg["sclera_force_max_mN"] > s["sclera_alarm_mN"] and reg["halts"] >= 1
    assert ada["sclera_force_max_mN"] < 60.0 and ada["sclera_force_rms_mN"] < 25.0
    assert ada["halts"] == 0 and ada["retina_violations"] == 0
    assert ada["tip_err_eye_rms_mm"] <= 0.05
    assert trk["sclera_force_max_mN"] <= ada["sclera_force_max_mN"]
    assert s["targets_met"]
    # Every figure from samples.csv of each run; the eye's rotation is in them.
    for policy, p in s["policies"].items():
        runs = {r: read_samples(out / f"samples_{policy}_{r}.csv") for r in ("hold", "vessel")}
        top = max(float(a["sclera_force_true_mN"].max()) for a in runs.values())
        assert top == pytest.approx(p["sclera_force_max_mN"], abs=1e-6)
        hold = runs["hold"]
        true = np.stack([hold[f"eye_rot_{a}_deg"] for a in "xyz"], axis=1)
        est = np.stack([hold[f"eye_rot_est_{a}_deg"] for a in "xyz"], axis=1)
        assert np.linalg.norm(true, axis=1).max() > 1.0  # The globe turned (degrees).
        gap = float(np.linalg.norm(true - est, axis=1).max())
        if policy == "tracked":
            assert gap < 1e-6, gap  # The tracker's belief is the truth.
        if policy == "registered":
            assert np.all(est == 0.0), "registered believes the registered pose"


def test_vessel_task_meets_the_targets(tmp_path: Path):
    out = tmp_path / "vessel"
    res = _eval("--task", "vessel", "--out", str(out), cwd=tmp_path)
    assert res.returncode == 0, res.stderr + res.stdout
    s = json.loads((out / "summary.json").read_text())
    for run in (s, s["fixture"], s["no_fixture"]):
        for key in (
            "lateral_mean_mm",
            "lateral_max_mm",
            "height_mean_mm",
            "peak_tip_force_mN",
            "peak_sclera_force_mN",
            "alarms",
            "duration_s",
        ):
            assert key in run, key
    assert s["lateral_mean_mm"] <= 0.02 and s["lateral_max_mm"] <= 0.05
    assert s["peak_tip_force_mN"] <= 1.0 and s["alarms"] == 0
    assert s["height_mean_mm"] == pytest.approx(0.3, abs=0.01)
    assert s["fixture"]["lateral_mean_mm"] < s["no_fixture"]["lateral_mean_mm"]
    assert s["progress"] > 0.95
