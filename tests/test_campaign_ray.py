"""Campaigns on real Ray, with real runs (a 0.5 mm path, about a second each, 8 rows):

- one worker and two give the same ``results.parquet`` but for the wall-clock columns;
- ``report.md``'s tables are the runs' own ``summary.json`` figures;
- a campaign killed with SIGKILL halfway resumes with every row exactly once;
- a run whose worker is killed twice is recorded as failed, and the campaign goes on;
- a cluster of ``ray start`` processes (a head and two worker nodes) gives the local
  results, through Ray Client and through the head's address, and a worker node killed with
  SIGKILL mid-campaign costs only its run in flight, which runs again elsewhere.

Every test starts and stops its own Ray: the local ones bind 127.0.0.1 (the campaign's
default), the cluster lives in a network namespace of its own that has only loopback.
Processes are ended by their own ids (their session's), never with ``ray stop``.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

import pyarrow.parquet as pq
import pytest

from server.eval.campaign.campaign_report import fmt
from server.eval.campaign.engine import CLIENT_ATTEMPTS, CLIENT_REFUSED
from server.eval.campaign.results import figure_value, is_wall_clock
from tests.conftest import cannot_test_here
from tests.netns import unavailable
from tests.test_campaign_spec import SHORT_PATH

pytestmark = pytest.mark.ray

REPO = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent
ROWS = 8
FIGURES = ["traverse_s", "pos_err_mm.max", "dir_err_deg.max", "ticks"]
SPEC = f"""name = "ray-test"
seed = 3
repeats = 2

[base]
path = "short.json"

[[axes]]
speed = [1.0, 2.0]
rcm_policy = ["registered", "adaptive"]

[report]
figures = {json.dumps(FIGURES)}
"""
HEAD_PORT = 6379
CLIENT_PORT = 10001


@pytest.fixture(scope="module")
def env() -> Iterator[dict[str, str]]:
    """A token of our own (not ~/.ray's) and a short TMPDIR for Ray's sockets."""
    tmp = tempfile.mkdtemp(prefix="sher-rt-", dir="/tmp")
    yield {
        **os.environ,
        "TMPDIR": tmp,
        "RAY_AUTH_MODE": "token",
        "RAY_AUTH_TOKEN": uuid.uuid4().hex * 2,
        "RAY_USAGE_STATS_ENABLED": "0",
        "PYTHONUNBUFFERED": "1",
    }
    shutil.rmtree(tmp, ignore_errors=True)


@pytest.fixture(scope="module")
def spec(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("spec")
    (d / "short.json").write_text(json.dumps(SHORT_PATH))
    (d / "spec.toml").write_text(SPEC)
    return d / "spec.toml"


def campaign_argv(*args: str) -> list[str]:
    return [sys.executable, "-m", "server.eval", "campaign", *args, "--no-progress"]


def campaign(env: dict[str, str], *args: str) -> subprocess.CompletedProcess[str]:
    r = subprocess.run(
        campaign_argv(*args), cwd=REPO, env=env, capture_output=True, text=True, timeout=300
    )
    assert r.returncode == 0, r.stdout + r.stderr
    return r


def start_campaign(env: dict[str, str], log: IO[str], *args: str) -> subprocess.Popen[bytes]:
    """A campaign in a session of its own (its local cluster's processes are killed with
    it), its output to ``log``."""
    return subprocess.Popen(
        campaign_argv(*args),
        cwd=REPO,
        env=env,
        stdout=log,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )


def results(out: Path) -> list[dict[str, Any]]:
    return pq.read_table(out / "results.parquet").to_pylist()


def simulated(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [{k: v for k, v in r.items() if not is_wall_clock(k)} for r in rows]


def finished(out: Path) -> int:
    return len(list((out / "rows").glob("*.json"))) if (out / "rows").is_dir() else 0


def wait_for(out: Path, rows: int, proc: subprocess.Popen, timeout_s: float = 120.0) -> None:
    deadline = time.monotonic() + timeout_s
    while finished(out) < rows:
        assert proc.poll() is None, f"the campaign ended early ({proc.returncode})"
        assert time.monotonic() < deadline, f"fewer than {rows} rows after {timeout_s} s"
        time.sleep(0.05)


def kill_session(sid: int) -> int:
    """SIGKILL every process of session ``sid`` (one we started); how many there were."""
    ps = subprocess.run(["ps", "-eo", "pid=,sid="], capture_output=True, text=True).stdout
    pids = [int(p) for p, s in (line.split() for line in ps.splitlines()) if int(s) == sid]
    for pid in pids:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    return len(pids)


@pytest.fixture(scope="module")
def reference(spec: Path, env: dict[str, str], tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("reference") / "out"
    campaign(env, str(spec), "--out", str(out), "--workers", "2")
    return out


def test_one_worker_and_two_give_the_same_results(
    reference: Path, spec: Path, env: dict[str, str], tmp_path: Path
) -> None:
    campaign(env, str(spec), "--out", str(tmp_path / "one"), "--workers", "1")
    two, one = results(reference), results(tmp_path / "one")
    assert [r["run_id"] for r in two] == [f"r{i:04d}" for i in range(ROWS)]
    assert all(r["error"] is None and r["attempts"] == 1 for r in one + two)
    assert len({r["worker"] for r in one}) == 1 and len({r["worker"] for r in two}) == 2
    assert list(one[0]) == list(two[0])
    differ = {k for a, b in zip(one, two, strict=True) for k in a if a[k] != b[k]}
    assert "wall_s" in differ and "worker" in differ
    # Besides those: the path runs' IK and tick compute times, the real-time factor.
    assert {k for k in differ if not k.startswith("summary.")} == {"wall_s", "worker"}
    assert all(is_wall_clock(k) for k in differ), differ
    assert simulated(one) == simulated(two)


def _section(report: str, title: str) -> list[list[str]]:
    text = report.split(f"\n## {title}\n", 1)[1].split("\n## ", 1)[0]
    rows = [line.strip("| ").split(" | ") for line in text.splitlines() if line.startswith("|")]
    return rows[2:]


def test_the_report_tables_are_the_runs_summaries(reference: Path) -> None:
    report = (reference / "report.md").read_text()
    summaries = {
        p.parent.name: {"summary": json.loads(p.read_text())}
        for p in (reference / "runs").glob("*/summary.json")
    }
    runs = _section(report, "Runs")
    assert len(runs) == ROWS == len(summaries)
    for cells in runs:
        run = summaries[cells[0]]
        assert cells[-len(FIGURES) :] == [fmt(figure_value(run, f)) for f in FIGURES]
    rows = results(reference)
    for value, cells in zip((1.0, 2.0), _section(report, "speed"), strict=True):
        mine = [summaries[r["run_id"]] for r in rows if r["speed"] == value]
        assert cells[:2] == [fmt(value), "4"]
        means = [sum(figure_value(m, f) for m in mine) / len(mine) for f in FIGURES]
        assert cells[-len(FIGURES) :] == [fmt(float(m)) for m in means]
    assert (reference / "plots" / "speed.png").stat().st_size > 10_000


def test_a_killed_campaign_resumes_with_every_row_once(
    reference: Path, spec: Path, env: dict[str, str], tmp_path: Path
) -> None:
    out = tmp_path / "killed"
    with (tmp_path / "first.log").open("w") as log:
        proc = start_campaign(env, log, str(spec), "--out", str(out))
        try:
            wait_for(out, ROWS // 2, proc)
            proc.kill()
            proc.wait(timeout=10)
        finally:
            kill_session(proc.pid)  # Its local cluster's processes outlive it.
    before = {p.name: p.read_bytes() for p in (out / "rows").glob("*.json")}
    assert ROWS // 2 <= len(before) < ROWS
    assert not (out / "results.parquet").exists()
    campaign(env, "--resume", str(out))
    rows = results(out)
    assert [r["run_id"] for r in rows] == [f"r{i:04d}" for i in range(ROWS)]
    assert all(r["error"] is None for r in rows)
    assert {p.name: p.read_bytes() for p in (out / "rows").glob("*.json") if p.name in before} == (
        before
    )
    assert simulated(rows) == simulated(results(reference))


def running_tasks(sid: int) -> list[int]:
    """The processes of session ``sid`` that are running a campaign task now."""
    ps = subprocess.run(["ps", "-eo", "pid=,sid=,args="], capture_output=True, text=True).stdout
    out = []
    for line in ps.splitlines():
        pid, s, args = line.split(None, 2)
        if int(s) == sid and args.startswith("ray::run_row"):
            out.append(int(pid))
    return out


def test_a_run_whose_worker_dies_twice_fails_and_the_campaign_goes_on(
    spec: Path, env: dict[str, str], tmp_path: Path
) -> None:
    """The first row's worker is killed (SIGKILL) while it runs, and again on its retry."""
    one_axis = spec.parent / "three.toml"
    one_axis.write_text(
        'name = "crash"\n[base]\npath = "short.json"\n[[axes]]\nspeed = [1.0, 2.0, 5.0]\n'
    )
    out = tmp_path / "crash"
    with (tmp_path / "campaign.log").open("w") as log:
        proc = start_campaign(env, log, str(one_axis), "--out", str(out), "--workers", "1")
        try:
            killed: list[int] = []
            deadline = time.monotonic() + 120
            while len(killed) < 2:
                assert time.monotonic() < deadline and proc.poll() is None
                started = (out / "runs" / "r0000" / "run.log").is_file()
                for pid in running_tasks(proc.pid) if started else []:
                    if pid not in killed:
                        os.kill(pid, signal.SIGKILL)
                        killed.append(pid)
                time.sleep(0.02)
            assert proc.wait(timeout=120) == 1
        finally:
            kill_session(proc.pid)
    rows = results(out)
    assert [r["run_id"] for r in rows] == ["r0000", "r0001", "r0002"]
    first = rows[0]
    assert first["verdict"] == "error" and first["attempts"] == 2
    assert first["error"].startswith("its worker died 2 times: ")
    assert first["log"] == "runs/r0000/run.log" and (out / first["log"]).is_file()
    assert all(r["error"] is None and r["attempts"] == 1 for r in rows[1:])
    assert "## Runs that did not complete" in (out / "report.md").read_text()


class Cluster:
    """A head (no CPUs: it only schedules) and two worker nodes of 1 CPU, each its own
    ``ray start --block`` with its own temp dir, in a network namespace with only
    loopback (so every node's address is 127.0.0.1, and nothing else on this machine sees
    them). The health check finds a dead node in about 1.5 s instead of about 15 s."""

    def __init__(self, env: dict[str, str]):
        self.ns = f"sher-ray-{os.getpid()}"
        self.env = {
            **env,
            "RAY_health_check_initial_delay_ms": "0",
            "RAY_health_check_period_ms": "500",
            "RAY_health_check_timeout_ms": "500",
            "RAY_health_check_failure_threshold": "3",
        }
        self.dirs: list[str] = []
        self.nodes: list[subprocess.Popen] = []
        self.logs: list[Any] = []

    def popen(self, argv: list[str], log: Path) -> subprocess.Popen:
        out = log.open("w")
        self.logs.append(out)
        return subprocess.Popen(
            ["ip", "netns", "exec", self.ns, *argv],
            cwd=REPO,
            env=self.env,
            stdout=out,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )

    def _node(self, *args: str) -> subprocess.Popen:
        self.dirs.append(tempfile.mkdtemp(prefix="sher-rn-", dir="/tmp"))
        argv = [str(BIN / "ray"), "start", "--block", "--node-ip-address=127.0.0.1"]
        argv += ["--disable-usage-stats", f"--temp-dir={self.dirs[-1]}", *args]
        node = self.popen(argv, Path(self.dirs[-1]) / "node.log")
        self.nodes.append(node)
        return node

    def up(self) -> Cluster:
        subprocess.run(["ip", "netns", "add", self.ns], check=True, capture_output=True)
        subprocess.run(["ip", "-n", self.ns, "link", "set", "lo", "up"], check=True)
        self._node("--head", f"--port={HEAD_PORT}", "--num-cpus=0", "--include-dashboard=false")
        self._node("--address", f"127.0.0.1:{HEAD_PORT}", "--num-cpus=1")
        self._node("--address", f"127.0.0.1:{HEAD_PORT}", "--num-cpus=1")
        probe = (
            "import ray, time\n"
            f"ray.init(address='127.0.0.1:{HEAD_PORT}', logging_level='ERROR')\n"
            "while ray.cluster_resources().get('CPU', 0) < 2: time.sleep(0.2)\n"
        )
        deadline = time.monotonic() + 90
        while True:
            r = subprocess.run(
                ["ip", "netns", "exec", self.ns, sys.executable, "-c", probe],
                env=self.env,
                capture_output=True,
                text=True,
                timeout=90,
            )
            if r.returncode == 0:
                return self
            assert time.monotonic() < deadline, r.stderr[-2000:]
            time.sleep(1)

    def client_server_errors(self) -> str:
        """The head's Ray Client server logs (why a driver's server did not start)."""
        logs = sorted(Path(self.dirs[0]).glob("session_*/logs/ray_client_server*.err"))
        return "".join(f"\n--- {p.name}\n{p.read_text()[-2000:]}" for p in logs)

    def kill(self, node: subprocess.Popen) -> None:
        """kill -9 a node: its raylet, its agents and its workers (one session)."""
        assert kill_session(node.pid) >= 2
        node.wait(timeout=10)

    def down(self) -> None:
        for node in self.nodes:
            kill_session(node.pid)
        pids = subprocess.run(["ip", "netns", "pids", self.ns], capture_output=True, text=True)
        for pid in pids.stdout.split():  # Whatever else ran in our namespace.
            try:
                os.kill(int(pid), signal.SIGKILL)
            except ProcessLookupError:
                pass
        for node in self.nodes:
            node.wait(timeout=10)
        subprocess.run(["ip", "netns", "del", self.ns], capture_output=True)
        for log in self.logs:
            log.close()
        for d in self.dirs:
            shutil.rmtree(d, ignore_errors=True)


@pytest.fixture(scope="module")
def cluster(env: dict[str, str]) -> Iterator[Cluster]:
    why = unavailable()
    if why is not None:
        cannot_test_here("a multi-node Ray cluster (in a network namespace of its own)", why)
    c = Cluster(env)
    try:
        yield c.up()
    finally:
        c.down()


def test_a_cluster_gives_the_local_results(
    cluster: Cluster, reference: Path, spec: Path, tmp_path: Path
) -> None:
    out = tmp_path / "client"
    argv = campaign_argv(
        str(spec), "--out", str(out), "--address", f"ray://127.0.0.1:{CLIENT_PORT}"
    )
    proc = cluster.popen(argv, tmp_path / "client.log")
    code, log = proc.wait(timeout=300), (tmp_path / "client.log").read_text()
    if code == 3 and log.count(CLIENT_REFUSED) >= CLIENT_ATTEMPTS:
        # Ray's own: the head could not start its per-driver server, each of the driver's
        # tries (CI saw it once in a dozen runs; upstream's client tests are flaky for it).
        # The same cluster's results are checked through the head's address below.
        why = cluster.client_server_errors()
        pytest.xfail(f"Ray Client refused {CLIENT_ATTEMPTS} times: {why}")
    assert code == 0, log[-3000:] + cluster.client_server_errors()
    rows = results(out)
    assert len({r["worker"].split("/")[0] for r in rows}) == 2  # Both worker nodes ran rows.
    assert simulated(rows) == simulated(results(reference))


def test_a_worker_node_killed_mid_campaign_costs_only_its_run(
    cluster: Cluster, reference: Path, spec: Path, tmp_path: Path
) -> None:
    out = tmp_path / "node-killed"
    argv = campaign_argv(str(spec), "--out", str(out), "--address", f"127.0.0.1:{HEAD_PORT}")
    proc = cluster.popen(argv, tmp_path / "campaign.log")
    wait_for(out, 2, proc)
    time.sleep(0.5)  # Both nodes are in a run (each takes about a second).
    done_before = finished(out)
    cluster.kill(cluster.nodes[1])
    assert proc.wait(timeout=300) == 0, (tmp_path / "campaign.log").read_text()[-3000:]
    rows = results(out)
    assert done_before < ROWS == len(rows)
    assert all(r["error"] is None for r in rows)
    retried = [r for r in rows if r["attempts"] == 2]
    assert len(retried) == 1, [(r["run_id"], r["attempts"], r["worker"]) for r in rows]
    assert "its worker died, retrying" in (tmp_path / "campaign.log").read_text()
    assert simulated(rows) == simulated(results(reference))
