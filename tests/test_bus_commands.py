"""The bus's command path under a flood of large payloads (issue 12): the tick parses only
small payloads, refuses other large ones by their size, and hands large trajectories and
path files to the parse helper process, so no JSON parse of outside data runs in the tick's
thread or holds its GIL. Every query is answered.

The loop is stepped by the test's thread (no driver), so the thread CPU time of a step is
the tick's own work: that is what is bounded, never a wall-clock time.
"""

from __future__ import annotations

import json
import os
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh

from server.app.bus import (
    MAX_TICK_COMMAND_BYTES,
    POSE_RING,
    POSES_DRAINED_PER_TICK,
    POSES_PER_TICK,
    WORKERS,
    ZenohBus,
)
from server.config import FilesConfig, ServerConfig, ZenohConfig
from server.loop import ControlLoop
from server.protocol import encode_pose, new_session, parse_command
from server.protocol.query import CommandQuery, new_request_id
from server.pytest_plugin import free_port
from tests.conftest import cannot_test_here

TICK_CPU_SHARE_MAX = 0.2
"""A tick's CPU under the flood, as a share of what the old bus spent in one tick on the
flood's inline trajectory: parsing and validating its 0.9 MB of JSON (measured by the test
in its own thread, 80-280 ms on this machine's kind, the slower the busier). The target is
5 ms (issue 12) and ``bench/fuzz.py`` reports the figure; a fixed 15 ms bound failed on a
loaded machine at 16.1 ms, where the old bus's parse took 250 ms."""


def _old_bus_tick_ms(payload: bytes) -> float:
    """The thread CPU of what the old bus did in the tick with ``payload``: parse it and
    check it against the registry (the median of three), ms."""
    times = []
    for _ in range(3):
        c0 = time.thread_time_ns()
        parse_command("trajectory/start", json.loads(payload))
        times.append((time.thread_time_ns() - c0) * 1e-6)
    return sorted(times)[1]


@pytest.fixture
def stack(tmp_path: Path) -> Iterator[tuple[ControlLoop, ZenohBus, zenoh.Session]]:
    """A loop and its bus whose path directory is the test's ``tmp_path``."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    loop = ControlLoop(ServerConfig(files=FilesConfig(path_dirs=(str(tmp_path),))))
    bus = ZenohBus(loop, ZenohConfig(listen=(endpoint,))).start()
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("scouting/multicast/enabled", "false")
    client = zenoh.open(conf)
    try:
        yield loop, bus, client
    finally:
        client.close()
        bus.close()


def _points(n: int) -> list[dict[str, Any]]:
    return [{"p_eye_mm": [0.001 * (i % 500), 0.0, -3.0], "dir": [0.0, 0.0, -1.0]} for i in range(n)]


def _step_until_answered(
    loop: ControlLoop, pending: list[tuple[str, Any]], timeout_s: float = 60.0
) -> tuple[list[tuple[str, dict[str, Any] | None]], float]:
    """Step the loop until every query has its reply; the worst step's thread CPU (ms)."""
    out: list[tuple[str, dict[str, Any] | None]] = []
    worst = 0.0
    deadline = time.monotonic() + timeout_s
    waiting = list(pending)
    while waiting and time.monotonic() < deadline:
        c0 = time.thread_time_ns()
        loop.step(1)
        worst = max(worst, (time.thread_time_ns() - c0) * 1e-6)
        still = []
        for what, handler in waiting:
            reply = handler.try_recv()
            if reply is None:
                still.append((what, handler))
            elif reply.ok is not None:
                out.append((what, json.loads(reply.ok.payload.to_bytes())))
            else:
                out.append((what, None))
        waiting = still
        time.sleep(0.0005)
    out += [(what, None) for what, _ in waiting]
    return out, worst


def test_a_flood_of_large_commands_costs_the_tick_little(
    stack: tuple[ControlLoop, ZenohBus, zenoh.Session], tmp_path: Path
) -> None:
    """On the old bus every payload up to 1 MB was parsed in the tick: a ring of 1 MB
    arguments cost one tick tens of milliseconds of CPU, and a 1 MB path file parsed in a
    thread held the GIL as long."""
    loop, _, client = stack
    path_file = tmp_path / "long.json"
    path_file.write_text(json.dumps({"points": _points(11_000)}))  # ~0.9 MB
    inline = json.dumps({"points": _points(11_000)}).encode()
    assert len(inline) < 1 << 20
    junk = b'{"x":"' + b"a" * ((1 << 20) - 20) + b'"}'
    for _ in range(50):  # Let the session connect and the helper start.
        loop.step(1)
        time.sleep(0.01)
    # Two rounds (the bus runs two off-tick commands at once and says "busy" beyond).
    rounds: list[list[tuple[str, bytes]]] = [
        [("goal", junk)] * 40
        + [("trajectory/start", inline)]
        + [("trajectory/start", json.dumps({"path": path_file.name}).encode())],
        [("trajectory/start", b"[" * 500_000)] * 2
        + [("max_speed", b" " * (MAX_TICK_COMMAND_BYTES + 1) + b'{"max_speed_mm_s": 2}')]
        + [("goal", junk)] * 20,
    ]
    replies: list[tuple[str, dict[str, Any] | None]] = []
    worst_ms = 0.0
    for sends in rounds:
        pending = []
        for name, payload in sends:
            pending.append((name, client.get(f"sher/cmd/{name}", payload=payload, timeout=30.0)))
            if len(pending) % 16 == 0:
                time.sleep(0.02)  # Fill the ring, not overflow it.
        got, worst = _step_until_answered(loop, pending)
        replies += got
        worst_ms = max(worst_ms, worst)
    missing = [what for what, r in replies if r is None]
    assert not missing, missing
    by_name: dict[str, list[dict[str, Any]]] = {}
    for what, r in replies:
        assert r is not None
        by_name.setdefault(what, []).append(r)
    assert all(not r["ok"] and "bytes >" in r["error"] for r in by_name["goal"])
    assert all(not r["ok"] and "bytes >" in r["error"] for r in by_name["max_speed"])
    long, hostile = by_name["trajectory/start"][:2], by_name["trajectory/start"][2:]
    assert all(r["ok"] and r["points"] == 11_000 for r in long), long
    assert all(not r["ok"] and "not JSON" in r["error"] for r in hostile), hostile
    assert loop.arm.trajectory.active and len(loop.arm.trajectory.points) == 11_000
    old_ms = _old_bus_tick_ms(inline)
    assert worst_ms < TICK_CPU_SHARE_MAX * old_ms, (worst_ms, old_ms)


def test_queries_beyond_a_ticks_share_wait_for_the_next_tick(
    stack: tuple[ControlLoop, ZenohBus, zenoh.Session],
) -> None:
    """A burst of small commands is served a few per tick, every one answered."""
    loop, _, client = stack
    for _ in range(50):
        loop.step(1)
        time.sleep(0.01)
    pending = [
        ("max_speed", client.get("sher/cmd/max_speed", payload=b'{"max_speed_mm_s": 3}'))
        for _ in range(40)
    ]
    time.sleep(0.3)
    replies, _ = _step_until_answered(loop, pending)
    assert all(r is not None and r["ok"] for _, r in replies), replies


def test_a_file_command_is_answered_when_the_parse_helper_cannot_start(
    stack: tuple[ControlLoop, ZenohBus, zenoh.Session], tmp_path: Path
) -> None:
    """The helper process cannot be started (fork refused, executable gone): the query
    still gets its answer, saying why, and the robot keeps its mode. The old worker let
    the error out of its thread and the asker waited out its timeout."""
    from server.app.parse_helper import ParseHelper

    loop, bus, client = stack
    (tmp_path / "p.json").write_text(json.dumps({"points": _points(3)}))
    bus.parser.close()
    bus.parser = ParseHelper(argv=[str(tmp_path / "no-such-python")])
    for _ in range(50):
        loop.step(1)
        time.sleep(0.01)
    pending = [
        ("file", client.get("sher/cmd/trajectory/start", payload=b'{"path": "p.json"}')),
        ("inline", client.get("sher/cmd/trajectory/start", payload=b" " * (1 << 17) + b"{}")),
    ]
    replies, _ = _step_until_answered(loop, pending, timeout_s=20.0)
    for what, reply in replies:
        assert reply is not None, f"{what}: no answer"
        assert reply["ok"] is False and "parse helper" in reply["error"], reply
    assert loop.arm.mode == "hold"
    assert bus.stats.callback_errors == 0  # A refusal, not an internal error.


def test_a_command_sent_again_with_its_request_id_runs_once(tmp_path: Path) -> None:
    """A client sends a command again, with the same request id, when its query ended with
    no reply (the answer may have been lost on the way back): the server answers the repeat
    with the first answer and does not run it again. A recording is the proof: run twice,
    record/start refuses the second ("already recording")."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    files = FilesConfig(recordings_dir=str(tmp_path), path_dirs=(str(tmp_path),))
    loop = ControlLoop(ServerConfig(files=files))
    bus = ZenohBus(loop, ZenohConfig(listen=(endpoint,))).start()
    client = _client(endpoint)
    try:
        for _ in range(50):
            loop.step(1)
            time.sleep(0.01)

        def send(rid: bytes | None) -> Any:
            return client.get(
                "sher/cmd/record/start", payload=b'{"path": "a.mcap"}', attachment=rid
            )

        rid = new_request_id()
        first, _ = _step_until_answered(loop, [("first", send(rid))])
        again, _ = _step_until_answered(loop, [("again", send(rid)), ("again", send(rid))])
        assert first[0][1] is not None and first[0][1]["ok"] is True, first
        assert all(r == first[0][1] for _, r in again), again
        assert bus.stats.commands_repeated == 2
        fresh = client.get(
            "sher/cmd/record/start", payload=b'{"path": "b.mcap"}', attachment=new_request_id()
        )
        other, _ = _step_until_answered(loop, [("new id", fresh)])
        assert other[0][1] is not None and other[0][1]["ok"] is False
        assert "already recording" in other[0][1]["error"]
        # A file command's repeat while it still runs waits for its answer, and runs once.
        (tmp_path / "p.json").write_text(json.dumps({"points": _points(3)}))
        rid = new_request_id()
        pending = [
            (
                k,
                client.get(
                    "sher/cmd/trajectory/start", payload=b'{"path": "p.json"}', attachment=rid
                ),
            )
            for k in ("file", "file again")
        ]
        replies, _ = _step_until_answered(loop, pending)
        (_, a), (_, b) = replies
        assert a is not None and a["ok"] is True and a == b, replies
        assert bus.stats.commands_repeated == 3
    finally:
        client.close()
        bus.close()


def test_a_query_that_ends_with_no_reply_is_sent_again_with_the_same_id() -> None:
    """Zenoh can end a query at once with no reply (routes being re-established): the
    client's query is sent again, with the same request id, until an answer comes."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    server = _client(endpoint, listen=True)
    seen: list[bytes | None] = []

    def answer(query: zenoh.Query) -> None:
        att = query.attachment
        seen.append(None if att is None else att.to_bytes())
        if len(seen) >= 3:  # The first two are dropped unanswered: Zenoh ends them empty.
            query.reply(query.key_expr, b'{"ok": true}')

    queryable = server.declare_queryable("sher/cmd/ack", answer)
    client = _client(endpoint)
    try:
        time.sleep(0.5)
        query = CommandQuery(client, "sher/cmd/ack", b"{}", 5.0)
        reply = query.reply()
        assert reply is not None and reply.ok is not None
        assert json.loads(reply.ok.payload.to_bytes()) == {"ok": True}
        assert query.sends == 3 and seen == [query.request_id] * 3
        # Nobody answers at all: None once the whole timeout is spent, not at once.
        queryable.undeclare()
        t0 = time.monotonic()
        assert CommandQuery(client, "sher/cmd/ack", b"{}", 0.5).reply() is None
        assert time.monotonic() - t0 >= 0.3
    finally:
        client.close()
        server.close()


def _client(endpoint: str, *, listen: bool = False) -> zenoh.Session:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps([endpoint]))
    else:
        conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
        conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(conf)


def test_a_pose_flood_is_validated_a_share_per_tick_and_all_counted(
    stack: tuple[ControlLoop, ZenohBus, zenoh.Session],
) -> None:
    """A flood of hostile poses (~15-35 µs each to refuse): the old bus validated a ring of
    256 in one tick (4-9 ms of CPU on top of the tick's own work); now a tick drains the ring
    and validates at most ``POSES_PER_TICK`` of them, the newest, and counts the rest as
    shed: every pose is counted in the tick that drains it."""
    loop, bus, client = stack
    for _ in range(50):
        loop.step(1)
        time.sleep(0.01)
    pub = client.declare_publisher(
        "sher/omni/pose", congestion_control=zenoh.CongestionControl.BLOCK
    )
    n = POSES_DRAINED_PER_TICK - 56
    for k in range(n):
        pub.put(b'{"v":2,"seq":' + str(k).encode() + b',"p_m":[NaN,0,0]}')
    time.sleep(0.5)
    received0, rejected0 = bus.stats.poses_received, loop.arm.teleop_input.rejected()
    foreign0, shed0 = loop.arm.teleop_input.foreign, bus.stats.poses_shed
    bus.poll()
    received = bus.stats.poses_received - received0
    shed = bus.stats.poses_shed - shed0
    assert received == n, received  # All drained at once.
    assert shed == n - POSES_PER_TICK and loop.arm.teleop_input.shed == shed
    # Counted: refused by the validator, or (no stream locked yet, and none readable in
    # these) as foreign_stream; the rest shed.
    counted = (
        loop.arm.teleop_input.rejected() - rejected0 + loop.arm.teleop_input.foreign - foreign0
    )
    assert counted == POSES_PER_TICK
    assert bus.stats.poses_drained_max >= n and bus.stats.pose_drain_capped == 0


def test_the_tick_never_starts_a_thread(
    stack: tuple[ControlLoop, ZenohBus, zenoh.Session],
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """File commands, large payloads and stats replies go to the bus's workers (started
    with it): ``Thread.start`` waits until the new thread has run, which stalled the tick
    2-70 ms on a loaded machine (the old bus started a thread per such query)."""
    loop, _, client = stack
    (tmp_path / "p.json").write_text(json.dumps({"points": _points(3)}))
    started: list[str] = []
    real_start = threading.Thread.start

    def start(self: threading.Thread) -> None:
        started.append(self.name)
        real_start(self)

    for _ in range(50):  # Let the session connect and the helper start.
        loop.step(1)
        time.sleep(0.01)
    monkeypatch.setattr(threading.Thread, "start", start)
    big = json.dumps({"points": _points(200)}).encode()
    assert len(big) > MAX_TICK_COMMAND_BYTES
    pending = [
        ("stats", client.get("sher/bus/stats", timeout=20.0)),
        ("file", client.get("sher/cmd/trajectory/start", payload=b'{"path": "p.json"}')),
        ("big", client.get("sher/cmd/trajectory/start", payload=big)),
        ("stats", client.get("sher/bus/stats", timeout=20.0)),
    ]
    time.sleep(0.3)
    replies, _ = _step_until_answered(loop, pending)
    assert all(r is not None for _, r in replies), replies
    assert [r["ok"] for what, r in replies if what != "stats"] == [True, True], replies  # type: ignore[index]
    assert started == []


def _as_realtime(work: Callable[[], object], *, priority: int) -> None:
    """Run ``work`` in a thread under SCHED_FIFO at ``priority`` (as the real-time driver's
    loop thread); where SCHED_FIFO is refused the calling test cannot run."""
    refused: list[OSError] = []
    failed: list[BaseException] = []

    def run() -> None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        except OSError as e:
            refused.append(e)
            return
        try:
            work()
        except BaseException as e:  # Raised again in the test's own thread.
            failed.append(e)
        finally:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))

    t = threading.Thread(target=run)
    t.start()
    t.join()
    if refused:
        cannot_test_here("SCHED_FIFO", str(refused[0]))
    if failed:
        raise failed[0]


def test_the_workers_take_the_ticks_real_time_policy_one_priority_below(
    stack: tuple[ControlLoop, ZenohBus, zenoh.Session],
) -> None:
    """A worker holding the GIL at normal priority can be preempted by any process while a
    real-time tick waits for it: the workers run one real-time priority below the tick."""
    loop, _, _ = stack
    _as_realtime(lambda: loop.step(1), priority=5)
    workers = [w for w in threading.enumerate() if w.name.startswith("bus-worker-")]
    assert len(workers) == WORKERS
    for w in workers:
        assert w.native_id is not None
        assert os.sched_getscheduler(w.native_id) == os.SCHED_FIFO
        assert os.sched_getparam(w.native_id).sched_priority == 4


def test_poses_of_the_locked_stream_shed_by_the_ring_are_counted(
    stack: tuple[ControlLoop, ZenohBus, zenoh.Session],
) -> None:
    """A stall of the tick: the tick after it validates the newest ``POSES_PER_TICK`` and
    counts the older ones it drained as shed (``poses_shed``, ``input.shed``); a ring of 64
    shed them in Zenoh, where nothing counted them (bench/fuzz.py: 15,719 poses never
    drained, uncounted). Beyond the ring's 1024 Zenoh still sheds: the locked stream's are
    counted by their seq gap (``input.missed``), the drain that found the ring full too
    (``pose_drain_capped``)."""
    loop, bus, client = stack
    session = new_session()
    pub = client.declare_publisher(
        "sher/omni/pose", congestion_control=zenoh.CongestionControl.BLOCK
    )

    def put(seq: int) -> None:
        pub.put(
            encode_pose(
                seq=seq,
                t_ns=seq,
                p_m=(0.0, 0.0, 0.0),
                q_wxyz=(1.0, 0.0, 0.0, 0.0),
                clutch=False,
                grip=False,
                force_seq=None,
                session=session,
            )
        )

    for _ in range(50):
        loop.step(1)
        time.sleep(0.01)
    put(0)
    deadline = time.monotonic() + 10.0
    while loop.arm.teleop_input.accepted == 0 and time.monotonic() < deadline:
        loop.step(1)
        time.sleep(0.005)
    assert loop.arm.teleop_input.session == session
    ti = loop.arm.teleop_input
    received0 = bus.stats.poses_received
    burst = POSE_RING  # A stall as long as the ring: Zenoh sheds none.
    for k in range(1, burst + 1):
        put(k)
    time.sleep(0.5)
    ticks = POSE_RING // POSES_DRAINED_PER_TICK  # Each drains its share of the backlog,
    loop.step(ticks)
    assert bus.stats.poses_received - received0 == burst  # so every pose is drained:
    assert ti.accepted == ticks * POSES_PER_TICK + 1  # the newest 64 of each share validated,
    shed = ticks * (POSES_DRAINED_PER_TICK - POSES_PER_TICK)
    assert ti.shed == bus.stats.poses_shed == shed  # and the rest counted.
    assert ti.missed == shed
    assert bus.stats.pose_drain_capped == ticks
    # Longer than the ring: Zenoh sheds the oldest 512, uncounted (a gap under the
    # validator's seq_gap_slack of 1000, which would refuse the next pose as a jump).
    n = POSE_RING + 512
    for k in range(burst + 1, burst + n + 1):
        put(k)
    time.sleep(0.5)
    loop.step(ticks + 10)  # A snapshot on the way.
    assert ti.accepted == 2 * ticks * POSES_PER_TICK + 1
    assert ti.shed == 2 * shed
    assert ti.missed == burst + n - 2 * ticks * POSES_PER_TICK
    assert ti.accepted + ti.missed == burst + n + 1  # Every pose sent is accounted for.
    assert bus.stats.pose_drain_capped == 2 * ticks
    assert loop.snapshot.input_missed == ti.missed and loop.snapshot.input_shed == ti.shed
    # The stats' cut: every pose up to the newest accepted seq was drained, shed or missed.
    assert bus.stats_payload()["pose_seq"] == burst + n


def _rss_mb() -> float:
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("VmRSS")) / 1024


def test_a_stall_that_fills_the_pose_ring_holds_little_memory(
    stack: tuple[ControlLoop, ZenohBus, zenoh.Session],
) -> None:
    """A held sample keeps the whole receive buffer of its batch: with Zenoh's 64 KB batches,
    1024 poses each sent on its own (the bridge's express stream) held 51 MB of RSS that
    stayed after the drain; the server's links use 8 KB batches."""
    loop, bus, client = stack
    pub = client.declare_publisher(
        "sher/omni/pose", congestion_control=zenoh.CongestionControl.BLOCK, express=True
    )
    loop.step(1)
    time.sleep(0.3)
    rss0 = _rss_mb()
    for k in range(2 * POSE_RING):  # A stall: nothing drains while they arrive.
        pub.put(b'{"v":3,"seq":' + str(k).encode() + b',"p_m":[0,0,0]}')
        time.sleep(0.0002)
    time.sleep(0.5)
    held_mb = _rss_mb() - rss0
    received0 = bus.stats.poses_received
    loop.step(POSE_RING // POSES_DRAINED_PER_TICK + 1)
    assert bus.stats.poses_received - received0 == POSE_RING  # The ring was full.
    assert held_mb < 24.0, held_mb


def test_the_parse_helper_started_by_a_real_time_thread_runs_normally() -> None:
    """A process started from a SCHED_FIFO thread inherits it: the parse helper (started
    again by a real-time bus worker after a timeout) would parse 1 MB at the loop's
    priority. It drops to normal scheduling itself."""
    from server.app.parse_helper import ParseHelper

    helper = ParseHelper()
    try:
        _as_realtime(helper.start, priority=3)
        points, _ = helper.trajectory(json.dumps({"points": _points(2)}).encode(), [])
        assert len(points) == 2  # It has run its main() by now.
        proc = helper._proc
        assert proc is not None
        assert os.sched_getscheduler(proc.pid) == os.SCHED_OTHER
    finally:
        helper.close()


def test_a_slow_starting_parse_helper_is_waited_for_not_restarted() -> None:
    """The helper's imports take seconds under load (CI: more than the 4 s request timeout
    once). Its start is timed by its ready line, not by the first request's timeout."""
    import sys

    from server.app.parse_helper import ParseHelper

    slow = (
        "import time, runpy; time.sleep(1.5); "
        "runpy.run_module('server.app.parse_helper', run_name='__main__')"
    )
    helper = ParseHelper(timeout_s=0.5, start_timeout_s=30.0, argv=[sys.executable, "-c", slow])
    try:
        helper.start()
        points, _ = helper.trajectory(json.dumps({"points": _points(3)}).encode(), [])
        assert len(points) == 3
    finally:
        helper.close()


def test_a_parse_helper_that_never_gets_ready_is_a_clear_refusal() -> None:
    import sys

    from server.app.parse_helper import ParseHelper
    from server.protocol.commands import CommandError

    helper = ParseHelper(
        start_timeout_s=1.0, argv=[sys.executable, "-c", "import time; time.sleep(60)"]
    )
    try:
        with pytest.raises(CommandError, match="not ready within 1 s"):
            helper.trajectory(json.dumps({"points": _points(3)}).encode(), [])
        assert helper._proc is None  # Killed, to be started again by the next request.
    finally:
        helper.close()
