"""Campaign specs: a bad one is refused with exit 2 and the key's path before anything runs
(no output directory, no Ray); a good one gives its rows in a fixed order, with seeds from
the spec alone. No test here starts Ray."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from server.config import parse_set
from server.eval.__main__ import main as eval_main
from server.eval.campaign.axes import toml_value
from server.eval.campaign.grid import rows
from server.eval.campaign.spec import MAX_ROWS, load_spec, parse_spec
from server.eval.campaign.store import CampaignDir
from server.eval.campaign.task import RunRequest, run_row

REPO = Path(__file__).resolve().parent.parent
SHORT_PATH = {
    "points": [
        {"p_eye_mm": [0.0, 0.0, -5.0], "dir": [0.0, 0.0, -1.0]},
        {"p_eye_mm": [0.5, 0.0, -5.0], "dir": [0.0, 0.0, -1.0]},
    ]
}
"""A 0.5 mm line: a run of about a second."""
GOOD = 'name = "t"\n[base]\npath = "line"\n'


def refused(tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str) -> str:
    """Run the spec; it must exit 2 having created nothing. Returns what it said."""
    spec = tmp_path / "spec.toml"
    spec.write_text(text)
    out = tmp_path / "out"
    assert eval_main(["campaign", str(spec), "--out", str(out)]) == 2
    assert not out.exists()
    err = capsys.readouterr().err
    assert err.startswith("campaign spec error: ") and err.count("\n") == 1, err
    return err


@pytest.mark.parametrize(
    ("text", "says"),
    [
        ('name = "t"\n[base\npath = "line"\n', "does not parse as TOML"),
        ('nmae = "t"\n[base]\npath = "line"\n', "nmae: unknown key"),
        ('[base]\npath = "line"\n', "name: a campaign needs a name"),
        (GOOD + "speeed = 2.0\n", "base.speeed: unknown key (known here: path, "),
        (GOOD + "[[axes]]\nsped = [1.0]\n", "axes[0].sped: unknown axis"),
        (GOOD + "[[axes]]\nik.nope = [1.0]\n", "axes[0].ik.nope[0]: unknown configuration key"),
        (GOOD + "[[axes]]\nspeed = [1.0, nan]\n", "axes[0].speed[1]: --max-speed must be in"),
        (GOOD + "[[axes]]\nik.eye_margin_m = [nan]\n", "ik.eye_margin_m[0]: ik.eye_margin_m: NaN"),
        (
            GOOD + "[[axes]]\nspeed = [60.0]\n",
            "axes[0].speed[0]: --max-speed must be in [0.05, 50]",
        ),
        (GOOD + '[[axes]]\n"loop.rate_hz" = [0.0]\n', "axes[0].loop.rate_hz[0]: loop: rate_hz"),
        (GOOD + '[[axes]]\nspeed = ["fast"]\n', "axes[0].speed[0]: must be a number"),
        (GOOD + "[[axes]]\nspeed = []\n", "axes[0].speed: an empty list"),
        (GOOD + '[[axes]]\ncombine = "grid"\n', "axes[0]: a group with no axes"),
        ('name = "t"\n[base]\npath = "missing.json"\n', "base.path: "),
        ('name = "t"\n[base]\n[[axes]]\npath = ["line", "nope.json"]\n', "axes[0].path[1]: "),
        (GOOD + '[[axes]]\nrcm_policy = ["magic"]\n', "rcm_policy[0]: must be one of registered"),
        (GOOD + '[[axes]]\ncombine = "zip"\nspeed = [1.0, 2.0]\nstall = [1.0]\n', "zip pairs"),
        (
            'name = "t"\n[base]\ntask = "vessel"\n[[axes]]\nspeed = [1.0]\n',
            "speed is an option of path runs",
        ),
        ('name = "t"\n[base]\ntask = "vesel"\n', "base: argument --task: invalid choice"),
        ('name = "t"\nrepeats = 2\n' + GOOD[11:] + "[[axes]]\nseed = [1, 2]\n", "repeats: a seed"),
        (GOOD + "[[axes]]\nfbg.seed = [1, 2]\n", "the seed is the axis `seed`"),
        (GOOD + "speed = 2.0\n[[axes]]\nspeed = [1.0]\n", "axes[0].speed: already given by base"),
        ('name = "t"\nrepeats = 0\n' + GOOD[11:], "repeats: must be an integer >= 1"),
        ('name = "t"\nseed = -1\n' + GOOD[11:], "seed: must be an integer >= 0"),
    ],
)
def test_a_bad_spec_is_refused_with_its_key(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, says: str
) -> None:
    assert says in refused(tmp_path, capsys, text)


def test_a_million_rows_need_yes_and_nothing_starts(tmp_path: Path) -> None:
    """10^6 rows are refused at once (the count comes before any row is built), and the
    campaign does not so much as import Ray."""
    speeds = ", ".join(f"{0.1 * (i + 1):.1f}" for i in range(100))
    tolerances = ", ".join(f"{0.01 * (i + 1):.2f}" for i in range(100))
    spec = tmp_path / "big.toml"
    spec.write_text(
        f'name = "big"\nrepeats = 100\n[base]\npath = "line"\n'
        f"[[axes]]\nspeed = [{speeds}]\ntolerance = [{tolerances}]\n"
    )
    code = (
        "import sys\nfrom server.eval.__main__ import main\n"
        f"c = main(['campaign', {str(spec)!r}, '--out', {str(tmp_path / 'out')!r}])\n"
        "print('ray' in sys.modules)\nsys.exit(c)\n"
    )
    r = subprocess.run(
        [sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=60
    )
    assert r.returncode == 2, r.stderr
    assert f"1,000,000 rows: more than {MAX_ROWS:,} runs needs --yes" in r.stderr
    assert r.stdout.strip() == "False"
    assert not (tmp_path / "out").exists()


def test_rows_combine_groups_in_order_with_seeds_from_the_spec(tmp_path: Path) -> None:
    (tmp_path / "short.json").write_text(json.dumps(SHORT_PATH))
    spec = parse_spec(
        'name = "t"\nseed = 10\nrepeats = 2\n[base]\npath = "short.json"\n'
        '[[axes]]\nspeed = [1.0, 2.0]\nrcm_policy = ["registered", "adaptive"]\n'
        '[[axes]]\ncombine = "zip"\ntolerance = [0.05, 0.1]\nik.eye_margin_m = [1e-4, 2e-4]\n',
        root=tmp_path,
    )
    got = rows(spec)
    assert spec.count == len(got) == 2 * 2 * 2 * 2
    assert [r.run_id for r in got[:3]] == ["r0000", "r0001", "r0002"]
    assert [r.seed for r in got[:4]] == [10, 11, 10, 11]
    assert got[0].values == {
        "speed": 1.0,
        "rcm_policy": "registered",
        "tolerance": 0.05,
        "ik.eye_margin_m": 1e-4,
    }
    assert got[2].values["ik.eye_margin_m"] == 2e-4 and got[2].values["tolerance"] == 0.1
    assert got[4].values["rcm_policy"] == "adaptive" and got[8].values["speed"] == 2.0
    argv = got[3].argv
    assert argv[:2] == ("--path", str(tmp_path / "short.json"))
    assert "--no-plots" in argv and argv[-2:] == ("--set", "fbg.seed=11")
    assert 'rcm.policy="registered"' in argv and "ik.eye_margin_m=0.0002" in argv
    assert got[3].command().endswith("--set fbg.seed=11 --out runs/r0003")
    assert [r.argv for r in rows(spec)] == [r.argv for r in got]


@pytest.mark.parametrize("value", [0.1, 1e-05, 3.0, 7, True, 'a "quoted" name', [0.0, 1.5]])
def test_a_value_reaches_the_run_exactly(value: object) -> None:
    assert parse_set([f"x.y={toml_value(value)}"]) == {"x": {"y": value}}


def test_an_output_directory_is_never_reused_and_an_edited_spec_not_resumed(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    spec = tmp_path / "spec.toml"
    spec.write_text(GOOD + "[[axes]]\nspeed = [1.0, 2.0]\n")
    out = tmp_path / "out"
    CampaignDir.create(
        out,
        spec_text=spec.read_text(),
        spec_root=tmp_path,
        rows=rows(parse_spec(spec.read_text(), root=tmp_path)),
    )
    assert eval_main(["campaign", str(spec), "--out", str(out)]) == 2
    assert "holds a campaign already: --resume" in capsys.readouterr().err
    (out / "spec.toml").write_text(GOOD + "[[axes]]\nspeed = [1.0, 3.0]\n")
    assert eval_main(["campaign", "--resume", str(out)]) == 2
    assert "no longer gives this campaign's rows" in capsys.readouterr().err
    assert list((out / "rows").iterdir()) == []


def test_a_worker_without_the_shared_directory_sends_the_run_back(tmp_path: Path) -> None:
    """The task itself, in this process: without the campaign's token in the directory it
    runs in a scratch directory and returns the files, which the driver writes."""
    (tmp_path / "short.json").write_text(json.dumps(SHORT_PATH))
    spec = parse_spec('name = "t"\n[base]\npath = "short.json"\n', root=tmp_path)
    row = rows(spec)[0]
    store = CampaignDir.create(tmp_path / "out", spec_text="", spec_root=tmp_path, rows=[row])
    store.new_token()
    outcome = run_row(RunRequest(row.run_id, row.argv, str(store.root), token="not-this-one"))
    assert outcome.error is None and outcome.exit_code in (0, 1) and outcome.files is not None
    assert {"summary.json", "run.log", "samples.csv"} <= set(outcome.files)
    assert not store.run_dir(row.run_id).exists()
    store.write_files(row.run_id, outcome.files)
    summary = json.loads((store.run_dir(row.run_id) / "summary.json").read_text())
    assert summary == outcome.summary and summary["ticks"] > 0


@pytest.mark.parametrize(("name", "count"), [("fig20", 24), ("afc", 18)])
def test_the_shipped_specs_load(name: str, count: int) -> None:
    spec = load_spec(REPO / "campaigns" / f"{name}.toml")
    assert spec.count == count == len(rows(spec))
    assert spec.figures
