"""A campaign's speed-up on this machine: the same spec with one worker and with every core.

Runs ``python -m server.eval campaign SPEC --workers 1`` and ``--workers N`` back to back,
``--pairs`` times (the order alternates, so neither always runs on a warmer machine), and
checks each output as issue 31 judges it: every row has a result that completed, and
``report.md``'s runs table gives each run's own ``summary.json`` figures.

Prints one JSON object a pair and then ``{"speedup_median", "speedups", "wall_s_1",
"wall_s_n", "rows", "workers"}``. The wall time is the campaign's, start to exit, Ray's
start-up included.
Run: ``python bench/campaign_speedup.py [campaigns/afc.toml] [--pairs 3] [--workers 2]``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from server.eval.campaign.campaign_report import fmt  # noqa: E402
from server.eval.campaign.results import figure_value  # noqa: E402


def run(spec: Path, out: Path, workers: int) -> float:
    argv = [sys.executable, "-m", "server.eval", "campaign", str(spec), "--out", str(out)]
    argv += ["--workers", str(workers), "--no-progress"]
    start = time.perf_counter()
    r = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True)
    wall = time.perf_counter() - start
    if r.returncode != 0:
        raise SystemExit(f"campaign exited {r.returncode}:\n{r.stdout[-2000:]}{r.stderr[-2000:]}")
    return wall


def check(out: Path) -> int:
    """The number of rows; raises unless every row completed and the report is the runs'."""
    import pyarrow.parquet as pq

    rows = pq.read_table(out / "results.parquet").to_pylist()
    planned = len(json.loads((out / "campaign.json").read_text())["rows"])
    errors = [r["run_id"] for r in rows if r["error"] is not None]
    if len(rows) != planned or errors:
        raise SystemExit(f"{out}: {len(rows)} results of {planned} rows, errors in {errors}")
    report = (out / "report.md").read_text()
    table = report.split("\n## Runs\n", 1)[1].split("\n## ", 1)[0]
    lines = [line.strip("| ").split(" | ") for line in table.splitlines() if line.startswith("|")]
    head, cells = lines[0], lines[2:]
    figures = head[head.index("verdict") + 1 :]
    if len(cells) != planned:
        raise SystemExit(f"{out}: the report has {len(cells)} runs of {planned}")
    for row in cells:
        summary = {"summary": json.loads((out / "runs" / row[0] / "summary.json").read_text())}
        want = [fmt(figure_value(summary, f)) for f in figures]
        if row[-len(figures) :] != want:
            raise SystemExit(f"{out}: {row[0]}: report {row[-len(figures) :]} != summary {want}")
    return planned


def main() -> None:
    p = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    p.add_argument("spec", nargs="?", default=str(ROOT / "campaigns" / "afc.toml"))
    p.add_argument("--pairs", type=int, default=3)
    p.add_argument("--workers", type=int, default=os.cpu_count() or 2)
    args = p.parse_args()
    spec = Path(args.spec).resolve()
    speedups: list[float] = []
    walls: dict[int, list[float]] = {1: [], args.workers: []}
    rows = 0
    with tempfile.TemporaryDirectory(prefix="sher-speedup-") as tmp:
        for pair in range(args.pairs):
            order = [1, args.workers] if pair % 2 == 0 else [args.workers, 1]
            got: dict[int, float] = {}
            for workers in order:
                out = Path(tmp) / f"p{pair}-w{workers}"
                got[workers] = run(spec, out, workers)
                rows = check(out)
                walls[workers].append(round(got[workers], 1))
            speedups.append(got[1] / got[args.workers])
            line: dict[str, Any] = {"pair": pair, "order": order, "rows": rows}
            line |= {f"wall_s_{w}": round(s, 1) for w, s in got.items()}
            print(json.dumps(line | {"speedup": round(speedups[-1], 3)}), flush=True)
    print(
        json.dumps(
            {
                "speedup_median": round(statistics.median(speedups), 3),
                "speedups": [round(s, 3) for s in speedups],
                "wall_s_1": walls[1],
                "wall_s_n": walls[args.workers],
                "rows": rows,
                "workers": args.workers,
            }
        )
    )


if __name__ == "__main__":
    main()
