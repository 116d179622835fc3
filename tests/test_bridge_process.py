"""The real bridge process against a real Zenoh peer listening on loopback."""

from __future__ import annotations

import ctypes.util
import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh

from server.protocol import Keys, encode_force, encode_pose
from server.pytest_plugin import free_port
from server.teleop.teleop_config import WorkspaceConfig
from server.teleop.validation import parse_pose_payload
from tests.conftest import cannot_test_here

pytestmark = pytest.mark.process

REPO = Path(__file__).resolve().parents[1]
KEYS = Keys()


class Peer:
    """The test's side: a listening peer that records poses and bridge liveliness."""

    def __init__(self, endpoint: str | None = None) -> None:
        self.endpoint = endpoint or f"tcp/127.0.0.1:{free_port()}"
        c = zenoh.Config()
        c.insert_json5("mode", '"peer"')
        c.insert_json5("listen/endpoints", json.dumps([self.endpoint]))
        c.insert_json5("scouting/multicast/enabled", "false")
        c.insert_json5("transport/link/tx/lease", "1000")
        self.session = zenoh.open(c)
        self.lock = threading.Lock()
        self.poses: list[tuple[float, bytes]] = []
        self.liveliness: list[tuple[float, zenoh.SampleKind]] = []
        self._subs = [
            self.session.declare_subscriber(KEYS.pose, self._on_pose),
            self.session.liveliness().declare_subscriber(
                KEYS.bridge_alive_all, self._on_liveliness, history=True
            ),
        ]
        self.force = self.session.declare_publisher(KEYS.force)

    def _on_pose(self, sample: zenoh.Sample) -> None:
        with self.lock:
            self.poses.append((time.perf_counter(), sample.payload.to_bytes()))

    def _on_liveliness(self, sample: zenoh.Sample) -> None:
        with self.lock:
            self.liveliness.append((time.perf_counter(), sample.kind))

    def wait_liveliness(self, kind: zenoh.SampleKind, timeout_s: float) -> float:
        """Time at which a liveliness event of ``kind`` was seen."""
        deadline = time.perf_counter() + timeout_s
        while time.perf_counter() < deadline:
            with self.lock:
                for t, k in self.liveliness:
                    if k == kind:
                        return t
            time.sleep(0.002)
        raise AssertionError(f"no liveliness {kind} within {timeout_s} s: {self.liveliness}")

    def close(self) -> None:
        self.session.close()


class BridgeProcess:
    """``python -m haptics_bridge ...`` with its stdout lines collected."""

    def __init__(self, *args: str) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "haptics_bridge", *args],
            cwd=REPO,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        self.lines: list[str] = []
        self.err_lines: list[str] = []
        self._readers = [
            threading.Thread(target=self._read, args=(self.proc.stdout, self.lines), daemon=True),
            threading.Thread(
                target=self._read, args=(self.proc.stderr, self.err_lines), daemon=True
            ),
        ]
        for r in self._readers:
            r.start()

    @staticmethod
    def _read(stream: Any, sink: list[str]) -> None:
        for line in stream:
            sink.append(line.strip())

    def reports(self, kind: str) -> list[dict[str, Any]]:
        return [
            json.loads(x[len(kind) + 1 :]) for x in list(self.lines) if x.startswith(kind + " ")
        ]

    def wait_report(self, predicate: Any, timeout_s: float) -> dict[str, Any]:
        deadline = time.perf_counter() + timeout_s
        while time.perf_counter() < deadline:
            for r in self.reports("status"):
                if predicate(r):
                    return r
            time.sleep(0.02)
        raise AssertionError(f"no matching status line; last lines: {self.lines[-3:]}")

    def finish(self, timeout_s: float = 10.0) -> tuple[int, str]:
        rc = self.proc.wait(timeout=timeout_s)
        for r in self._readers:
            r.join(timeout=2.0)
        return rc, "\n".join(self.err_lines)

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.finish()


@pytest.fixture
def peer() -> Iterator[Peer]:
    p = Peer()
    yield p
    p.close()


@pytest.fixture
def bridges() -> Iterator[list[BridgeProcess]]:
    started: list[BridgeProcess] = []
    yield started
    for b in started:
        b.kill()


def test_sim_bridge_streams_at_1kHz_renders_force_and_dies_visibly(
    peer: Peer, bridges: list[BridgeProcess]
) -> None:
    bridge = BridgeProcess(
        "--device", "sim", "--motion", "circle", "--connect", peer.endpoint, "--stats-period", "0.2"
    )
    bridges.append(bridge)
    peer.wait_liveliness(zenoh.SampleKind.PUT, timeout_s=20.0)

    time.sleep(0.3)
    with peer.lock:
        n0, t0 = len(peer.poses), time.perf_counter()
    time.sleep(1.0)
    with peer.lock:
        n1, t1 = len(peer.poses), time.perf_counter()
    rate_hz = (n1 - n0) / (t1 - t0)

    # Force feedback: 0.5 N at 200 Hz for 0.5 s, plus one malformed payload.
    peer.force.put(b"{not json")
    for seq in range(100):
        peer.force.put(encode_force(seq=seq, f_N=[0.3, 0.4, 0.0], engaged=True))
        time.sleep(0.005)
    status = bridge.wait_report(
        lambda r: r["force_received"] >= 50 and r["force_rejected"] >= 1, timeout_s=5.0
    )
    assert status["force_last_N"] == pytest.approx(0.5)
    assert status["force_rendered_max_N"] == pytest.approx(0.5)

    with peer.lock:
        payloads = [p for _, p in peer.poses]
    last_seq, last_p = None, None
    for payload in payloads:
        s = parse_pose_payload(
            payload,
            last_seq=last_seq,
            last_p_m=last_p,
            workspace=WorkspaceConfig(),
            max_jump_m=0.01,
        )
        last_seq, last_p = s.seq, s.p_m

    t_kill = time.perf_counter()
    os.kill(bridge.proc.pid, signal.SIGKILL)
    t_delete = peer.wait_liveliness(zenoh.SampleKind.DELETE, timeout_s=5.0)
    print(
        f"\npose rate {rate_hz:.0f} Hz over 1 s, {len(payloads)} payloads valid, "
        f"bridge status rate {status['rate_hz']} Hz, "
        f"kill -9 -> liveliness DELETE {1e3 * (t_delete - t_kill):.1f} ms"
    )
    assert rate_hz >= 500
    assert len(payloads) > 1000
    assert t_delete - t_kill < 2.0


def test_sigstop_noticed_through_short_lease(peer: Peer, bridges: list[BridgeProcess]) -> None:
    bridge = BridgeProcess("--device", "sim", "--connect", peer.endpoint)
    bridges.append(bridge)
    peer.wait_liveliness(zenoh.SampleKind.PUT, timeout_s=20.0)
    time.sleep(0.2)
    t_stop = time.perf_counter()
    os.kill(bridge.proc.pid, signal.SIGSTOP)
    try:
        t_delete = peer.wait_liveliness(zenoh.SampleKind.DELETE, timeout_s=5.0)
    finally:
        os.kill(bridge.proc.pid, signal.SIGKILL)
    print(f"\nSIGSTOP -> liveliness DELETE {1e3 * (t_delete - t_stop):.0f} ms (lease 1000 ms)")
    assert t_delete - t_stop < 3.0


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_clean_shutdown_on_signal(
    peer: Peer, bridges: list[BridgeProcess], signum: signal.Signals
) -> None:
    bridge = BridgeProcess("--device", "sim", "--connect", peer.endpoint)
    bridges.append(bridge)
    peer.wait_liveliness(zenoh.SampleKind.PUT, timeout_s=20.0)
    time.sleep(0.3)
    bridge.proc.send_signal(signum)
    rc, err = bridge.finish()
    assert rc == 0, err
    peer.wait_liveliness(zenoh.SampleKind.DELETE, timeout_s=2.0)
    (final,) = bridge.reports("stats")
    assert final["poses_sent"] > 100 and final["force_rendered_N"] == 0.0


def test_replay_plays_recording_with_original_timing(
    peer: Peer, bridges: list[BridgeProcess], tmp_path: Path
) -> None:
    n, period_ns = 400, 1_000_000
    rec = tmp_path / "rec.jsonl"
    rec.write_bytes(
        b"\n".join(
            encode_pose(
                seq=i,
                t_ns=5 * 10**9 + i * period_ns,
                p_m=[-0.02 + 1e-4 * i, 0.0, 0.0],
                q_wxyz=[1, 0, 0, 0],
                clutch=False,
                grip=False,
            )
            for i in range(n)
        )
    )
    # The bridge waits for a server token before starting its clock: play the server.
    token = peer.session.liveliness().declare_token(KEYS.server_alive)
    bridge = BridgeProcess(
        "--device", "replay", "--file", str(rec), "--connect", peer.endpoint, "--wait-server", "10"
    )
    bridges.append(bridge)
    rc, err = bridge.finish(timeout_s=20.0)
    token.undeclare()
    assert rc == 0, err
    time.sleep(0.05)
    with peer.lock:
        received = list(peer.poses)
    xs = [json.loads(p)["p_m"][0] for _, p in received]
    span_s = received[-1][0] - received[0][0]
    (final,) = bridge.reports("stats")
    print(
        f"\nreplay: {len(received)} of {n} records in {span_s * 1e3:.0f} ms; bridge sent "
        f"{final['poses_sent']}, skipped {final['skipped_ticks']} ticks"
    )
    # DROP congestion control may shed a burst when this loaded machine stalls: by design.
    assert len(received) >= 0.8 * final["poses_sent"]
    assert final["poses_sent"] + final["skipped_ticks"] >= n - 2
    assert xs == sorted(xs) and xs[-1] == pytest.approx(-0.02 + 1e-4 * (n - 1))
    assert 0.3 < span_s < 1.0  # recorded span 0.4 s


@pytest.mark.skipif(ctypes.util.find_library("HD") is not None, reason="libHD is installed here")
def test_openhaptics_without_library_exits_non_zero_naming_it(bridges: list[BridgeProcess]) -> None:
    bridge = BridgeProcess("--device", "openhaptics", "--connect", f"tcp/127.0.0.1:{free_port()}")
    bridges.append(bridge)
    rc, err = bridge.finish()
    assert rc != 0
    assert "libHD.so not found" in err and "OpenHaptics SDK" in err


def test_replay_without_file_is_a_usage_error(bridges: list[BridgeProcess]) -> None:
    bridge = BridgeProcess("--device", "replay")
    bridges.append(bridge)
    rc, err = bridge.finish()
    assert rc == 2 and "--file" in err


@pytest.mark.parametrize(
    ("content", "fragment"),
    [
        (b"[" * 1000 + b"\n", "line 1: invalid pose payload"),  # Past json's depth: no traceback.
        (b"#" + b"x" * 100_000 + b"\n", "line 1 is longer than 65536 bytes"),
    ],
)
def test_a_hostile_recording_is_refused_with_its_line(
    content: bytes, fragment: str, tmp_path: Path, bridges: list[BridgeProcess]
) -> None:
    rec = tmp_path / "hostile.jsonl"
    rec.write_bytes(content)
    bridge = BridgeProcess("--device", "replay", "--file", str(rec))
    bridges.append(bridge)
    rc, err = bridge.finish()
    assert rc == 3 and fragment in err and "Traceback" not in err, err


def test_a_recording_that_is_not_a_regular_file_is_refused(
    tmp_path: Path, bridges: list[BridgeProcess]
) -> None:
    fifo = tmp_path / "x.jsonl"
    os.mkfifo(fifo)  # Opened for reading, it would block the bridge until a writer came.
    bridge = BridgeProcess("--device", "replay", "--file", str(fifo))
    bridges.append(bridge)
    rc, err = bridge.finish()
    assert rc == 3 and "is not a regular file" in err, err


@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        (("--duration", "nan"), "duration must be a number of seconds > 0"),
        (("--stats-period", "0"), "stats_period must be a number of seconds > 0"),
        (("--rt-priority", "200"), "rt_priority must be 0 (none) to 99"),
        (("--wait-server", "inf"), "wait_server must be seconds >= 0, got inf"),
        (("--rate-hz", "nan"), "rate_hz must be > 0"),
        (("--rate-hz", "inf"), "rate_hz must be > 0 (Hz, finite), got inf"),
        (("--cpu-latency-us", "-5"), "cpu_latency_us must be >= 0 (or -1: leave it), got -5"),
    ],
)
def test_out_of_range_arguments_are_usage_errors(
    args: tuple[str, ...], fragment: str, bridges: list[BridgeProcess]
) -> None:
    bridge = BridgeProcess("--device", "sim", *args)
    bridges.append(bridge)
    rc, err = bridge.finish()
    assert rc == 2 and fragment in err, err


def test_hostile_force_payloads_are_counted_and_the_bridge_lives(
    peer: Peer, bridges: list[BridgeProcess]
) -> None:
    """A 400-digit integer in a force payload killed the bridge (OverflowError, exit 1)."""
    bridge = BridgeProcess("--device", "sim", "--connect", peer.endpoint, "--stats-period", "0.2")
    bridges.append(bridge)
    peer.wait_liveliness(zenoh.SampleKind.PUT, timeout_s=20.0)
    time.sleep(0.3)
    big = "9" * 400
    hostile = [
        f'{{"v":1,"seq":{big},"f_N":[0,0,0],"engaged":true}}'.encode(),
        f'{{"v":1,"seq":1,"f_N":[{big},0,0],"engaged":true}}'.encode(),
        f'{{"v":{big},"seq":1,"f_N":[0,0,0],"engaged":true}}'.encode(),
        b"[" * 100_000,
        b"\xff\xfe" * 100,
        b'{"v":1,"seq":1,"f_N":[1e999,0,0],"engaged":true}',
    ]
    for payload in hostile:
        peer.force.put(payload)
        time.sleep(0.01)
    status = bridge.wait_report(lambda r: r["force_rejected"] >= len(hostile), timeout_s=5.0)
    time.sleep(0.3)
    assert bridge.proc.poll() is None, bridge.finish()[1]
    assert status["force_received"] == 0
    # Still streaming, and a good force still renders.
    for seq in range(30):
        peer.force.put(encode_force(seq=seq, f_N=[0.0, 0.2, 0.0], engaged=True))
        time.sleep(0.005)
    later = bridge.wait_report(lambda r: r["force_received"] >= 20, timeout_s=5.0)
    assert later["poses_sent"] > status["poses_sent"]


def test_a_force_flood_while_the_device_loop_is_stopped_is_all_counted(
    peer: Peer, bridges: list[BridgeProcess]
) -> None:
    """Every force payload that reaches the bridge is accounted for: received, refused, or
    dropped unread when more than the queue holds arrived between two device ticks. The old
    bridge's ring of 64 dropped the excess silently (``bench/fuzz.py``: 112 uncounted)."""
    bridge = BridgeProcess("--device", "sim", "--connect", peer.endpoint, "--stats-period", "0.1")
    bridges.append(bridge)
    peer.wait_liveliness(zenoh.SampleKind.PUT, timeout_s=20.0)
    time.sleep(0.3)
    before = bridge.reports("status")[-1]
    flood = [b'{"v":1,"seq":1,"f_N":[NaN,0,0],"engaged":true}', b"\xff" * 40, b"[" * 40]
    blocking = peer.session.declare_publisher(
        KEYS.force, congestion_control=zenoh.CongestionControl.BLOCK
    )
    os.kill(bridge.proc.pid, signal.SIGSTOP)  # Zenoh's threads too: payloads wait in TCP.
    try:
        for k in range(600):
            blocking.put(flood[k % len(flood)])
    finally:
        os.kill(bridge.proc.pid, signal.SIGCONT)

    def counted(r: dict[str, Any]) -> int:
        n = r["force_received"] + r["force_rejected"] + r.get("force_dropped", 0)
        return n - before["force_received"] - before["force_rejected"]

    status = bridge.wait_report(lambda r: counted(r) >= 600, timeout_s=10.0)
    assert counted(status) == 600
    assert bridge.proc.poll() is None


def test_poses_echo_the_newest_force_seq(peer: Peer, bridges: list[BridgeProcess]) -> None:
    bridge = BridgeProcess("--device", "sim", "--connect", peer.endpoint)
    bridges.append(bridge)
    peer.wait_liveliness(zenoh.SampleKind.PUT, timeout_s=20.0)
    time.sleep(0.2)
    with peer.lock:
        first = json.loads(peer.poses[-1][1])
    assert first["v"] == 3 and first["force_seq"] is None
    for seq in range(50):
        peer.force.put(encode_force(seq=seq, f_N=[0.0, 0.0, 0.0], engaged=True))
        time.sleep(0.002)
    time.sleep(0.1)
    with peer.lock:
        last = json.loads(peer.poses[-1][1])
    assert last["force_seq"] == 49


def test_bridge_reconnects_within_1_5_s_of_the_server_coming_back(
    bridges: list[BridgeProcess],
) -> None:
    """Zenoh's default connect retry backs off to 4 s; the bridge retries every 100 ms."""
    first = Peer()
    bridge = BridgeProcess("--device", "sim", "--connect", first.endpoint)
    bridges.append(bridge)
    first.wait_liveliness(zenoh.SampleKind.PUT, timeout_s=20.0)
    endpoint = first.endpoint
    first.close()
    time.sleep(4.0)  # Zenoh's default back-off (1, 2, 4 s) would next try at about 7 s.
    t_up = time.perf_counter()
    second = Peer(endpoint)
    try:
        t_seen = second.wait_liveliness(zenoh.SampleKind.PUT, timeout_s=10.0)
        with second.lock:
            poses = len(second.poses)
    finally:
        second.close()
    print(f"\nserver back -> bridge token seen {1e3 * (t_seen - t_up):.0f} ms")
    assert t_seen - t_up <= 1.5
    assert poses > 0 or time.perf_counter() - t_seen < 0.05


def test_real_time_covers_the_bridges_zenoh_threads(
    peer: Peer, bridges: list[BridgeProcess]
) -> None:
    """``--rt-priority``: the device loop and Zenoh's threads (which send the poses and
    receive the forces) run under SCHED_FIFO. The old bridge asked for it after opening its
    session, so only the device loop had it: under load its poses were sent late or shed."""
    bridge = BridgeProcess(
        "--device", "sim", "--connect", peer.endpoint, "--rt-priority", "3", "--stats-period", "0.1"
    )
    bridges.append(bridge)
    peer.wait_liveliness(zenoh.SampleKind.PUT, timeout_s=20.0)
    status = bridge.wait_report(lambda r: r["poses_sent"] > 10, timeout_s=10.0)
    if not status["rt_sched"]:
        cannot_test_here("the bridge's SCHED_FIFO", status["rt_detail"])
    task = Path(f"/proc/{bridge.proc.pid}/task")
    # Zenoh's runtime threads are named (app-0, net-0, rx-0, ...); the unnamed ones besides
    # the main thread are numpy's BLAS workers, made at import and idle here.
    names = {int(t.name): (t / "comm").read_text().strip() for t in task.iterdir()}
    zenoh_threads = [tid for tid, name in names.items() if name != "python"]
    assert zenoh_threads, names
    for tid in [bridge.proc.pid, *zenoh_threads]:
        assert os.sched_getscheduler(tid) == os.SCHED_FIFO, (tid, names[tid])


def test_forged_and_hostile_state_payloads_are_counted_and_click_only_for_its_session(
    peer: Peer, bridges: list[BridgeProcess]
) -> None:
    """The automatic clutch reads ``sher/state``: 3,000 garbage or oversized payloads are
    counted and cost the device loop nothing visible; a state waiting for another session
    clicks nothing; one waiting for this bridge's session clicks, in its own pose stream."""
    # No scripted click ("--buttons ''", which also turns the automatic clutch off by
    # default), the automatic clutch on.
    bridge = BridgeProcess(
        *("--device", "sim", "--connect", peer.endpoint, "--stats-period", "0.2"),
        *("--buttons", "", "--auto-clutch"),
    )
    bridges.append(bridge)
    peer.wait_liveliness(zenoh.SampleKind.PUT, timeout_s=20.0)
    first = bridge.wait_report(lambda r: r["poses_sent"] > 200, timeout_s=10.0)
    session = first["session"]
    state = peer.session.declare_publisher(
        KEYS.state, congestion_control=zenoh.CongestionControl.BLOCK
    )
    hostile = [b"", b"{", b"\xff\xfe", b'{"input": 7}', b"[" * 5000, b" " * 70_000]
    for i in range(3000):
        state.put(hostile[i % len(hostile)])
    counted = bridge.wait_report(lambda r: r["state_refused"] >= 3000, timeout_s=10.0)
    assert counted["auto_clicks"] == 0
    other = json.dumps({"input": {"session": "0badc0de0badc0de", "clutch_wanted": True}})
    for _ in range(20):
        state.put(other.encode())
        time.sleep(0.01)
    time.sleep(0.3)
    assert bridge.reports("status")[-1]["auto_clicks"] == 0
    mine = json.dumps({"input": {"session": session, "clutch_wanted": True}})
    state.put(mine.encode())
    clicked = bridge.wait_report(lambda r: r["auto_clicks"] == 1, timeout_s=5.0)
    with peer.lock:
        presses = [json.loads(p)["buttons"]["clutch"] for _, p in peer.poses[-2000:]]
    assert any(presses), "the click is in the bridge's own pose stream"
    assert clicked["rate_hz"] > 500 and clicked["skipped_ticks"] == 0
