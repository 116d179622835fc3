"""The real server process (`python -m server`) on loopback Zenoh, with real bridge processes.

Everything runs as separate processes talking over TCP on 127.0.0.1: the server, the sim or
replay bridge, and this test's own Zenoh peer (which connects to the server, watches
``sher/state`` and sends ``sher/cmd/*`` queries). Waits are bounded; the wall-clock bounds
are loose (a loaded 2-core machine), the tight ones are asserted on what the server itself
reports (its ``input.age_ms`` is measured on its own clock).
"""

from __future__ import annotations

import itertools
import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from server.app.bus import WORKERS
from server.protocol import STATE_VERSION, Keys, decode_state, encode_pose
from server.pytest_plugin import free_port

pytestmark = pytest.mark.process

REPO = Path(__file__).resolve().parents[1]
KEYS = Keys()
State = dict[str, Any]

# The clutch click engages teleop. Held 1 s, so a bridge starved of CPU for a few hundred
# ms (it then skips the ticks it missed) still sends it.
SIM_CIRCLE = ("--device", "sim", "--motion", "circle", "--buttons", "clutch:0.3-1.3")

REQUIRED_FIELDS: dict[str, Any] = {
    "t": None,
    "mode": None,
    "engaged": None,
    "safety": {"state": None, "alarms": None},
    "q": None,
    "tip": {"p_eye_mm": None, "dir": None},
    "goal": {"p_eye_mm": None},
    "forces": {"tip_mN": None, "sclera_mN": None},
    "input": {"source": None, "age_ms": None, "rejected": None},
    "loop": {"rate_hz": None, "tick_ms_p99": None},
}


def missing_fields(obj: dict[str, Any], spec: dict[str, Any], where: str = "") -> list[str]:
    out = []
    for key, sub in spec.items():
        if key not in obj:
            out.append(where + key)
        elif sub is not None:
            out += missing_fields(obj[key], sub, f"{where}{key}.")
    return out


class Proc:
    """A child process with its output in files (no pipe to fill up)."""

    def __init__(self, name: str, args: list[str], log_dir: Path) -> None:
        self.name = name
        self.out_path = log_dir / f"{name}.out"
        self.err_path = log_dir / f"{name}.err"
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        with self.out_path.open("wb") as out, self.err_path.open("wb") as err:
            self.proc = subprocess.Popen(
                [sys.executable, *args], cwd=REPO, stdout=out, stderr=err, env=env
            )

    @property
    def pid(self) -> int:
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc.poll() is None

    def lines(self, kind: str) -> list[dict[str, Any]]:
        text = self.out_path.read_text(errors="replace")
        return [json.loads(x.split(" ", 1)[1]) for x in text.splitlines() if x.startswith(kind)]

    def stderr_tail(self, n: int = 15) -> str:
        return "\n".join(self.err_path.read_text(errors="replace").splitlines()[-n:])

    def wait(self, timeout_s: float) -> int:
        return self.proc.wait(timeout=timeout_s)

    def stop(self, timeout_s: float = 5.0) -> None:
        """SIGCONT (in case it is stopped), SIGTERM, then SIGKILL."""
        if self.proc.poll() is None:
            try:
                os.kill(self.proc.pid, signal.SIGCONT)
                self.proc.terminate()
                self.proc.wait(timeout=timeout_s)
            except (subprocess.TimeoutExpired, ProcessLookupError):
                self.proc.kill()
                self.proc.wait(timeout=timeout_s)


class Client:
    """The test's Zenoh peer: connects to the server, logs states, sends commands."""

    def __init__(self, endpoint: str) -> None:
        # It listens too, so a bridge can connect to it and it sees the bridge's poses
        # (a peer does not forward one peer's samples to another).
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        c = zenoh.Config()
        c.insert_json5("mode", '"peer"')
        c.insert_json5("connect/endpoints", json.dumps([endpoint]))
        c.insert_json5("listen/endpoints", json.dumps([self.endpoint]))
        c.insert_json5("scouting/multicast/enabled", "false")
        c.insert_json5("transport/link/tx/lease", "1000")
        self.session = zenoh.open(c)
        self.lock = threading.Lock()
        self.states: list[tuple[float, State]] = []
        self.bad_states = 0
        self.server_alive = threading.Event()
        self.poses: list[bytes] | None = None
        self._entities: list[Any] = [
            self.session.declare_subscriber(f"{KEYS.prefix}/state", self._on_state),
            self.session.liveliness().declare_subscriber(
                KEYS.server_alive, self._on_server, history=True
            ),
            self.session.declare_subscriber(KEYS.pose, self._on_pose),
        ]
        # Reliable and blocking: every test payload must reach the server, in order.
        self.pose_pub = self.session.declare_publisher(KEYS.pose)

    def _on_state(self, sample: zenoh.Sample) -> None:
        t = time.monotonic()
        try:
            state = json.loads(sample.payload.to_bytes())
        except ValueError:
            self.bad_states += 1
            return
        with self.lock:
            self.states.append((t, state))

    def _on_server(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            self.server_alive.set()

    def _on_pose(self, sample: zenoh.Sample) -> None:
        with self.lock:
            if self.poses is not None:
                self.poses.append(sample.payload.to_bytes())

    def cmd(self, name: str, args: Any = None, raw: bytes | None = None) -> dict[str, Any]:
        payload = raw if raw is not None else (b"" if args is None else json.dumps(args).encode())
        replies = list(self.session.get(f"{KEYS.prefix}/cmd/{name}", payload=payload, timeout=8.0))
        assert replies, f"no reply to cmd/{name}"
        r = replies[0]
        assert r.ok is not None, f"cmd/{name}: error reply {r.err}"
        reply = json.loads(r.ok.payload.to_bytes())
        tick = reply.pop("tick")  # Every reply says when it was answered (the tick count).
        assert type(tick) is int and tick >= 0, reply
        return reply

    def latest(self) -> tuple[float, State]:
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline:
            with self.lock:
                if self.states:
                    return self.states[-1]
            time.sleep(0.01)
        raise AssertionError("no sher/state received")

    def since(self, t: float) -> list[tuple[float, State]]:
        with self.lock:
            return [(ts, s) for ts, s in self.states if ts >= t]

    def wait_state(
        self, predicate: Callable[[State], bool], timeout_s: float, after: float | None = None
    ) -> tuple[float, State]:
        """The first state received after ``after`` (default: now) that satisfies predicate."""
        start = time.monotonic() if after is None else after
        deadline = time.monotonic() + timeout_s
        i = 0
        while True:
            with self.lock:
                states = self.states[:]
            for ts, s in states[i:]:
                if ts >= start and predicate(s):
                    return ts, s
            i = len(states)
            if time.monotonic() > deadline:
                last = states[-1][1] if states else None
                raise AssertionError(f"no matching state within {timeout_s} s; last: {last}")
            time.sleep(0.005)

    def wait_settled(self, tol_mm: float = 0.002, window_s: float = 0.3, timeout_s: float = 8.0):
        """Wait until the tip moves less than tol_mm over window_s of received states."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            time.sleep(0.1)
            recent = self.since(time.monotonic() - window_s)
            if len(recent) < 5:
                continue
            tips = np.array([s["tip"]["p_eye_mm"] for _, s in recent])
            if np.ptp(tips, axis=0).max() < tol_mm:
                return tips[-1]
        raise AssertionError(f"tip did not settle within {timeout_s} s")

    def bus_stats(self) -> dict[str, Any]:
        # Three tries: once in a CI run (1 of 362 tests) a query right after record/stop got
        # no reply within 3 s; the cause is not known (see the closing note).
        for _ in range(3):
            replies = list(self.session.get(f"{KEYS.prefix}/bus/stats", timeout=5.0))
            if replies and replies[0].ok is not None:
                return json.loads(replies[0].ok.payload.to_bytes())
        raise AssertionError("no reply from bus/stats in 3 tries of 5 s")

    def close(self) -> None:
        for e in self._entities:
            e.undeclare()
        self.session.close()


class Server:
    """``python -m server --no-ui`` on a free loopback port, plus a connected client."""

    def __init__(
        self,
        log_dir: Path,
        name: str = "server",
        *args: str,
        launch: tuple[str, ...] = ("-m", "server"),
    ) -> None:
        self.port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.log_dir = log_dir
        self.proc = Proc(
            name, [*launch, "--no-ui", "--zenoh-listen", self.endpoint, *args], log_dir
        )
        self.client: Client | None = None
        try:
            self.client = Client(self.endpoint)
            deadline = time.monotonic() + 40.0
            while not self.client.server_alive.wait(0.2):
                if not self.proc.alive() or time.monotonic() > deadline:
                    raise AssertionError(
                        f"server did not come up (rc={self.proc.proc.poll()}):\n"
                        + self.proc.stderr_tail()
                    )
            self.client.latest()
        except BaseException:
            self.close()
            raise

    @property
    def c(self) -> Client:
        assert self.client is not None
        return self.client

    def bridge(self, name: str, *args: str) -> Proc:
        return Proc(
            name,
            ["-m", "haptics_bridge", "--connect", self.endpoint, "--wait-server", "5", *args],
            self.log_dir,
        )

    def prepare(self, mode: str) -> None:
        """A known state: safety reset (which also holds where the tip is), then ``mode``."""
        assert self.c.cmd("reset")["ok"]
        reply = self.c.cmd("mode", {"mode": mode})
        assert reply["ok"], reply
        self.c.wait_state(lambda s: s["mode"] == mode and s["safety"]["state"] != "ESTOP", 2.0)

    def close(self) -> None:
        if self.client is not None:
            self.client.close()
            self.client = None
        self.proc.stop()


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    s = Server(tmp_path_factory.mktemp("server"))
    try:
        yield s
    finally:
        s.close()


@pytest.fixture
def procs() -> Iterator[list[Proc]]:
    started: list[Proc] = []
    yield started
    for p in started:
        p.stop()


def test_telemetry_at_100_Hz_with_required_fields(server: Server) -> None:
    c = server.c
    # The loop's first seconds are over, and their start-up (the parse helper's imports
    # share the CPUs: 440 Hz once on a loaded machine) with them.
    c.wait_state(lambda s: s["loop"]["realtime_factor"] > 0.6, 60.0)
    t0 = time.monotonic()
    time.sleep(1.0)
    window = [s for ts, s in c.since(t0) if ts < t0 + 1.0]
    _, last = c.latest()
    print(
        f"\nsher/state: {len(window)} messages in 1 s; loop {last['loop']['rate_hz']} Hz, "
        f"tick p99 {last['loop']['tick_ms_p99']} ms"
    )
    # A state every 10 ticks (100 Hz at 1 kHz): counted against the ticks the loop ran in
    # that second (a loaded machine's loop runs slow in its first seconds, 460 Hz once).
    span = window[-1]["tick"] - window[0]["tick"]
    assert len(window) >= max(20, 0.9 * span / 10), (len(window), span)
    assert c.bad_states == 0
    for s in window:
        assert not missing_fields(s, REQUIRED_FIELDS), missing_fields(s, REQUIRED_FIELDS)
    # The tick publishes the state itself, every 10 ticks (and at once when the input's
    # health changes): ticks strictly increase.
    ticks = [s["tick"] for s in window]
    assert ticks == sorted(ticks) and len(set(ticks)) == len(ticks)
    regular = [t for t in ticks if t % 10 == 0]
    assert len(regular) >= len(ticks) - 2
    assert all(b - a >= 10 and (b - a) % 10 == 0 for a, b in itertools.pairwise(regular))
    assert len(last["q"]) == 7 and len(last["tip"]["p_eye_mm"]) == 3
    assert last["loop"]["rate_hz"] > 0
    assert 0.5 < last["loop"]["realtime_factor"] < 1.05
    assert decode_state(json.dumps(last)).v == STATE_VERSION  # The typed decoder takes all.
    # One Python thread with work in the loop's process in steady state: the loop's own
    # (main) one; the bus's workers, started with it, wait idle in their queue.
    threads = c.bus_stats()["python_threads"]
    assert threads == ["MainThread", *(f"bus-worker-{k}" for k in range(WORKERS))]


def test_commands_estop_reset_and_refusals(server: Server) -> None:
    c = server.c
    server.prepare("hold")
    t_cmd = time.monotonic()
    assert c.cmd("estop") == {"ok": True}
    t_seen, _ = c.wait_state(lambda s: s["safety"]["state"] == "ESTOP", 0.5, after=t_cmd)
    print(f"\nestop -> ESTOP in sher/state after {1e3 * (t_seen - t_cmd):.1f} ms")

    refused = c.cmd("goal", {"p_eye_mm": [0.0, 0.0, -2.0], "dir": [0.0, 0.0, -1.0]})
    assert refused["ok"] is False and "E-STOP" in refused["error"]
    assert c.cmd("mode", {"mode": "omni"})["ok"] is False
    assert c.cmd("reset") == {"ok": True}
    c.wait_state(lambda s: s["safety"]["state"] != "ESTOP", 1.0)

    bad_goals: list[bytes] = [
        b'{"p_eye_mm": [NaN, 0, -2]}',
        b'{"p_eye_mm": [0, 0, Infinity]}',
        b'{"p_eye_mm": [0, 0]}',
        b'{"p_eye_mm": [[0, 0, -2]]}',
        b'{"p_eye_mm": [0, 0, -2], "dir": [0, 0, 0]}',
        b'{"p_eye_mm": [0, 0, -2], "bogus": 1}',
        b'{"p_eye_mm": [0, 0, 900]}',
        b'{"p_eye_mm": ',
        b"[0, 0, -2]",
        b"\xff\xfe",
    ]
    for raw in bad_goals:
        reply = c.cmd("goal", raw=raw)
        assert reply["ok"] is False and reply["error"], (raw, reply)
    unknown = c.cmd("fly", {"to": "moon"})
    assert unknown["ok"] is False and "unknown command" in unknown["error"]
    assert c.cmd("max_speed", {"max_speed_mm_s": 0})["ok"] is False
    assert c.cmd("max_speed", raw=b'{"max_speed_mm_s": NaN}')["ok"] is False
    assert c.cmd("scale", {"scale": "0.2"})["ok"] is False
    assert c.cmd("mode", {"mode": "warp"})["ok"] is False
    assert c.cmd("record/stop")["ok"] is False  # not recording

    # A wildcard query runs no command (here: no E-STOP).
    assert list(c.session.get(f"{KEYS.prefix}/cmd/*", timeout=0.5)) == []
    time.sleep(0.1)
    assert c.latest()[1]["safety"]["state"] != "ESTOP"

    assert c.cmd("max_speed", {"max_speed_mm_s": 2}) == {"ok": True}
    c.wait_state(lambda s: s["max_speed_mm_s"] == 2.0, 1.0)
    assert c.cmd("max_speed", {"max_speed_mm_s": 5}) == {"ok": True}
    tip = c.latest()[1]["tip"]["p_eye_mm"]
    assert c.cmd("goal", {"p_eye_mm": tip}) == {"ok": True}
    c.wait_state(lambda s: s["mode"] == "gizmo", 1.0)
    assert server.proc.alive()


def test_an_estop_is_never_refused_for_its_payload(server: Server) -> None:
    """An E-STOP whose sender got the arguments wrong still stops the robot: what does not
    fit is dropped, named in the reply and counted (``args_dropped``)."""
    c = server.c
    hostile: list[bytes] = [
        b"{",
        b"null",
        b"[1]",
        b"\xff\xfe",
        b'{"x": 1}',
        b"[" * 10_000,
        b'{"reason": ' + b"9" * 500 + b"}",
        b'{"reason": "' + b"r" * 500 + b'", "by": "hostile test"}',
        b"x" * (1 << 20),
    ]
    dropped0 = c.bus_stats()["args_dropped"]
    for raw in hostile:
        server.prepare("hold")
        t_cmd = time.monotonic()
        reply = c.cmd("estop", raw=raw)
        assert reply["ok"] is True and reply["dropped"], (raw[:30], reply)
        _, state = c.wait_state(lambda s: s["safety"]["state"] == "ESTOP", 1.0, after=t_cmd)
        if b"hostile test" in raw:  # What fits is kept.
            assert "(by hostile test)" in state["safety"]["events"][-1]["cause"]
    assert c.bus_stats()["args_dropped"] - dropped0 == len(hostile)
    server.prepare("hold")
    assert c.cmd("estop", {"reason": "fine", "by": "test"}) == {"ok": True}  # Nothing dropped.
    c.wait_state(lambda s: s["safety"]["state"] == "ESTOP", 1.0)
    assert server.proc.alive()


def test_sim_bridge_drives_the_tip_in_omni_mode(server: Server, procs: list[Proc]) -> None:
    c = server.c
    server.prepare("omni")
    bridge = server.bridge("bridge_circle", *SIM_CIRCLE)
    procs.append(bridge)
    t_eng, s_eng = c.wait_state(lambda s: s["engaged"], 15.0)
    p0 = np.array(s_eng["tip"]["p_eye_mm"])
    t_moved, _ = c.wait_state(
        lambda s: bool(np.linalg.norm(np.array(s["tip"]["p_eye_mm"]) - p0) > 0.2), 5.0
    )
    time.sleep(0.5)
    recent = [s for _, s in c.since(time.monotonic() - 0.5)]
    assert recent and all(s["engaged"] and s["input"]["source"] == "omni" for s in recent)
    ages = [s["input"]["age_ms"] for s in recent]
    bridge.stop()
    stats = bridge.lines("stats")
    print(
        f"\nengaged; tip moved 0.2 mm {t_moved - t_eng:.2f} s later; input age median "
        f"{np.median(ages):.2f} ms, max {max(ages):.2f} ms; loop "
        f"{recent[-1]['loop']['rate_hz']} Hz; bridge received {stats[-1]['force_received']} "
        f"forces"
    )
    assert np.median(ages) < 20.0  # the watchdog's HOLD threshold
    assert all(s["input"]["state"] in ("ok", "hold") for s in recent)
    assert stats and stats[-1]["force_received"] > 0 and stats[-1]["force_rejected"] == 0


def _engage(server: Server, procs: list[Proc], name: str) -> Proc:
    server.prepare("omni")
    bridge = server.bridge(name, *SIM_CIRCLE)
    procs.append(bridge)
    server.c.wait_state(lambda s: s["engaged"], 15.0)
    time.sleep(0.3)
    return bridge


def test_watchdog_kill_and_sigstop_disengage(server: Server, procs: list[Proc]) -> None:
    """Tight bounds on the server's own time (telemetry ``t``, i.e. control ticks), loose
    ones on wall-clock times (``input.age_ms`` is the server's wall clock): a machine loaded
    by other work delays a starved process, but no tick may pass the watchdog's limits."""
    c = server.c
    # kill -9: the liveliness token goes away at once.
    bridge = _engage(server, procs, "bridge_kill")
    _, s_before = c.latest()
    t_kill = time.monotonic()
    os.kill(bridge.pid, signal.SIGKILL)
    t_off, s_off = c.wait_state(lambda s: not s["engaged"], 3.0, after=t_kill)
    print(
        f"\nkill -9 -> disengaged: server t +{1e3 * (s_off['t'] - s_before['t']):.0f} ms, "
        f"input age {s_off['input']['age_ms']:.1f} ms, seen here after "
        f"{1e3 * (t_off - t_kill):.1f} ms"
    )
    assert s_off["input"]["bridge_alive"] is False and s_off["input"]["state"] == "lost"
    assert s_off["t"] - s_before["t"] <= 0.1 + 0.011  # 100 ticks, plus one state period
    assert s_off["input"]["age_ms"] < 500.0  # loose (5-40 ms measured)
    assert t_off - t_kill < 2.0  # loose

    # SIGSTOP: the token stays (lease 1 s); the round-trip watch disengages once the oldest
    # unechoed force is 50 ms old (before the stream's own 250 ms limit).
    bridge = _engage(server, procs, "bridge_stop")
    _, s_before = c.latest()
    t_stop = time.monotonic()
    os.kill(bridge.pid, signal.SIGSTOP)
    try:
        t_off, s_off = c.wait_state(lambda s: not s["engaged"], 3.0, after=t_stop)
    finally:
        os.kill(bridge.pid, signal.SIGCONT)
        os.kill(bridge.pid, signal.SIGKILL)
    print(
        f"SIGSTOP -> disengaged: server t +{1e3 * (s_off['t'] - s_before['t']):.0f} ms, "
        f"input age {s_off['input']['age_ms']:.1f} ms, seen here after "
        f"{1e3 * (t_off - t_stop):.1f} ms"
    )
    assert s_off["input"]["state"] == "lost" and s_off["input"]["bridge_alive"] is True
    rtt = s_off["input"]["rtt_ms"]
    assert (rtt is not None and rtt >= 50.0) or s_off["input"]["age_ms"] >= 250.0  # never early
    assert s_off["t"] - s_before["t"] <= 0.3  # the loop's time runs at most as fast as ours
    assert s_off["input"]["age_ms"] < 900.0  # loose (252-290 ms measured), before the lease
    assert t_off - t_stop < 3.0  # loose
    assert server.proc.alive()


def _pose(seq: int, p: list[float], q: list[float] | None = None, **over: Any) -> bytes:
    obj = json.loads(
        encode_pose(
            seq=seq,
            t_ns=time.monotonic_ns(),
            p_m=p,
            q_wxyz=q or [1, 0, 0, 0],
            clutch=over.pop("clutch", False),
            grip=False,
        )
    )
    obj.update(over)
    return json.dumps(obj).encode()


class FakeBridge:
    """This test as the bridge: a token and a 500 Hz stream of a still hand, clutch clicked
    at the start; ``inject`` slips payloads into the stream between two valid samples."""

    def __init__(self, client: Client) -> None:
        self.client = client
        self.token = client.session.liveliness().declare_token(KEYS.bridge_alive)
        self.seq = 0
        self.max_gap_s = 0.0
        self._inject: list[Callable[[int], tuple[bytes, int]]] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def inject(self, makers: list[Callable[[int], tuple[bytes, int]]]) -> None:
        """Each maker gets the next seq and returns (payload, seq numbers it used up)."""
        with self._lock:
            self._inject += makers

    def _run(self) -> None:
        last = time.monotonic()
        while not self._stop.wait(0.002):
            now = time.monotonic()
            self.max_gap_s = max(self.max_gap_s, now - last) if self.seq > 10 else 0.0
            last = now
            with self._lock:
                makers, self._inject = self._inject, []
            for make in makers:
                payload, used = make(self.seq)
                self.client.pose_pub.put(payload)
                self.seq += used
            clutch = 50 <= self.seq < 100
            self.client.pose_pub.put(_pose(self.seq, [0.0, 0.0, 0.0], clutch=clutch))
            self.seq += 1

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.token.undeclare()


def test_bad_pose_payloads_are_rejected_and_counted(server: Server) -> None:
    c = server.c
    server.prepare("omni")
    fake = FakeBridge(c)
    try:
        c.wait_state(lambda s: s["engaged"] and s["input"]["bridge_alive"] is True, 10.0)
        tip0 = c.wait_settled()
        rejected0 = c.latest()[1]["input"]["rejected"]
        moved = [0.005, 0.0, 0.0]  # 5 mm at the hand: 0.6 mm at the tip if it got through
        bad: list[Callable[[int], tuple[bytes, int]]] = [
            lambda k: (b'{"v":1,"seq":', 0),  # malformed
            lambda k: (b"\x00\xff not json", 0),  # malformed
            lambda k: (_pose(k, moved, v=4), 0),  # wrong version
            lambda k: (_pose(k, moved).replace(b"[0.005,", b"[NaN,", 1), 0),  # NaN
            lambda k: (_pose(k, moved, t_ns=1.5), 0),  # wrong type
            lambda k: (_pose(k, moved, extra=1), 0),  # unexpected field
            lambda k: (_pose(k, [0.5, 0.0, 0.0]), 0),  # outside the workspace
            lambda k: (_pose(k, moved, [1.0, 1.0, 0.0, 0.0]), 0),  # non-unit quaternion
            lambda k: (_pose(k - 5, moved), 0),  # seq going backwards
            lambda k: (_pose(k, [0.015, 0.0, 0.0]), 1),  # a 15 mm jump in one sample
            lambda k: (b"x" * 5000, 0),  # too large
        ]
        assert b"NaN" in bad[3](7)[0]
        fake.inject(bad)
        c.wait_state(lambda s: s["input"]["rejected"] >= rejected0 + len(bad), 3.0)
        time.sleep(0.3)
        _, last = c.latest()
        tip1 = c.wait_settled()
    finally:
        fake.close()
    print(
        f"\nrejected {last['input']['rejected'] - rejected0} of {len(bad)} bad payloads in an "
        f"engaged stream; tip moved {1e3 * np.linalg.norm(tip1 - tip0):.2f} µm; still engaged: "
        f"{last['engaged']} (stream's longest gap {1e3 * fake.max_gap_s:.0f} ms)"
    )
    assert last["input"]["rejected"] == rejected0 + len(bad)
    assert np.linalg.norm(tip1 - tip0) < 0.02
    if fake.max_gap_s < 0.2:  # a stalled test process may let the watchdog disengage
        assert last["engaged"] and last["input"]["state"] in ("ok", "hold")
    # 11 refusals stay under the sustained-fault threshold (20 within 1 s): no input alarm.
    safety = last["safety"]
    conditions = [a["name"] if isinstance(a, dict) else a for a in safety["alarms"]]
    conditions += [a["name"] if isinstance(a, dict) else a for a in safety["latched"]]
    assert "input_fault" not in conditions, safety
    assert server.proc.alive() and c.cmd("mode", {"mode": "hold"})["ok"]


def _path(states: list[State]) -> np.ndarray:
    """Tip positions from the first engaged state on."""
    start = next(i for i, s in enumerate(states) if s["engaged"])
    return np.array([s["tip"]["p_eye_mm"] for s in states[start:]])


def _run_teleop(
    log_dir: Path, name: str, bridge_args: list[str], record: Path | None
) -> tuple[np.ndarray, list[bytes], Proc, dict[str, Any], State]:
    # A bridge starved of CPU for > 20 ms makes the server HOLD and re-anchor (the hand's
    # motion during the gap is dropped: by design), or disengage after 250 ms, while its
    # replay fills the same gap by zero-order hold. Holding only after 0.9 s makes both runs
    # see the same input (this test is about recording, not about the watchdog).
    server = Server(
        log_dir,
        name,
        *("--set", "teleop.watchdog.hold_after_s=0.9"),
        *("--set", "teleop.watchdog.disengage_after_s=1.0"),
        *("--recordings", str(log_dir)),
    )
    try:
        c = server.c
        # Deep in the eye, small scale, no speed cap: no goal shaping bends the path (the lens
        # keep-out, the retina margin, the speed limit), so the tip follows the hand.
        reply = c.cmd("max_speed", {"max_speed_mm_s": 50})
        assert reply["ok"], reply
        assert c.cmd("scale", {"scale": 0.05})["ok"]
        assert c.cmd("goal", {"p_eye_mm": [0.0, 0.0, -8.0]})["ok"]
        c.wait_settled(timeout_s=10.0)
        if record is not None:
            reply = c.cmd("record/start", {"path": record.name})
            assert reply == {"ok": True, "path": str(record)}, reply
        assert c.cmd("mode", {"mode": "omni"})["ok"]
        with c.lock:
            c.poses = []
        t0 = time.monotonic()
        bridge = server.bridge(f"{name}_bridge", "--connect", c.endpoint, *bridge_args)
        try:
            assert bridge.wait(20.0) == 0, bridge.stderr_tail()
        finally:
            bridge.stop()
        c.wait_settled(timeout_s=10.0)
        if record is not None:
            reply = c.cmd("record/stop")
            assert reply["ok"] and reply["path"] == str(record), reply
            assert reply["written"] > 0 and reply["dropped"] == 0, reply
        with c.lock:
            poses, c.poses = c.poses or [], None
        states = [s for _, s in c.since(t0)]
        return _path(states), poses, bridge, c.bus_stats(), states[-1]
    finally:
        server.close()


FILE_LIMIT_BYTES = 96 * 1024
"""The files a disk-full server may write (its logs stay far below)."""


def test_a_recording_whose_writes_fail_stops_and_says_why(tmp_path: Path) -> None:
    """A real server whose files may not grow past 96 KB (RLIMIT_FSIZE: each write past it
    fails with EFBIG, as on a full disk): the recording stops by itself, the state says why,
    the server keeps ticking, and the next record/start clears the reason. Before, the
    writer thread died, every later message queued for ever, and the state still showed
    the recording."""
    limited = (
        "-c",
        "import resource, runpy, sys; "
        f"resource.setrlimit(resource.RLIMIT_FSIZE, ({FILE_LIMIT_BYTES}, {FILE_LIMIT_BYTES})); "
        "sys.argv[0] = 'server'; runpy.run_module('server', run_name='__main__')",
    )
    server = Server(tmp_path, "full", "--recordings", str(tmp_path), launch=limited)
    try:
        c = server.c
        reply = c.cmd("record/start", {"path": "full.mcap"})
        assert reply["ok"], reply
        _, s = c.wait_state(lambda s: s["recording_error"] is not None, 60.0)
        error = s["recording_error"]
        assert s["recording"] is None and "full.mcap stopped: OSError" in error, error
        assert "File too large" in error and "messages written" in error, error
        tick = s["tick"]
        c.wait_state(lambda s: s["tick"] > tick + 500, 10.0)  # Still ticking.
        assert c.cmd("record/stop")["ok"] is False  # It stopped by itself.
        assert c.cmd("record/start", {"path": "again.mcap"})["ok"]
        _, s = c.wait_state(lambda s: s["recording"] is not None, 5.0)
        assert s["recording_error"] is None and s["recording"].endswith("again.mcap")
        assert (tmp_path / "full.mcap").stat().st_size <= FILE_LIMIT_BYTES
        assert server.proc.alive(), server.proc.stderr_tail()
        assert "Traceback" not in (tmp_path / "full.err").read_text(errors="replace")
    finally:
        server.close()


def _record_and_replay(run_dir: Path) -> dict[str, Any]:
    from mcap.reader import make_reader

    rec = run_dir / "session.mcap"
    path_a, _, bridge_a, stats_a, last_a = _run_teleop(
        run_dir, "record", [*SIM_CIRCLE, "--duration", "4"], rec
    )
    counts: dict[str, int] = {}
    recorded: list[list[float]] = []
    state_ticks: list[int] = []
    with rec.open("rb") as f:
        for _, channel, message in make_reader(f).iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic == "/sher/omni/pose":
                recorded.append(json.loads(message.data)["p_m"])
            elif channel.topic == "/sher/state":
                state_ticks.append(json.loads(message.data)["tick"])
    path_b, replayed, bridge_b, *_ = _run_teleop(
        run_dir, "replay", ["--device", "replay", "--file", str(rec)], None
    )
    stats = [b.lines("stats")[-1] for b in (bridge_a, bridge_b)]
    return {
        "path_a": path_a,
        "path_b": path_b,
        "counts": counts,
        "recorded": recorded,
        "state_ticks": state_ticks,
        "replayed": replayed,
        "sent": stats[0]["poses_sent"],
        "bus_a": stats_a,
        "input_a": last_a["input"],
        "stall_ms": [round(st["max_lateness_ms"]) for st in stats],
    }


def test_record_then_replay_reproduces_the_tip_path(tmp_path: Path) -> None:
    # A bridge process starved of CPU skips the ticks it missed: its stream jumps along a
    # chord of the circle, a different one in each run (and past the server's hold
    # threshold, the server holds and re-anchors, or disengages, by design). Such a stall
    # (in the bridges' own stats) comes from the machine's load, not from the code under
    # test: try again, within a time budget.
    t0 = time.monotonic()
    for attempt in (1, 2, 3):
        run_dir = tmp_path / f"attempt{attempt}"
        run_dir.mkdir()
        r = _record_and_replay(run_dir)
        if max(r["stall_ms"]) < 150 or time.monotonic() - t0 > 30.0:
            break
        print(f"\nattempt {attempt}: a bridge stalled {r['stall_ms']} ms (machine load)")

    counts, recorded, sent, bus_a = r["counts"], r["recorded"], r["sent"], r["bus_a"]
    print(f"\nbridge sent {sent} poses; bus {bus_a}; input {r['input_a']}")
    # Every accepted pose is recorded (the bridge had exited before record/stop).
    assert counts.get("/sher/omni/pose", 0) == bus_a["poses_accepted"], (counts, bus_a)
    assert bus_a["poses_received"] >= 0.5 * sent  # DROP may shed some under load
    # Every state published while recording (one each 10 ticks, loop.snapshot_every) is in
    # the file: the count follows the ticks the loop ran (about 4,000 on a quiet machine,
    # under 1,000 on a loaded one), not the wall time.
    ticks = r["state_ticks"]
    assert len(ticks) > 20 and len(ticks) >= 0.9 * (ticks[-1] - ticks[0]) / 10, len(ticks)

    # The replay bridge publishes the recorded positions in order, from the first to (nearly)
    # the last: a zero-order hold of the recording (a stalled tick skips a few records).
    index: dict[tuple[float, ...], int] = {}
    for i, p in enumerate(recorded):
        index.setdefault(tuple(p), i)
    replayed_i = [index.get(tuple(json.loads(p)["p_m"]), -1) for p in r["replayed"]]
    assert replayed_i and min(replayed_i) >= 0, "the replay published a position not recorded"
    assert replayed_i == sorted(replayed_i)
    assert replayed_i[0] <= 5 and replayed_i[-1] >= 0.9 * len(recorded), (
        replayed_i[:3],
        replayed_i[-3:],
    )

    # The tip paths. The input stream is the same, but the server's tremor filter, goal
    # shaping and IK advance per tick, and on a loaded 2-core machine the loop runs at
    # 250-800 Hz instead of 1 kHz, unevenly, differently in each run. The tip's lag behind the
    # hand (hence where it stops when the stream ends), and the hand position the mapping
    # anchors at when the loop first sees the clutch released, then differ by a few percent
    # of the path. Measured here, at load averages of 5-11 from other work: shape deviation
    # 35-770 µm (p95), length 1-15 %, end point 1-10 % of the path. A broken replay (no
    # clutch, wrong timing, a mirrored axis) is off by 50-100 % or more.
    path_a, path_b = r["path_a"], r["path_b"]
    length_a, length_b = _length(path_a), _length(path_b)
    end_mm = float(np.linalg.norm(path_a[-1] - path_b[-1]))
    print(
        f"recorded {counts}; tip path A {length_a:.3f} mm, B {length_b:.3f} mm; end points "
        f"{end_mm * 1e3:.1f} µm apart; bridge stalls {r['stall_ms']} ms"
    )
    assert length_a > 1.5  # the sim circle's descent and opening after the clutch (~2.2 mm)
    assert abs(length_b - length_a) / length_a < 0.2
    assert end_mm < 0.15 * length_a
    shape = _shape_deviation(path_a, path_b)
    p95 = float(np.percentile(shape, 95))
    print(f"shape deviation p95 {p95 * 1e3:.1f} µm, max {shape.max() * 1e3:.1f} µm")
    assert p95 < 0.15 * length_a


def _length(path: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())


def _resample(path: np.ndarray, step_mm: float) -> np.ndarray:
    """Points every step_mm along the path (dwell removed)."""
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    grid = np.arange(0.0, s[-1], step_mm)
    return np.stack([np.interp(grid, s, path[:, k]) for k in range(3)], axis=1)


def _shape_deviation(a: np.ndarray, b: np.ndarray, step_mm: float = 0.01) -> np.ndarray:
    """Distances from each path's common part (both minus 0.2 mm at the end) to the other."""
    ra, rb = _resample(a, step_mm), _resample(b, step_mm)
    n = max(1, int((min(_length(a), _length(b)) - 0.2) / step_mm))
    d_ba = np.linalg.norm(rb[:n, None] - ra[None], axis=2).min(axis=1)
    d_ab = np.linalg.norm(ra[:n, None] - rb[None], axis=2).min(axis=1)
    return np.concatenate([d_ba, d_ab])
