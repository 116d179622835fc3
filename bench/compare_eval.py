"""Behaviour unchanged: the evaluation's outputs of this tree against a reference tree's.

Runs the same ``python -m server.eval`` invocations in both trees (each in its own working
directory, each importing its own ``server``) and compares what they wrote: every number of
``summary.json`` and every field of ``samples.csv``. ``--tol 0`` (the default) asks for bit
identity; a compiled core may be judged at ``--tol 1e-9`` (relative and absolute). Timing
fields (``*_ms*``, ``wall*``) are left out, since they measure the machine, not behaviour.

Where they differ, ``worst_abs`` gives each field's largest absolute difference (the
twelve largest), so a run at 1e-9 shows where the figures part and by how much.

Run: ``python bench/compare_eval.py --against /path/to/reference-tree [--runs arc,line-sweep]
[--tol 0] [--out DIR]``. A reference tree is a checkout, e.g. ``git worktree add /tmp/ref
89c5687``. Prints one JSON object per run and a verdict; exits 1 when any run differs.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent

RUNS: dict[str, list[str]] = {
    "arc": ["--path", "arc"],
    "line-sweep": ["--path", "line", "--sweep-speeds", "1,5,20"],
    "eye-motion": ["--scenario", "eye-motion"],
    "vessel": ["--task", "vessel"],
}
"""The runs issue #28 names (``--replay`` takes a recording: ``--replay FILE`` adds it)."""
TIMING = ("_ms", "wall", "elapsed", "time_s", "ik_time", "realtime")
"""A key or column with one of these in its name is timing, not behaviour."""


def run(tree: Path, argv: list[str], out: Path) -> int:
    """``python -m server.eval ARGV --out OUT`` with ``tree`` as the importable package."""
    cmd = [sys.executable, "-m", "server.eval", *argv, "--out", str(out)]
    env = {**os.environ, "PYTHONPATH": str(tree), "MPLBACKEND": "Agg"}
    done = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True)
    (out / "stderr.txt").parent.mkdir(parents=True, exist_ok=True)
    (out / "stderr.txt").write_text(done.stderr)
    return done.returncode


def _timing(key: str) -> bool:
    return any(t in key for t in TIMING)


def _flat(obj: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(obj, dict):
        out: dict[str, Any] = {}
        for k, v in obj.items():
            out |= _flat(v, f"{prefix}{k}.")
        return out
    if isinstance(obj, list):
        out = {}
        for i, v in enumerate(obj):
            out |= _flat(v, f"{prefix}{i}.")
        return out
    return {prefix.rstrip("."): obj}


def _same(a: Any, b: Any, tol: float) -> bool:
    if isinstance(a, int | float) and isinstance(b, int | float) and tol > 0:
        fa, fb = float(a), float(b)
        if math.isnan(fa) and math.isnan(fb):
            return True
        return abs(fa - fb) <= tol * max(1.0, abs(fa), abs(fb))
    return a == b or (a != a and b != b)  # NaN == NaN for this purpose.


def _num(text: str) -> Any:
    try:
        return float(text)
    except ValueError:
        return text


def _pairs(ours: Path, ref: Path, pattern: str, diffs: list[str]) -> list[tuple[Path, Path, Path]]:
    """(relative path, ours, reference) of each reference file; one missing here is a diff."""
    out = []
    for theirs in sorted(ref.rglob(pattern)):
        rel = theirs.relative_to(ref)
        if (ours / rel).exists():
            out.append((rel, ours / rel, theirs))
        else:
            diffs.append(f"{rel}: missing")
    return out


def compare(ours: Path, ref: Path, tol: float) -> list[str]:
    """The differences between two output directories (empty: the same)."""
    diffs: list[str] = []
    for rel, mine, theirs in _pairs(ours, ref, "summary.json", diffs):
        a, b = _flat(json.loads(mine.read_text())), _flat(json.loads(theirs.read_text()))
        for key in sorted(set(a) | set(b)):
            if _timing(key):
                continue
            if key not in a or key not in b or not _same(a[key], b[key], tol):
                diffs.append(f"{rel}:{key}: {a.get(key)!r} != {b.get(key)!r}")
    for rel, mine, theirs in _pairs(ours, ref, "samples*.csv", diffs):
        with mine.open() as fa, theirs.open() as fb:
            ra, rb = list(csv.DictReader(fa)), list(csv.DictReader(fb))
        if len(ra) != len(rb):
            diffs.append(f"{rel}: {len(ra)} rows != {len(rb)}")
            continue
        for i, (x, y) in enumerate(zip(ra, rb, strict=True)):
            for col in sorted(set(x) | set(y)):
                if _timing(col):
                    continue
                vx, vy = _num(x.get(col, "")), _num(y.get(col, ""))
                if not _same(vx, vy, tol):
                    diffs.append(f"{rel}:row {i}:{col}: {x.get(col)!r} != {y.get(col)!r}")
                    break
            if len(diffs) > 50:
                return diffs
    return diffs


def worst_columns(ours: Path, ref: Path) -> dict[str, float]:
    """Per numeric column of the samples (and summary key), the largest absolute difference,
    where it is not 0: where two runs part, and by how much (the diff list stops at 50)."""
    worst: dict[str, float] = {}

    def note(key: str, a: Any, b: Any) -> None:
        if isinstance(a, int | float) and isinstance(b, int | float) and not _timing(key):
            fa, fb = float(a), float(b)
            if not (math.isnan(fa) and math.isnan(fb)) and fa != fb:
                worst[key] = max(worst.get(key, 0.0), abs(fa - fb))

    for _, mine, theirs in _pairs(ours, ref, "summary.json", []):
        a, b = _flat(json.loads(mine.read_text())), _flat(json.loads(theirs.read_text()))
        for key in set(a) & set(b):
            note(key, a[key], b[key])
    for _, mine, theirs in _pairs(ours, ref, "samples*.csv", []):
        with mine.open() as fa, theirs.open() as fb:
            for x, y in zip(csv.DictReader(fa), csv.DictReader(fb), strict=False):
                for col in set(x) & set(y):
                    note(col, _num(x[col]), _num(y[col]))
    return dict(sorted(worst.items(), key=lambda kv: -kv[1]))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    p.add_argument("--against", type=Path, required=True, help="the reference tree")
    p.add_argument("--runs", default=",".join(RUNS), help=f"of {', '.join(RUNS)}")
    p.add_argument("--replay", type=Path, help="also --replay this recording in both trees")
    p.add_argument("--tol", type=float, default=0.0, help="0: bit identity (default)")
    p.add_argument("--out", type=Path, help="keep the outputs here (default: a temp dir)")
    args = p.parse_args(argv)
    runs = {name: RUNS[name] for name in args.runs.split(",") if name}
    if args.replay is not None:
        runs["replay"] = ["--replay", str(args.replay.resolve())]
    base = args.out or Path(tempfile.mkdtemp(prefix="compare-eval-"))
    failed = 0
    for name, run_argv in runs.items():
        rcs = {}
        for label, tree in (("ours", ROOT), ("ref", args.against.resolve())):
            rcs[label] = run(tree, run_argv, base / label / name)
        diffs = compare(base / "ours" / name, base / "ref" / name, args.tol)
        same = not diffs and rcs["ours"] == rcs["ref"]
        failed += not same
        line = {"run": name, "same": same, "exit": rcs, "diffs": len(diffs), "first": diffs[:5]}
        if diffs:
            worst = worst_columns(base / "ours" / name, base / "ref" / name)
            line["worst_abs"] = {k: float(f"{v:.3g}") for k, v in list(worst.items())[:12]}
        print(json.dumps(line), flush=True)
    print(json.dumps({"verdict": "same" if not failed else "different", "outputs": str(base)}))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
