"""``python -m server.eval``: the seed's evaluation, headless, with plots and a report.

python -m server.eval --path line|arc|circle|spiral|FILE.json [--max-speed MM_S]
                      [--tolerance MM] [--timeout S] [--sweep-speeds 1,2,5,10,20,40] --out DIR
python -m server.eval --scenario retina-press|sclera-push|eye-motion --out DIR
python -m server.eval --task vessel --out DIR
python -m server.eval --replay FILE.mcap|FILE.jsonl --out DIR
python -m server.eval campaign SPEC.toml --out DIR  (a grid of runs on Ray: docs/campaigns.md)

Every point of a path passes through goal shaping; a point it must clamp (outside the eye,
in the lens keep-out, below the retina margin) counts as reached when the tip reaches its
shaped goal, and is listed as clamped with the reason and the distance. A run goes to the
end of the path unless it stalls (no progress for --stall seconds) or passes the timeout
(default 3 × the time model + 5 s); it then says at which point and why.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from server.config import ConfigError, ServerConfig, load_config
from server.control.paths import PATH_NAMES, PathError, PathPoint, load_points, make_path
from server.eval.path_summary import summarize
from server.eval.runner import (
    DIR_TOLERANCE_DEG,
    STALL_S,
    TOLERANCE_MM,
    EvalError,
    PathRun,
    run_path,
)
from server.protocol.recording import RecordingError

EPILOG = """\
exit status:
  0  pass: within the tolerance (position and direction), every point reached, the run
     went to the end of the path (for --replay: ran to the end of the recording)
  1  tolerance missed: an error above the tolerance, a point never reached, or the run
     stopped early (summary.json says where and why)
  2  bad input: a malformed or empty path file, a path whose start cannot be reached, an
     unreadable recording, bad options (nothing is written)
"""


def build_parser(*, exit_on_error: bool = True) -> argparse.ArgumentParser:
    """The options of one evaluation (a campaign checks its rows with ``exit_on_error=False``)."""
    p = argparse.ArgumentParser(
        prog="python -m server.eval",
        description=__doc__,
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        exit_on_error=exit_on_error,
    )
    what = p.add_mutually_exclusive_group(required=True)
    what.add_argument("--path", help=f"one of {', '.join(PATH_NAMES)} or a .json path file")
    what.add_argument("--scenario", choices=("retina-press", "sclera-push", "eye-motion"))
    what.add_argument("--task", choices=("vessel",), help="the vessel-following task's score")
    what.add_argument(
        "--replay", type=Path, help="a recorded session (.mcap from the server, or .jsonl poses)"
    )
    p.add_argument("--max-speed", type=float, default=5.0, help="mm/s (default 5)")
    p.add_argument("--sweep-speeds", help="comma-separated mm/s, e.g. 1,2,5,10,20,40")
    p.add_argument(
        "--tolerance",
        type=float,
        default=TOLERANCE_MM,
        help=f"position tolerance in mm for the verdict (default the seed's {TOLERANCE_MM})",
    )
    p.add_argument(
        "--dir-tolerance",
        type=float,
        default=DIR_TOLERANCE_DEG,
        help=f"direction tolerance in degrees (default the seed's {DIR_TOLERANCE_DEG})",
    )
    p.add_argument("--timeout", type=float, help="seconds of simulated traversal (default: model)")
    p.add_argument(
        "--stall",
        type=float,
        default=STALL_S,
        help=f"end a run after this many seconds without progress (default {STALL_S})",
    )
    p.add_argument("--out", required=True, type=Path, help="output directory")
    p.add_argument("--config", help="TOML configuration overrides")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    return p


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    return build_parser().parse_args(argv)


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


def check_options(args: argparse.Namespace) -> None:
    """Raise ``EvalError`` unless the run's numeric options are in their ranges."""
    if not 0.05 <= args.max_speed <= 50.0:
        raise EvalError("--max-speed must be in [0.05, 50] mm/s")
    if not 0.0 < args.tolerance <= 10.0:
        raise EvalError("--tolerance must be in (0, 10] mm")
    if not 0.0 < args.dir_tolerance <= 180.0:
        raise EvalError("--dir-tolerance must be in (0, 180] degrees")
    if args.timeout is not None and not 0.0 < args.timeout <= 3600.0:
        raise EvalError("--timeout must be in (0, 3600] s")
    if not 0.01 <= args.stall <= 600.0:
        raise EvalError("--stall must be in [0.01, 600] s")


def two_point(path: list[PathPoint]) -> list[PathPoint] | None:
    """The path's end points as a two-point line (None if they are < 1 mm apart)."""
    a, b = path[0], path[-1]
    if np.linalg.norm(b.p_eye - a.p_eye) < 1e-3:
        return None
    return [a, b]


def _sweep(
    config: ServerConfig,
    name: str,
    points: list[PathPoint],
    speeds: list[float],
    args: argparse.Namespace,
    out: Path,
    tag: str,
) -> list[dict]:
    from server.eval.samples import write_samples

    rows = []
    for v in speeds:
        r = _run(config, name, points, v, args)
        s = summarize(r)
        f = out / f"samples_{tag}_{v:g}.csv"
        write_samples(r.records, f, r.dt)
        rows.append(
            {
                "max_speed_mm_s": v,
                "traverse_s": s["traverse_s"],
                "model_s": s["time_model"]["nominal_s"],
                "length_mm": s["shaped_length_mm"],
                "completed": s["completed"],
                "within_tolerance": s["within_tolerance"],
                "pos_err_max_mm": s["pos_err_mm"]["max"],
                "violations": sum(s["violations"].values()),
                "samples": str(f.relative_to(out.parent)),
            }
        )
    return rows


def _run(
    config: ServerConfig, name: str, points: list[PathPoint], v: float, args: argparse.Namespace
) -> PathRun:
    return run_path(
        config,
        name,
        v,
        points=points,
        timeout_s=args.timeout,
        stall_s=args.stall,
        tolerance_mm=args.tolerance,
        dir_tolerance_deg=args.dir_tolerance,
        progress=True,
    )


def run_path_eval(args: argparse.Namespace) -> dict:
    from server.eval import plots, report
    from server.eval.samples import write_samples
    from server.model.eye import register_eye

    config = load_config(args.config, args.set)
    check_options(args)
    if args.path.endswith(".json"):
        points = load_points(args.path)  # Fails early, with the file's own error.
    else:
        points = make_path(args.path, register_eye(config.robot))
    speeds = _speeds(args.sweep_speeds)
    run = _run(config, args.path, points, args.max_speed, args)
    summary = summarize(run)
    args.out.mkdir(parents=True, exist_ok=True)
    if speeds:
        sweep_dir = args.out / "sweep"
        sweep_dir.mkdir(exist_ok=True)
        tag = report.label(args.path)
        summary["sweep"] = _sweep(config, args.path, points, speeds, args, sweep_dir, tag)
        sweeps = {tag: summary["sweep"]}
        lengths = {tag: summary["shaped_length_mm"]}
        line2 = two_point(points)
        if line2 is not None:
            rows = _sweep(config, "two-point", line2, speeds, args, sweep_dir, "two-point")
            summary["sweep_two_point"] = rows
            sweeps["two-point line"] = rows
            lengths["two-point line"] = rows[0]["length_mm"]
        if not args.no_plots:
            plots.sweep_plot(sweeps, lengths, args.out)
    write_samples(run.records, args.out / "samples.csv", run.dt)
    if not args.no_plots:
        report.plot_path_run(run, summary, args.out)
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2))
    vmax = config.robot.max_velocity()
    (args.out / "report.md").write_text(
        report.path_report(
            summary,
            args.no_plots,
            gain=config.ik.shaping.gain_per_s,
            w_rot=min(vmax[3], vmax[4]),
        )
    )
    print(report.path_table(summary))
    return summary


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["campaign"]:
        from server.eval.campaign.campaign_cli import main as campaign_main

        return campaign_main(argv[1:])
    args = parse_args(argv)
    try:
        if args.scenario == "eye-motion" or args.task:
            from server.eval.eye_motion import run_eye_motion_eval, run_vessel_task_eval

            run = run_vessel_task_eval if args.task else run_eye_motion_eval
            return 0 if run(args)["targets_met"] else 1
        if args.scenario:
            from server.eval.scenarios import run_scenario_eval

            run_scenario_eval(args)
            return 0
        if args.replay is not None:
            from server.eval.replay import run_replay_eval

            summary = run_replay_eval(args)
        else:
            summary = run_path_eval(args)
    except (PathError, EvalError, ConfigError, RecordingError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0 if summary["within_tolerance"] else 1


if __name__ == "__main__":
    sys.exit(main())
