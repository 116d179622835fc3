"""Hostile input against the live stack: poses, commands, path files and force payloads.

1. ``python -m server`` in omni mode, engaged by the sim bridge holding the stylus still
   (``--motion hold``, its scripted clutch click). A bad pose that got through would move
   the tool; ``motion_mm_max`` is how far the tip moved.
2. ``--poses`` hostile pose payloads (default 100,000) interleaved with the good stream:
   malformed and non-UTF-8 bytes, deep nesting, 1 kB+ payloads, 400-digit integers, NaN and
   infinity, wrong types, missing and extra fields, wrong versions, non-unit quaternions,
   positions outside the workspace, replayed sequence numbers, jumps. Every one is built to
   be refused. ``uncounted`` = poses the server drained but neither accepted nor counted
   as refused (a refusal of the locked stream, or a foreign payload of any other) nor as
   shed (drained, older than the newest 64 of their tick: ``poses_shed``), plus hostile
   poses it accepted, plus poses sent but never drained (``not_received``) that the server
   did not count: it counts the locked bridge's by their seq gaps (``input.missed``, less
   the device ticks the bridge skipped and the poses it shed); any other lost is
   ``shed_uncounted``: shed by Zenoh's ring of 1024 itself, which zenoh-python does not
   count (``pose_drain_capped``: ticks that left poses in the ring). The hostile publisher
   here uses BLOCK, so none of its poses is lost on this side; the counts are cut at the
   server's ``pose_seq`` of each stats reply.
3. ``--commands`` hostile queries (default 10,000) on ``sher/cmd/<name>``: unknown names,
   bad types and ranges, huge integers, deep nesting, 1 MB payloads, non-UTF-8, and
   ``trajectory/start`` with hostile path files (nested ``[``, 400-digit numbers, a FIFO,
   a 9 MB file, 20,001 points, NaN, a directory, a symlink to ``/dev/zero``). Each must be
   answered ``ok: false``; a query with no reply is counted in ``unanswered``. Not on
   ``estop``, which is never refused for its arguments (docs/protocol.md).
4. ``--flood-seconds`` (default 8) of a saturating flood: another process puts 1 kB poses
   as fast as it can (DROP), ~20 times what the server validates (64 a tick): whether the
   bridge's poses still get in (``input_ok_pct``, ``engaged_pct``), the loop keeps its rate,
   a third client's commands are answered (``other_client_cmd_ms_*``), and every pose
   drained is counted (``uncounted``; a flood outruns the 256 poses a tick drains, and
   Zenoh's ring sheds the rest, uncounted, by design: see docs/architecture.md, "The pose
   channel is a ring").
5. ``--forces`` hostile force payloads (default 2,000) to a live sim bridge (its own key
   prefix, connected to this script): the bridge must count each in ``force_rejected`` and
   stay up.

The server loop runs under SCHED_FIFO (``--rt-priority``, default 10, as ``bench/realtime.py``
runs it), and so does the engaged bridge's device loop, as a real-time run should (the
realtime bench leaves its bridge normal). ``--rt-priority 0`` runs both under normal
scheduling, where other processes on a busy machine preempt the tick for tens of
milliseconds; ``rt_sched`` says what the server got.

``crashes`` counts processes that died; ``loop_stalls_ms_max`` is the longest control tick
during the run (the server's own histogram, bins of 0.01 ms up to 50 ms, wall time), and
``loop_stalls_cpu_ms_max`` / ``loop_stalls_wait_ms_max`` the largest tick thread CPU time and
time runnable but off the CPU (preempted); ``slowest_tick`` breaks the slowest tick down
(CPU, waiting for a core, blocked, per stage: ``blocked`` is time neither running nor
runnable, e.g. on the GIL; CPU spread over every stage with no wait is the host taking the
vCPU away, steal time, which the guest counts as the thread's CPU); ``machine`` is
``bench/floor.py`` run first for ``--floor-seconds`` (30), alone: how long a bare paced loop's
fixed 0.4 ms of work takes at worst on this machine, the floor under ``loop_stalls_ms_max``;
``rss_growth_mb`` the server's RSS after minus before, measured after a warm-up flood
(``--warmup`` poses and a few commands; ``rss_warmup_mb`` is what that first flood added,
a high-water mark of buffers and code pages, not a leak). The last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import zenoh
from floor import machine_floor
from stack import Proc, States, bridge_cmd, free_port, query, rss_mb, server_argv, session

from server.loop.stats import Histogram
from server.protocol import encode_pose, is_session
from server.protocol.commands import REGISTRY, CommandError, parse_args, parse_command

BIG = "9" * 400


def good_pose(
    seq: int, clutch: bool = False, force_seq: int | None = None, session: str | None = None
) -> dict[str, Any]:
    return json.loads(
        encode_pose(
            seq=seq,
            t_ns=time.monotonic_ns(),
            p_m=[0.0, 0.0, 0.0],
            q_wxyz=[1.0, 0.0, 0.0, 0.0],
            clutch=clutch,
            grip=False,
            force_seq=force_seq,
            session=session,
        )
    )


def hostile_pose(rng: random.Random, seq_now: int, session: str | None = None) -> bytes:
    """One pose payload the server must refuse (``seq_now``: the good stream's newest). Half
    copy the live bridge's ``session`` (an attacker who reads the stream: the validator must
    refuse them), half are session-less (foreign to the locked stream)."""
    copied = session if session is not None and rng.random() < 0.5 else None
    g = good_pose(seq_now + rng.randint(1, 3), session=copied)
    kind = rng.randrange(16)
    if kind == 0:
        return bytes(rng.getrandbits(8) for _ in range(rng.randint(0, 200)))
    if kind == 1:
        return b"[" * rng.choice([10, 1000, 100_000])
    if kind == 2:
        return json.dumps({**g, "pad": "x" * rng.randint(1100, 5000)}).encode()
    if kind == 3:
        key = rng.choice(["seq", "t_ns", "v"])
        return json.dumps(g).replace(f'"{key}": {g[key]}', f'"{key}": {BIG}').encode()
    if kind == 4:
        g["p_m"][rng.randrange(3)] = rng.choice([float("nan"), float("inf"), -float("inf")])
        return json.dumps(g).encode()
    if kind == 5:
        g["p_m"][rng.randrange(3)] = float(BIG[:310] + "e0") if rng.random() < 0.5 else 1e999
        return json.dumps(g).encode()
    if kind == 6:
        key = rng.choice(list(g))
        g[key] = rng.choice([None, "x", [], {}, True, 1.5, [1, 2]])
        if key == "force_seq" and g[key] is None:
            g[key] = "x"
        return json.dumps(g).encode()
    if kind == 7:
        del g[rng.choice([k for k in g if k != "force_seq"])]
        return json.dumps(g).encode()
    if kind == 8:
        g[rng.choice(["extra", "__proto__", "P_m"])] = 1
        return json.dumps(g).encode()
    if kind == 9:
        g["v"] = rng.choice([0, 4, -1, 2**70, "1", True])
        return json.dumps(g).encode()
    if kind == 10:
        g["q_wxyz"] = [rng.uniform(1.1, 5), 0.0, 0.0, 0.0]
        return json.dumps(g).encode()
    if kind == 11:
        g["p_m"] = [rng.choice([-1, 1]) * rng.uniform(0.11, 1e6), 0.0, 0.0]
        return json.dumps(g).encode()
    if kind == 12:
        # Replays of old sequence numbers: older than the server's ring (64) and any lag of
        # its view behind this client's, so they are replays for the server too (a seq just
        # below this client's newest can still be ahead of a lagging server: a new pose).
        g["seq"] = rng.choice([0, max(0, seq_now - rng.randint(300, 1000))])
        g["p_m"] = [0.001, 0.0, 0.0]
        return json.dumps(g).encode()
    if kind == 13:
        g["seq"] = seq_now + 1
        g["p_m"] = [rng.choice([-1, 1]) * 0.06, 0.0, 0.0]  # 60 mm in one sample
        return json.dumps(g).encode()
    if kind == 14:
        g["buttons"] = rng.choice([{"clutch": 1, "grip": 0}, {"clutch": True}, [], None])
        return json.dumps(g).encode()
    return b'{"v":2,"seq":' + b"1" * rng.randint(20, 5000) + b"}"


def hostile_path_files(tmp: Path) -> list[str]:
    files: dict[str, bytes | None] = {
        "nested.json": b"[" * 100_000,
        "bigint.json": ('{"points":[{"p_eye_mm":[' + BIG + ',0,0],"dir":[0,0,-1]}]}').encode(),
        "nan.json": b'{"points":[{"p_eye_mm":[NaN,0,0],"dir":[0,0,-1]}]}',
        "empty.json": b"",
        "notutf8.json": b"\xff\xfe{\x00",
        "many.json": json.dumps(
            {"points": [{"p_eye_mm": [0, 0, -2], "dir": [0, 0, -1]}] * 20_001}
        ).encode(),
        "zero_dir.json": b'{"points":[{"p_eye_mm":[0,0,-2],"dir":[0,0,0]}]}',
        "huge.json": None,
    }
    out = []
    for name, data in files.items():
        p = tmp / name
        if data is None:
            with open(p, "wb") as f:
                f.write(b'{"points":[' + b" " * (9 << 20) + b"]}")
        else:
            p.write_bytes(data)
        out.append(name)
    os.mkfifo(tmp / "fifo.json")
    (tmp / "dir.json").mkdir()
    (tmp / "zero.json").symlink_to("/dev/zero")
    out += ["fifo.json", "dir.json", "zero.json", "missing.json"]
    # Names outside the directory: refused before any file is touched.
    return [*out, "../x.json", "/etc/passwd.json", "a/../../x.json", str(tmp / "nan.json")]


def hostile_command(rng: random.Random, paths: list[str]) -> tuple[str, bytes]:
    # Not the E-STOP: it is never refused for its arguments (it stops, drops what does not
    # fit and counts it in ``args_dropped``; tests/test_server_zenoh.py checks that).
    names = sorted(name for name, spec in REGISTRY.items() if not spec.fail_safe)
    kind = rng.randrange(10)
    if kind == 0:
        return rng.choice(["nope", "MODE", "mode/x", "a" * 300, "trajectory"]), b"{}"
    if kind == 1:
        return rng.choice(names), bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 100)))
    if kind == 2:
        return rng.choice(names), b"[" * rng.choice([100, 100_000])
    if kind == 3:
        return rng.choice(names), b'{"x":"' + b"a" * rng.choice([1 << 20, 50_000]) + b'"}'
    if kind == 4:
        return "max_speed", json.dumps({"max_speed_mm_s": int(BIG)}).encode()
    if kind == 5:
        return "goal", ('{"p_eye_mm":[' + BIG + ",0,0]}").encode()
    if kind == 6:
        return "trajectory/start", json.dumps({"path": rng.choice(paths)}).encode()
    if kind == 7:
        return "scale", json.dumps({"scale": rng.choice([-1, 0, 1e9, "x", None, [1]])}).encode()
    if kind == 8:
        name = rng.choice(names)
        return name, json.dumps({"bogus": 1, **{k: {} for k in REGISTRY[name].args}}).encode()
    return "mode", json.dumps({"mode": rng.choice(["", "fly", 3, None, ["omni"]])}).encode()


def must_fail(name: str, payload: bytes) -> bool:
    """The command is refused by the schema already (else it is a path file: refused by
    its file check, which the server runs)."""
    try:
        args = parse_command(name, parse_args(payload))
    except CommandError:
        return True
    return name == "trajectory/start" and args.get("path") is not None


def hostile_force(rng: random.Random) -> bytes:
    kind = rng.randrange(8)
    if kind == 0:
        return ('{"v":1,"seq":' + BIG + ',"f_N":[0,0,0],"engaged":true}').encode()
    if kind == 1:
        return ('{"v":1,"seq":1,"f_N":[' + BIG + ',0,0],"engaged":true}').encode()
    if kind == 2:
        return b"[" * rng.choice([100, 100_000])
    if kind == 3:
        return bytes(rng.getrandbits(8) for _ in range(rng.randint(0, 100)))
    if kind == 4:
        return b'{"v":1,"seq":1,"f_N":[NaN,0,0],"engaged":true}'
    if kind == 5:
        return b'{"v":1,"seq":1,"f_N":[1e999,0,0],"engaged":true}'
    if kind == 6:
        return json.dumps({"v": 1, "seq": 1, "f_N": [0, 0], "engaged": 1}).encode()
    return json.dumps(
        {"v": 2, "seq": -5, "f_N": [0, 0, 0], "engaged": True, "x": "y" * 2000}
    ).encode()


class SeqTracker:
    """The live bridge's newest pose seq (hostile jumps and replays are built around it) and
    every seq it sent. The hostile publishers send to remote peers only, so this
    session's own subscriber sees the bridge's poses alone."""

    def __init__(self, z: Any) -> None:
        self.seq = 0
        self.session: str | None = None
        self.seqs: list[int] = []
        """Every seq seen, in order (``sent_upto``)."""
        self._sub = z.declare_subscriber("sher/omni/pose", self._on)

    def sent_upto(self, seq: int | None) -> int:
        """How many poses the bridge sent up to its ``seq`` (the server's stats cut)."""
        if seq is None:
            return 0
        return sum(1 for s in self.seqs if s <= seq)

    def _on(self, sample: Any) -> None:
        try:
            pose = json.loads(sample.payload.to_bytes())
            self.seq = max(self.seq, int(pose["seq"]))
            self.seqs.append(int(pose["seq"]))
            if is_session(pose.get("session")) and pose.get("v") == 3:  # Not our own junk.
                self.session = pose["session"]
        except Exception:
            pass


def hostile_publisher(z: Any) -> Any:
    """BLOCK: every hostile pose reaches the server's process (DROP may shed some in this
    one when its link is congested), so each is the server's to count."""
    return z.declare_publisher(
        "sher/omni/pose",
        allowed_destination=zenoh.Locality.REMOTE,
        congestion_control=zenoh.CongestionControl.BLOCK,
    )


def tick_max_ms(
    s0: dict[str, Any], s1: dict[str, Any], key: str = "tick_ms_hist"
) -> tuple[float, float]:
    """The largest and the p99 of histogram ``key`` between two stats replies (ms)."""
    bw = s1["hist_bin_ms"]
    d = {k: v - s0.get(key, {}).get(k, 0) for k, v in s1.get(key, {}).items()}
    d = {k: v for k, v in d.items() if v > 0}
    top = max((int(k) for k in d), default=0)
    (p99,) = Histogram.percentiles(d, (99,), bw)
    return (top + 1) * bw, p99


def stalls(s0: dict[str, Any], s1: dict[str, Any]) -> dict[str, float]:
    """Largest tick and input drain between two stats replies, wall and thread CPU (ms): the
    wall time includes waits for a core on a loaded machine, the CPU time is the work;
    ``tick_wait_ms`` is the time a tick was runnable but off the CPU (the kernel's
    ``run_delay`` of the loop's thread: preempted by another process)."""
    return {
        f"{name}_max": round(tick_max_ms(s0, s1, f"{name}_hist")[0], 2)
        for name in ("tick_ms", "tick_cpu_ms", "tick_wait_ms", "poll_ms", "poll_cpu_ms", "gc_ms")
    }


def slow_ticks(st: dict[str, Any], t0: float, t1: float) -> list[dict[str, Any]]:
    """The server's slow ticks (over ``SLOW_TICK_MS`` wall) that ended in [t0, t1], slowest
    first: each with its CPU, runnable-but-waiting and blocked parts and its stages."""
    ticks = [s for s in st.get("slow_ticks", []) if t0 <= s["t_mono"] <= t1]
    return sorted(ticks, key=lambda s: -s["wall_ms"])


FLOODER = """
import sys, time, zenoh
sys.path.insert(0, "bench")
from stack import session
z = session(sys.argv[1])
pub = z.declare_publisher("sher/omni/pose", congestion_control=zenoh.CongestionControl.DROP)
time.sleep(1.0)
print("go", flush=True)
junk = b'{"v":3,"seq":1,"p_m":[' + b"1," * 500 + b"1]}"
n, end = 0, time.monotonic() + float(sys.argv[2])
while time.monotonic() < end:
    pub.put(junk)
    n += 1
print("sent", n, flush=True)
"""
"""A flooder: 1 kB poses as fast as one Python thread puts them (DROP, as a careless or
hostile client would)."""


def flood(z: Any, states: States, endpoint: str, seconds: float, log_dir: Path) -> dict[str, Any]:
    """A saturating flood of poses from a process of its own (far beyond the 64 a tick the
    server validates) while the bridge streams: whether the operator's stream still gets
    through (the input stays ``ok``), the loop keeps its rate, and another client's commands
    are answered; every pose the server drained counted."""
    st0 = query(z, "sher/bus/stats")
    s0 = states.newest()
    assert s0 is not None
    flooder = Proc([sys.executable, "-c", FLOODER, endpoint, str(seconds)], log_dir / "flood.log")
    deadline = time.monotonic() + 30.0
    while not any(line == "go" for _, line in flooder.lines) and time.monotonic() < deadline:
        time.sleep(0.01)
    t0 = time.monotonic()
    latencies: list[float] = []
    unanswered = 0
    while time.monotonic() < t0 + seconds:
        t = time.perf_counter()
        replies = [r for r in z.get("sher/cmd/mode", payload=b'{"mode":"x"}', timeout=5.0) if r.ok]
        latencies.append((time.perf_counter() - t) * 1e3)
        unanswered += not replies
        time.sleep(0.05)
    t1 = time.monotonic()
    flooder.proc.wait(timeout=30.0)
    time.sleep(0.5)
    st1 = query(z, "sher/bus/stats")
    s1 = states.newest()
    assert s1 is not None
    during = [s for a, s in states.since(t0) if a <= t1]
    sent = next((int(line.split()[1]) for _, line in flooder.lines if line.startswith("sent")), 0)
    received = st1["poses_received"] - st0["poses_received"]
    accepted = st1["poses_accepted"] - st0["poses_accepted"]
    refused = (s1.input.rejected - s0.input.rejected) + (s1.input.foreign - s0.input.foreign)
    shed = st1["poses_shed"] - st0["poses_shed"]
    return {
        "seconds": seconds,
        "sent": sent,
        "received": received,
        "shed": shed,
        "uncounted": received - accepted - refused - shed,
        "poses_drained_max": st1["poses_drained_max"],
        "pose_drain_capped": st1["pose_drain_capped"] - st0["pose_drain_capped"],
        "input_ok_pct": round(100 * sum(s.input.state == "ok" for s in during) / len(during), 1),
        "engaged_pct": round(100 * sum(s.engaged for s in during) / len(during), 1),
        # The loop's rate is over one-second windows: the first 1.2 s of states (100 Hz) hold
        # windows from before the flood.
        "rate_hz_min": round(min(s.loop.rate_hz for s in during[120:] or during), 1),
        "deadline_misses": st1.get("deadline_misses", 0) - st0.get("deadline_misses", 0),
        "ticks": st1["tick"] - st0["tick"],
        "other_client_cmd_ms_p50": round(float(np.percentile(latencies, 50)), 1),
        "other_client_cmd_ms_max": round(max(latencies), 1),
        "other_client_unanswered": unanswered,
        "tick_ms_max": stalls(st0, st1)["tick_ms_max"],
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--poses", type=int, default=100_000)
    ap.add_argument("--commands", type=int, default=10_000)
    ap.add_argument("--forces", type=int, default=2_000)
    ap.add_argument("--seed", type=int, default=12)
    ap.add_argument("--warmup", type=int, default=20_000, help="hostile poses before measuring")
    ap.add_argument("--log-dir", default="artifacts/bench-fuzz")
    ap.add_argument(
        "--rt-priority",
        type=int,
        default=10,
        help="SCHED_FIFO priority of the server loop (loop.rt_priority) and of the engaged "
        "bridge's device loop, as for a real-time run (0, the default configuration: normal "
        "scheduling, so other processes preempt them)",
    )
    ap.add_argument(
        "--flood-seconds",
        type=float,
        default=8.0,
        help="a saturating pose flood from another process this long (0: none)",
    )
    ap.add_argument(
        "--floor-seconds",
        type=float,
        default=30.0,
        help="first run the bare loop of bench/floor.py this long (0: not at all)",
    )
    args = ap.parse_args()
    # The machine's own stalls, alone on it, before anything starts: the floor of
    # loop_stalls_ms_max (the hypervisor taking the vCPU, not the server's work).
    machine = (
        machine_floor(args.floor_seconds, rt_priority=args.rt_priority)
        if args.floor_seconds > 0
        else None
    )
    rng = random.Random(args.seed)
    log_dir = Path(args.log_dir)
    log_dir.mkdir(parents=True, exist_ok=True)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    own = f"tcp/127.0.0.1:{free_port()}"
    # The hostile path files live in the server's one path directory (names relative to it).
    tmp = Path(tempfile.mkdtemp(prefix="sher-fuzz-"))
    paths = hostile_path_files(tmp)
    files = ("--paths", str(tmp), "--recordings", str(tmp / "recordings"))
    files += ("--set", f"loop.rt_priority={args.rt_priority}")
    server = Proc(server_argv(endpoint, *files), log_dir / "server.log")
    z = session(endpoint, listen=own)
    states = States(z)
    bridge: Proc | None = None
    hand: Proc | None = None
    out: dict[str, Any] = {}
    try:
        deadline = time.monotonic() + 90
        while states.newest() is None:
            if time.monotonic() > deadline or not server.alive():
                raise RuntimeError("server did not start")
            time.sleep(0.05)
        assert query(z, "sher/cmd/mode", {"mode": "omni"})["ok"]
        hand = Proc(
            bridge_cmd(
                endpoint,
                "--stats-period",
                "0.2",
                *(("--rt-priority", str(args.rt_priority)) if args.rt_priority else ()),
                motion="hold",
            ),
            log_dir / "hand.log",
        )
        good = SeqTracker(z)
        states.wait(lambda s: s.engaged, 30.0)
        time.sleep(1.5)  # settle
        # Warm-up: the first flood pages in code and sizes Zenoh's and the allocator's buffers
        # once (a high-water mark, ~30 MB here, that a second flood does not add to); the
        # growth that counts (a leak) is measured after it.
        rss_start = rss_mb(server.pid)
        warm = hostile_publisher(z)
        for k in range(args.warmup):
            warm.put(hostile_pose(rng, good.seq))
            if k % 20 == 19:
                time.sleep(0.001)
        for h in [
            z.get(f"sher/cmd/{name}", payload=payload, timeout=10.0)
            for name, payload in (hostile_command(rng, paths) for _ in range(args.warmup // 200))
        ]:
            list(h)
        time.sleep(1.0)
        tip0 = states.newest().tip.p_eye_mm  # type: ignore[union-attr]
        t_start = time.monotonic()
        rss0 = rss_mb(server.pid)
        st0 = query(z, "sher/bus/stats")
        rej0 = states.newest().input.rejected  # type: ignore[union-attr]
        foreign0 = states.newest().input.foreign  # type: ignore[union-attr]
        missed0 = states.newest().input.missed  # type: ignore[union-attr]
        skipped0 = hand.status()[-1][1]["skipped_ticks"]
        good_count0 = good.sent_upto(st0["pose_seq"])  # The bridge's, up to the stats cut.

        # --- poses ---------------------------------------------------------------------
        pub = hostile_publisher(z)
        t_poses = time.perf_counter()
        for k in range(args.poses):
            pub.put(hostile_pose(rng, good.seq, good.session))
            if k % 20 == 19:
                lag = t_poses + (k + 1) / 20_000 - time.perf_counter()  # 20,000 per second
                if lag > 0:
                    time.sleep(lag)
        time.sleep(1.0)
        st1 = query(z, "sher/bus/stats")
        t_st1 = time.monotonic()
        good_sent = good.sent_upto(st1["pose_seq"])
        time.sleep(0.02)  # A state after the stats reply.
        s1 = states.newest()
        assert s1 is not None
        skipped = hand.status()[-1][1]["skipped_ticks"] - skipped0
        received = st1["poses_received"] - st0["poses_received"]
        accepted = st1["poses_accepted"] - st0["poses_accepted"]
        # Session-less or unreadable payloads while the bridge's v3 session is locked are
        # foreign: counted apart, never validated (docs/protocol.md, "One input stream").
        foreign = s1.input.foreign - foreign0
        rejected = s1.input.rejected - rej0 + foreign
        good_in_window = good_sent - good_count0  # the bridge's poses in the window
        not_received = args.poses + good_sent - good_count0 - received
        # The bridge's poses the server counted as missed (its seq gaps), less the device
        # ticks the bridge skipped (never sent, so not in not_received).
        missed = max(0, s1.input.missed - missed0 - skipped)
        # Drained, not validated: older than the newest 64 of their tick (counted).
        shed = st1["poses_shed"] - st0["poses_shed"]
        out["poses"] = {
            "sent": args.poses,
            "received": received,
            "accepted": accepted,
            "rejected": rejected,
            "foreign": foreign,
            "shed": shed,
            "uncounted": received - accepted - rejected - shed,
            # Sent (hostile and the bridge's) but never drained: shed by Zenoh (a full ring
            # drops its oldest) before the server could count them.
            "not_received": not_received,
            "missed_counted": missed,
            "bridge_skipped_ticks": skipped,
            # The bridge's missed poses include those the server shed (drained, so not in
            # not_received): at most ``shed`` of them, so only the rest may cover not_received.
            "shed_uncounted": max(0, not_received - max(0, missed - shed)),
            "pose_drain_capped": st1["pose_drain_capped"] - st0["pose_drain_capped"],
            "poses_drained_max": st1["poses_drained_max"],
            "hostile_accepted": max(0, accepted - good_in_window),
            "engaged_after": s1.engaged,
            **stalls(st0, st1),
            "slowest_tick": next(iter(slow_ticks(st1, t_start, t_st1)), None),
            "rss_growth_mb": round(rss_mb(server.pid) - rss0, 1),
        }
        rss1 = rss_mb(server.pid)

        # --- commands --------------------------------------------------------------------
        answered = refused = accepted_cmd = unanswered = generated = 0
        batch: list[Any] = []

        def collect(handlers: list[Any]) -> None:
            nonlocal answered, refused, accepted_cmd, unanswered
            for h in handlers:
                got = False
                for reply in h:
                    if reply.ok is not None:
                        got = True
                        r = json.loads(reply.ok.payload.to_bytes())
                        refused += r.get("ok") is False
                        accepted_cmd += r.get("ok") is True
                answered += got
                unanswered += not got

        while generated < args.commands:
            name, payload = hostile_command(rng, paths)
            if not must_fail(name, payload):
                continue
            generated += 1
            batch.append(z.get(f"sher/cmd/{name}", payload=payload, timeout=10.0))
            if len(batch) >= 24:
                collect(batch)
                batch = []
        collect(batch)
        commands: dict[str, float] = {
            "sent": generated,
            "answered": answered,
            "refused": refused,
            "accepted": accepted_cmd,
            "unanswered": unanswered,
            "path_files": len(paths),
        }
        out["commands"] = commands
        st2 = query(z, "sher/bus/stats")
        t_st2 = time.monotonic()
        commands.update(stalls(st1, st2))
        commands["rss_growth_mb"] = round(rss_mb(server.pid) - rss1, 1)
        s2 = states.newest()
        assert s2 is not None

        # --- a saturating flood from another process ---------------------------------------
        if args.flood_seconds > 0:
            out["flood"] = flood(z, states, endpoint, args.flood_seconds, log_dir)

        # --- forces to a live bridge ---------------------------------------------------------
        bridge = Proc(
            bridge_cmd(own, "--prefix", "fuzz", "--stats-period", "0.2", motion="hold"),
            log_dir / "bridge.log",
        )
        bridge.wait_status(lambda s: s["poses_sent"] > 100, 60.0)
        # BLOCK: every payload reaches the bridge (DROP would shed some in this process).
        fpub = z.declare_publisher(
            "fuzz/omni/force", congestion_control=zenoh.CongestionControl.BLOCK
        )
        for k in range(args.forces):
            fpub.put(hostile_force(rng))
            if k % 2 == 1:
                time.sleep(0.001)
        try:
            _, fs = bridge.wait_status(
                lambda s: s["force_rejected"] + s["force_dropped"] >= args.forces, 10.0
            )
        except TimeoutError:
            fs = bridge.status()[-1][1]
        time.sleep(0.5)
        out["forces"] = {
            "sent": args.forces,
            "rejected": fs["force_rejected"],
            "dropped_unread": fs["force_dropped"],
            "received_valid": fs["force_received"],
            "bridge_alive": bridge.alive(),
        }

        # --- totals ------------------------------------------------------------------------
        states_run = states.since(t_start)
        motion = max(
            sum((a - b) ** 2 for a, b in zip(s.tip.p_eye_mm, tip0, strict=True)) ** 0.5
            for _, s in states_run
        )
        stall_max, stall_p99 = tick_max_ms(st0, st2)
        crashes = (not server.alive()) + (not bridge.alive()) + (not hand.alive())
        inputs = args.poses + generated + args.forces
        forces_counted = fs["force_rejected"] + fs["force_dropped"] + fs["force_received"]
        uncounted = (
            max(0, out["poses"]["uncounted"])
            + out["poses"]["shed_uncounted"]
            + out["poses"]["hostile_accepted"]
            + unanswered
            + accepted_cmd
            + max(0, args.forces - forces_counted)
            + fs["force_received"]
            + abs(out.get("flood", {}).get("uncounted", 0))
        )
        slow = slow_ticks(st2, t_start, t_st2)
        result = {
            "inputs": inputs,
            "crashes": crashes,
            "loop_stalls_ms_max": round(stall_max, 2),
            "loop_stalls_cpu_ms_max": stalls(st0, st2)["tick_cpu_ms_max"],
            "loop_stalls_wait_ms_max": stalls(st0, st2)["tick_wait_ms_max"],
            # The slowest tick's own breakdown (of the last 32 over 3 ms the server keeps).
            "slowest_tick": slow[0] if slow else None,
            "rt_sched": s2.loop.rt_sched,
            "rt_priority": args.rt_priority,
            "load_avg_1m": round(os.getloadavg()[0], 2),
            "tick_ms_p99": round(stall_p99, 3),
            "tick_cpu_ms_p99": round(tick_max_ms(st0, st2, "tick_cpu_ms_hist")[1], 3),
            "uncounted": uncounted,
            "motion_mm_max": round(motion, 4),
            "rss_growth_mb": round(rss_mb(server.pid) - rss0, 1),
            "rss_warmup_mb": round(rss0 - rss_start, 1),
            "machine": machine,
            "detail": out,
            "server_tick_advanced": s2.tick > s1.tick,
        }
        print(json.dumps(result), flush=True)
        return 0
    finally:
        if bridge is not None:
            bridge.stop()
        if hand is not None:
            hand.stop()
        server.stop()
        z.close()
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    raise SystemExit(main())
