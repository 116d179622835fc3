"""The campaign's driver on Ray: every row a task of 1 CPU, results written as they finish.

Without an address the driver starts a Ray cluster of its own on this machine (one worker
per core, or ``--workers``), on loopback only, in a temporary directory of its own, and
stops it at the end. With ``--address`` (``auto``, ``HOST:PORT`` of a head node, or
``ray://HOST:10001`` for Ray Client) the same tasks go to that cluster, at most
``--workers`` (default: its CPUs) at a time.

A row's task either returns its outcome (the run may have failed: its error says why)
or its worker dies under it (the process crashed or was killed, its node was lost). Such
a row is submitted once more, to whichever worker Ray gives it, and recorded as failed if
that one dies too. The campaign goes on either way.
"""

from __future__ import annotations

import logging
import os
import shutil
import sys
import tempfile
import time
from collections import deque
from dataclasses import dataclass
from typing import Any

from server.eval.campaign.grid import Row
from server.eval.campaign.results import record
from server.eval.campaign.store import CampaignDir
from server.eval.campaign.task import LOG_FILE, RunOutcome, RunRequest, run_row

MAX_ATTEMPTS = 2
"""A row whose worker dies is started once more."""
CLIENT_ATTEMPTS = 3
"""Ray Client connections tried: the head starts a server process per driver, and that
start fails now and then (upstream's own client tests are flaky for it); each failure is
printed with the head's reason."""
CLIENT_RETRY_S = 2.0
CLIENT_REFUSED = "Initialization failure from server"
"""How Ray Client says the head took the connection but could not serve it (a head that
is not there, or a wrong token, fails at once, without this)."""
LOCAL_OBJECT_STORE_BYTES = 256 * 1024**2
"""The local cluster's object store: outcomes are small (samples stay on the disk)."""
LOOPBACK_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"
"""Ray's switch for single-node platforms: set to 0 before Ray is imported, the local
cluster takes 127.0.0.1 as its address and its servers listen on loopback only (otherwise
they listen on every interface, at the address of the default route)."""


class ClusterUnavailable(RuntimeError):
    """No Ray cluster to run on: the local one did not start, or the address gave none."""


@dataclass
class Tally:
    """What a campaign did in this call."""

    done: int = 0
    failed: int = 0
    retried: int = 0


@dataclass
class RayCluster:
    """The cluster the campaign's tasks go to, and how many may run at once."""

    slots: int
    temp_dir: str | None
    """The local cluster's own directory (None for a cluster given by address)."""

    @classmethod
    def start(cls, *, address: str | None, workers: int | None) -> RayCluster:
        if address is None:
            os.environ[LOOPBACK_ENV] = "0"
        import ray

        quiet: dict[str, Any] = {"logging_level": logging.ERROR, "log_to_driver": False}
        if address is None:
            cpus = workers or os.cpu_count() or 1
            temp_dir = tempfile.mkdtemp(prefix="sher-ray-")
            try:
                ray.init(
                    address="local",
                    num_cpus=cpus,
                    include_dashboard=False,
                    object_store_memory=LOCAL_OBJECT_STORE_BYTES,
                    _temp_dir=temp_dir,
                    **quiet,
                )
            except Exception as e:  # Ray raises many kinds here; each is this one failure.
                shutil.rmtree(temp_dir, ignore_errors=True)
                raise ClusterUnavailable(f"the local Ray cluster did not start: {e}") from e
            return cls(slots=cpus, temp_dir=temp_dir)
        attempts = CLIENT_ATTEMPTS if address.startswith("ray://") else 1
        for attempt in range(1, attempts + 1):
            try:
                ray.init(address=address, **quiet)
                break
            except Exception as e:
                ray.shutdown()
                if attempt == attempts or CLIENT_REFUSED not in str(e):
                    raise ClusterUnavailable(f"no Ray cluster at {address}: {e}") from e
                print(
                    f"campaign: Ray Client at {address} refused this driver "
                    f"(attempt {attempt} of {attempts}), trying again: {e}",
                    file=sys.stderr,
                )
                time.sleep(CLIENT_RETRY_S)
        cpus = int(ray.cluster_resources().get("CPU", 0))
        if cpus < 1:
            ray.shutdown()
            raise ClusterUnavailable(f"the Ray cluster at {address} has no CPU to run on")
        return cls(slots=min(workers, cpus) if workers else cpus, temp_dir=None)

    def stop(self) -> None:
        import ray

        ray.shutdown()
        if self.temp_dir is not None:
            shutil.rmtree(self.temp_dir, ignore_errors=True)


class CampaignRunner:
    """Runs ``rows`` on ``cluster``; each finished row goes to ``store`` at once."""

    def __init__(
        self,
        store: CampaignDir,
        rows: list[Row],
        *,
        cluster: RayCluster,
        name: str,
        total: int,
        progress: bool = True,
    ):
        self.store = store
        self.rows = rows
        self.cluster = cluster
        self.name = name
        self.total = total
        self.progress = progress

    def run(self) -> Tally:
        import ray
        from ray.exceptions import RayError, RayTaskError
        from tqdm import tqdm

        task = ray.remote(num_cpus=1, max_retries=0)(run_row)
        token = self.store.new_token()
        out_dir = str(self.store.root)
        pending = deque(self.rows)
        attempts = dict.fromkeys((r.run_id for r in self.rows), 0)
        in_flight: dict[Any, Row] = {}
        tally = Tally()
        bar = tqdm(
            total=self.total,
            initial=self.total - len(self.rows),
            unit="run",
            desc=self.name,
            file=sys.stderr,
            disable=not self.progress,
            dynamic_ncols=True,
        )
        bar.set_postfix_str("failed 0")
        try:
            while pending or in_flight:
                while pending and len(in_flight) < self.cluster.slots:
                    row = pending.popleft()
                    attempts[row.run_id] += 1
                    request = RunRequest(row.run_id, row.argv, out_dir, token)
                    in_flight[task.remote(request)] = row
                ready, _ = ray.wait(list(in_flight), num_returns=1)
                for ref in ready:
                    row = in_flight.pop(ref)
                    outcome: RunOutcome | None = None
                    crash: str | None = None
                    try:
                        outcome = ray.get(ref)
                    except RayTaskError as e:  # The task itself raised: no retry.
                        crash = f"the task raised: {_first_line(e)}"
                    except RayError as e:  # Its worker died: once more.
                        if attempts[row.run_id] < MAX_ATTEMPTS:
                            tally.retried += 1
                            pending.appendleft(row)
                            bar.write(f"{row.run_id}: its worker died, retrying ({_first_line(e)})")
                            continue
                        crash = f"its worker died {MAX_ATTEMPTS} times: {_first_line(e)}"
                    self._finish(row, outcome, crash, attempts[row.run_id], tally)
                    bar.update(1)
                    bar.set_postfix_str(f"failed {tally.failed}")
        finally:
            bar.close()
        return tally

    def _finish(
        self, row: Row, outcome: RunOutcome | None, crash: str | None, attempts: int, tally: Tally
    ) -> None:
        if outcome is not None and outcome.files is not None:
            self.store.write_files(row.run_id, outcome.files)
        rec = record(
            row,
            outcome,
            attempts=attempts,
            crash=crash,
            log=self.store.log_of(row.run_id, LOG_FILE),
        )
        self.store.write_result(rec)
        tally.done += 1
        tally.failed += rec["error"] is not None


def _first_line(e: BaseException) -> str:
    text = str(e).strip()
    return text.splitlines()[0] if text else type(e).__name__


__all__ = ["MAX_ATTEMPTS", "CampaignRunner", "ClusterUnavailable", "RayCluster", "Tally"]
