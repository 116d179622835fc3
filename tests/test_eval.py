"""The evaluation CLI, run as a user would, with its numbers checked against bounds."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest


def _eval(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "server.eval", *args],
        capture_output=True,
        text=True,
        timeout=900,
        cwd=cwd,
    )


@pytest.mark.parametrize("path", ["line", "arc"])
def test_path_at_5_mm_s_meets_the_targets(path: str, tmp_path: Path):
    out = tmp_path / path
    res = _eval("--path", path, "--max-speed", "5", "--out", str(out), cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["completed"] and s["path"] == path and s["ticks"] > 500
    assert s["pos_err_mm"]["max"] <= 0.01  # Seed tolerance 0.05 mm; aim 0.01 mm.
    assert s["dir_err_deg"]["max"] <= 1.5
    assert s["rcm_err_mm"]["max"] <= 0.01
    assert s["violations"] == {"eye_margin": 0, "joint_limit": 0, "joint_velocity": 0}
    # The traversal takes at least length / speed.
    assert s["traverse_s"] >= s["path_length_mm"] / 5.0 - 0.01
    for name in (
        "samples.csv",
        "report.md",
        "path_3d.png",
        "path_axes.png",
        "tip_error.png",
        "ik_time.png",
    ):
        assert (out / name).stat().st_size > 0, name
    rows = (out / "samples.csv").read_text().splitlines()
    assert len(rows) == s["ticks"] + 1 and rows[0].startswith("t_s,goal_x_mm")
    assert "seed" in (out / "report.md").read_text()


def test_speed_sweep_reproduces_the_shape_of_fig_20(tmp_path: Path):
    out = tmp_path / "sweep"
    res = _eval(
        "--path", "line", "--sweep-speeds", "1,5,40", "--out", str(out), "--no-plots", cwd=tmp_path
    )
    assert res.returncode == 0, res.stderr
    s = json.loads((out / "summary.json").read_text())
    sweep = {x["max_speed_mm_s"]: x["traverse_s"] for x in s["sweep"]}
    assert set(sweep) == {1.0, 5.0, 40.0}
    # Hyperbolic at low speed (about length/speed), flattening at high speed.
    assert sweep[1.0] == pytest.approx(s["path_length_mm"] / 1.0, rel=0.15)
    assert sweep[1.0] > sweep[5.0] > sweep[40.0]
    assert sweep[40.0] > s["path_length_mm"] / 40.0 * 1.2


@pytest.mark.parametrize(
    ("content", "fragment"),
    [
        ("{}", '"points"'),
        ('{"points": []}', "non-empty"),
        ('{"points": [{"p_eye_mm": [0, 0, NaN], "dir": [0, 0, -1]}]}', "NaN or infinite"),
        ("not json", "not JSON"),
        ('{"points": [{"p_eye_mm": [0, 0], "dir": [0, 0, -1]}]}', "3 entries"),
        ('{"points": [{"dir": [0, 0, -1]}]}', "needs"),
        ('{"points": [{"p_eye_mm": [0, 0, -9], "dir": [0, 0, 0]}]}', "non-zero"),
    ],
)
def test_bad_path_file_is_a_clear_error(content: str, fragment: str, tmp_path: Path):
    f = tmp_path / "bad.json"
    f.write_text(content)
    res = _eval("--path", str(f), "--out", str(tmp_path / "o"), cwd=tmp_path)
    assert res.returncode == 2
    assert "error:" in res.stderr and fragment in res.stderr
    assert not (tmp_path / "o").exists()


def test_user_path_file_is_followed(tmp_path: Path):
    pts = [{"p_eye_mm": [0.5, y, -13.5], "dir": [0, 0, -1]} for y in (-1.0, 0.0, 1.0)]
    f = tmp_path / "path.json"
    f.write_text(json.dumps({"points": pts}))
    res = _eval("--path", str(f), "--out", str(tmp_path / "o"), "--no-plots", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["completed"] and s["pos_err_mm"]["max"] < 0.01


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
