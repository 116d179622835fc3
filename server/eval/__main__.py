"""``python -m server.eval``: the seed's evaluation, headless, with plots and a report.

python -m server.eval --path line|arc|circle|spiral|FILE.json [--max-speed MM_S]
                      [--sweep-speeds 1,2,5,10,20,40] --out DIR
python -m server.eval --scenario retina-press|sclera-push --out DIR
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from server.config import ConfigError, load_config
from server.eval.runner import EvalError, run_path, summarize
from server.trajectories import PATH_NAMES, PathError, from_json


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="python -m server.eval",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    what = p.add_mutually_exclusive_group(required=True)
    what.add_argument("--path", help=f"one of {', '.join(PATH_NAMES)} or a .json path file")
    what.add_argument("--scenario", choices=("retina-press", "sclera-push"))
    p.add_argument("--max-speed", type=float, default=5.0, help="mm/s (default 5)")
    p.add_argument("--sweep-speeds", help="comma-separated mm/s, e.g. 1,2,5,10,20,40")
    p.add_argument("--out", required=True, type=Path, help="output directory")
    p.add_argument("--config", help="TOML configuration overrides")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    return p.parse_args(argv)


def _speeds(text: str | None) -> list[float]:
    if not text:
        return []
    try:
        speeds = [float(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise EvalError(
            f"--sweep-speeds must be numbers separated by commas, got {text!r}"
        ) from None
    if not speeds or any(not 0.05 <= s <= 50.0 for s in speeds):
        raise EvalError("--sweep-speeds values must be in [0.05, 50] mm/s")
    return speeds


def run_path_eval(args: argparse.Namespace) -> dict:
    from server.eval import report

    config = load_config(args.config, args.set)
    if args.path.endswith(".json"):
        from_json(args.path)  # Fails early, with the file's own error, before any run.
    if not 0.05 <= args.max_speed <= 50.0:
        raise EvalError("--max-speed must be in [0.05, 50] mm/s")
    speeds = _speeds(args.sweep_speeds)
    run = run_path(config, args.path, args.max_speed, progress=True)
    summary = summarize(run)
    if speeds:
        sweep = []
        for v in speeds:
            r = run_path(config, args.path, v, progress=True)
            s = summarize(r)
            sweep.append(
                {
                    "max_speed_mm_s": v,
                    "traverse_s": s["traverse_s"],
                    "completed": s["completed"],
                    "pos_err_max_mm": s["pos_err_mm"]["max"],
                    "violations": sum(s["violations"].values()),
                }
            )
        summary["sweep"] = sweep
    args.out.mkdir(parents=True, exist_ok=True)
    report.write_samples(run, args.out / "samples.csv")
    if not args.no_plots:
        report.plot_path_run(run, summary, args.out)
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2))
    (args.out / "report.md").write_text(report.path_report(summary, args.no_plots))
    print(report.path_table(summary))
    return summary


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        if args.scenario:
            from server.eval.scenarios import run_scenario_eval

            run_scenario_eval(args)
        else:
            run_path_eval(args)
    except (PathError, EvalError, ConfigError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
