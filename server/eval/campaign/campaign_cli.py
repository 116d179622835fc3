"""``python -m server.eval campaign``: a grid of evaluations on Ray (docs/campaigns.md).

python -m server.eval campaign SPEC.toml --out DIR [--workers N] [--address ADDRESS] [--yes]
python -m server.eval campaign --resume DIR [--workers N] [--address ADDRESS]
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

from server.eval.campaign.campaign_report import write_report
from server.eval.campaign.grid import Row
from server.eval.campaign.grid import rows as spec_rows
from server.eval.campaign.results import write_parquet
from server.eval.campaign.spec import MAX_ROWS, CampaignSpec, SpecError, load_spec
from server.eval.campaign.store import CampaignDir, CampaignDirError

EPILOG = f"""\
exit status:
  0  every run has a result and completed (its verdict, pass or fail, is in the results)
  1  some runs did not complete (their error and log are in the results)
  2  a bad spec or option, refused before anything runs (the message names the key), or
     an output directory that cannot take the campaign
  3  the Ray cluster could not be reached or started
  130 interrupted: the finished runs are kept, --resume DIR runs the rest

More than {MAX_ROWS:,} rows need --yes.
"""


def _workers(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text!r}") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {n}")
    return n


def parse_args(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="python -m server.eval campaign",
        description=__doc__,
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("spec", nargs="?", type=Path, help="the campaign's TOML spec")
    p.add_argument("--out", type=Path, help="a new (or empty) output directory")
    p.add_argument(
        "--resume", type=Path, metavar="DIR", help="run the rows of DIR that have no result"
    )
    p.add_argument(
        "--workers",
        type=_workers,
        help="runs at once (default: one per core here, or the cluster's CPUs)",
    )
    p.add_argument(
        "--address",
        help="an existing Ray cluster: auto, HOST:PORT (its head), or ray://HOST:10001 "
        "(default: a local cluster of this machine's cores)",
    )
    p.add_argument("--yes", action="store_true", help=f"run more than {MAX_ROWS:,} rows")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = p.parse_args(argv)
    if args.resume is not None and (args.spec is not None or args.out is not None):
        p.error("--resume DIR takes neither a spec nor --out (the spec is DIR/spec.toml)")
    if args.resume is None and (args.spec is None or args.out is None):
        p.error("give SPEC.toml and --out DIR, or --resume DIR")
    return args


def _open(args: argparse.Namespace) -> tuple[CampaignDir, CampaignSpec, list[Row]]:
    """The campaign's directory, spec and rows: a new campaign, or the one to resume."""
    if args.resume is not None:
        store = CampaignDir.open(args.resume)
        spec = load_spec(store.spec_file, yes=True, root=store.spec_root())
        rows = spec_rows(spec)
        store.check_rows(rows)
        return store, spec, rows
    spec = load_spec(args.spec, yes=args.yes)
    rows = spec_rows(spec)
    store = CampaignDir.create(
        args.out, spec_text=args.spec.read_text(), spec_root=args.spec.parent.resolve(), rows=rows
    )
    return store, spec, rows


def main(argv: list[str]) -> int:
    args = parse_args(argv)
    source = args.resume / "spec.toml" if args.resume is not None else args.spec
    try:
        store, spec, rows = _open(args)
    except SpecError as e:
        print(f"campaign spec error: {source}: {e}", file=sys.stderr)
        return 2
    except CampaignDirError as e:
        print(f"campaign error: {e}", file=sys.stderr)
        return 2
    finished = store.finished()
    todo = [r for r in rows if r.run_id not in finished]
    for row in todo:  # What a killed run left behind.
        shutil.rmtree(store.run_dir(row.run_id), ignore_errors=True)
    if todo:
        from server.eval.campaign.engine import CampaignRunner, ClusterUnavailable, RayCluster

        try:
            cluster = RayCluster.start(address=args.address, workers=args.workers)
        except ClusterUnavailable as e:
            print(f"campaign error: {e}", file=sys.stderr)
            return 3
        runner = CampaignRunner(
            store,
            todo,
            cluster=cluster,
            name=spec.name,
            total=len(rows),
            progress=not args.no_progress,
        )
        try:
            runner.run()
        except KeyboardInterrupt:
            print(f"interrupted: resume with --resume {store.root}", file=sys.stderr)
            return 130
        finally:
            cluster.stop()
    records = store.results()
    write_parquet(records, store.root / "results.parquet")
    report = write_report(
        store.root,
        records,
        name=spec.name,
        description=spec.description,
        axes=list(spec.axis_names),
        total=len(rows),
        figures=list(spec.figures),
    )
    errors = sum(r["error"] is not None for r in records)
    passed = sum(r["verdict"] == "pass" for r in records)
    print(
        f"{spec.name}: {len(records)} of {len(rows)} runs have a result, {passed} pass, "
        f"{len(records) - passed - errors} fail, {errors} did not complete; {report}"
    )
    return 0 if len(records) == len(rows) and errors == 0 else 1


__all__ = ["main", "parse_args"]
