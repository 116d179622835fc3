"""One campaign row in a Ray worker: ``python -m server.eval``'s own ``main``, in-process.

The worker runs the row's argv through ``server.eval.__main__.main`` (the code path of a
run by hand), with its output in the run's directory and its stdout and stderr in
``run.log`` there. Where the campaign's directory is shared storage (the worker finds the
campaign's token in it) the run writes there directly; elsewhere it writes to a temporary
directory and its files travel back with the outcome, for the driver to write.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import shutil
import tempfile
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any

TOKEN_FILE = ".campaign"
LOG_FILE = "run.log"
LOG_TAIL_CHARS = 4000
"""How much of a failed run's log its result row keeps."""


@dataclass(frozen=True)
class RunRequest:
    """What a worker needs for one row: ``out_dir`` is the campaign's directory as the
    driver sees it, ``token`` the contents of its token file."""

    run_id: str
    argv: tuple[str, ...]
    out_dir: str
    token: str


@dataclass(frozen=True)
class RunOutcome:
    """A finished run: ``exit_code`` as ``python -m server.eval`` gives it (None when it
    raised), ``error`` (None when it completed), its summary, and ``files`` (path in the
    run's directory → bytes) when the campaign's directory is not shared storage."""

    run_id: str
    exit_code: int | None
    error: str | None
    summary: dict[str, Any] | None
    wall_s: float
    worker: str
    log_tail: str | None
    files: dict[str, bytes] | None


class _Tee(io.TextIOBase):
    """Writes go to the log and are kept (what the run said on stderr)."""

    def __init__(self, log: io.TextIOBase):
        self.log = log
        self.kept = io.StringIO()

    def write(self, s: str) -> int:
        self.log.write(s)
        self.kept.write(s)
        return len(s)

    def flush(self) -> None:
        self.log.flush()


def worker_name() -> str:
    """This worker: its Ray node (the id's first 8 hex digits) and its process id."""
    import ray

    if not ray.is_initialized():  # Called outside a Ray worker (a test of the task itself).
        return f"local/{os.getpid()}"
    return f"{ray.get_runtime_context().get_node_id()[:8]}/{os.getpid()}"


def shared(out_dir: str, token: str) -> bool:
    """Whether this worker sees the campaign's directory (its token file holds ``token``)."""
    try:
        return (Path(out_dir) / TOKEN_FILE).read_text() == token
    except OSError:
        return False


def run_row(request: RunRequest) -> RunOutcome:
    """Run one row and say how it ended; never raises for the run's own failures."""
    from server.eval.__main__ import main as eval_main

    on_shared = shared(request.out_dir, request.token)
    scratch = None if on_shared else Path(tempfile.mkdtemp(prefix="sher-run-"))
    run_dir = (Path(request.out_dir) / "runs" if scratch is None else scratch) / request.run_id
    shutil.rmtree(run_dir, ignore_errors=True)
    run_dir.mkdir(parents=True)
    error: str | None = None
    code: int | None = None
    t0 = time.perf_counter()
    with (run_dir / LOG_FILE).open("w", buffering=1) as log:
        tee = _Tee(log)
        with contextlib.redirect_stdout(log), contextlib.redirect_stderr(tee):
            try:
                code = eval_main([*request.argv, "--out", str(run_dir)])
            except SystemExit as e:  # argparse's refusal
                code = e.code if isinstance(e.code, int) else 2
            except Exception as e:
                traceback.print_exc()
                error = f"{type(e).__name__}: {e}"
    wall = time.perf_counter() - t0
    summary = _summary(run_dir)
    if error is None and code == 2:
        said = tee.kept.getvalue().strip().splitlines()
        error = said[-1].removeprefix("error: ") if said else "exit 2 (bad input)"
    elif error is None and summary is None:
        error = f"exit {code} without a summary.json"
    log_text = (run_dir / LOG_FILE).read_text(errors="replace")
    files = None
    if scratch is not None:
        files = {str(p.relative_to(run_dir)): p.read_bytes() for p in _files(run_dir)}
        shutil.rmtree(scratch, ignore_errors=True)
    return RunOutcome(
        run_id=request.run_id,
        exit_code=code,
        error=error,
        summary=summary,
        wall_s=wall,
        worker=worker_name(),
        log_tail=log_text[-LOG_TAIL_CHARS:] if error is not None else None,
        files=files,
    )


def _summary(run_dir: Path) -> dict[str, Any] | None:
    try:
        return json.loads((run_dir / "summary.json").read_text())
    except (OSError, ValueError):
        return None


def _files(run_dir: Path) -> list[Path]:
    return sorted(p for p in run_dir.rglob("*") if p.is_file())


__all__ = ["LOG_FILE", "TOKEN_FILE", "RunOutcome", "RunRequest", "run_row", "shared"]
