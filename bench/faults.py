"""Injected faults against the engaged stack: for each, detection, motion after detection,
recovery, unsafe events.

Process faults (loopback): ``kill -9`` and ``SIGSTOP`` (2 s, then ``SIGCONT``) of the sim
bridge (``--motion circle``: the hand is moving when the fault hits) and of the server.
Network faults: the server in network namespace ``rob-a``, the bridge in ``rob-b``, joined
by a veth pair; the bridge reaches the server through ``bench/relay.py`` (a user-space TCP
relay in ``rob-b``) which adds 100 ms each way or cuts the link for 2 s; 10 % packet loss
is ``iptables-legacy -m statistic`` on the server's veth. Needs root.

- detection: fault -> the first ``sher/state`` (100 Hz, so up to 10 ms late) whose input
  is no longer ``ok`` (bridge faults, network), or -> the first bridge status line
  (every 2 ms) with no fresh force (server faults);
- motion after detection: largest tip displacement from the tip at detection while the
  input stays not ``ok`` (at most 1 s; once it is ``ok`` again the operator drives: after a
  HOLD the mapping re-anchors). Server SIGSTOP: the server detects on its first tick after
  SIGCONT, so from its first state then over 1 s (``motion_since_last_state_before_mm``
  also gives it from the last state before the fault, up to 10 ms older than the fault);
- recovery: end of the fault -> input ``ok`` again (a new bridge engages by its scripted
  clutch click; after a LOST the operator must click again, by design), or for server
  faults: server up again -> the bridge connected (``server_alive``) and forces fresh;
  ``reconnect_s`` (kill -9): the new server's first state -> the bridge's session with it;
- unsafe: motion after detection > 0.01 mm, teleop engaged during the fault, or a force
  rendered on the stylus after the bridge saw the server gone.

The last line is one JSON object. Run as root: ``python bench/faults.py``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from stack import PY, ROOT, Proc, States, bridge_cmd, free_port, query, server_argv, session

MOTION_TOL_MM = 0.01
RT_PRIORITY = [0]
"""SCHED_FIFO priority of the server loop and the bridge's device loop (``--rt-priority``)."""


def dist(a: Any, b: Any) -> float:
    return sum((x - y) ** 2 for x, y in zip(a, b, strict=True)) ** 0.5


def motion_after(states: States, t0: float, window: float = 1.0) -> tuple[float, Any]:
    """Largest tip displacement from the first state at or after ``t0`` while the input
    stays not ``ok`` (HOLD or LOST), within ``window``: once the stream is ``ok`` again the
    operator drives (after a HOLD the mapping re-anchors and motion resumes by design)."""
    items = [s for a, s in states.since(t0) if a <= t0 + window]
    if not items:
        return 0.0, None
    held = []
    for s in items:
        if held and s.input.state == "ok":
            break
        held.append(s)
    tip0 = held[0].tip.p_eye_mm
    return max(dist(s.tip.p_eye_mm, tip0) for s in held), held[0]


def set_omni(z: Any) -> None:
    for _ in range(10):
        try:
            if query(z, "sher/cmd/mode", {"mode": "omni"}, timeout=3.0)["ok"]:
                return
        except RuntimeError:
            time.sleep(0.5)
    raise RuntimeError("mode omni: no reply")


class Stack:
    def __init__(
        self,
        log_dir: Path,
        *,
        listen: list[str],
        observe: str,
        connect: str,
        bridge_prefix: list[str] | None = None,
    ) -> None:
        self.log_dir = log_dir
        self.listen, self.observe, self.connect = listen, observe, connect
        self.bridge_prefix = bridge_prefix or []
        self.server: Proc | None = None
        self.t_server_up = 0.0
        """When the newest server's first state arrived."""
        self.t_server_spawn = 0.0
        """When the newest server's process was started."""
        self.bridge: Proc | None = None
        self.z = session(observe)
        self.states = States(self.z)

    def start_server(self) -> float:
        argv = server_argv(self.listen[0], "--set", f"loop.rt_priority={RT_PRIORITY[0]}")
        for extra in self.listen[1:]:
            argv += ["--zenoh-listen", extra]
        self.server = Proc(argv, self.log_dir / "server.log")
        t = self.t_server_spawn = time.monotonic()
        self.t_server_up = self.states.wait(lambda s: True, 90.0, after=t)
        set_omni(self.z)
        return self.states.wait(lambda s: s.mode == "omni", 10.0, after=t)

    def start_bridge(self) -> None:
        argv = bridge_cmd(
            self.connect, "--stats-period", "0.002", "--rt-priority", str(RT_PRIORITY[0])
        )
        self.bridge = Proc(self.bridge_prefix + argv, self.log_dir / "bridge.log")

    def engage(self) -> None:
        for _ in range(5):  # A fresh bridge clicks its clutch once: engage, or start again.
            if self.bridge is not None:
                self.bridge.stop()
            self.start_bridge()
            t = time.monotonic()
            try:
                self.states.wait(lambda s: s.engaged and s.input.state == "ok", 30.0, after=t)
            except TimeoutError:
                continue
            time.sleep(1.0)  # The hand is moving (circle).
            s = self.states.newest()
            if s is not None and s.engaged and s.input.state == "ok":
                return
        raise RuntimeError("teleoperation did not stay engaged")

    def close(self) -> None:
        for p in (self.bridge, self.server):
            if p is not None:
                p.stop()
        self.z.close()


def wait_state(states: States, pred: Any, after: float, timeout: float = 10.0) -> float | None:
    try:
        return states.wait(pred, timeout, after=after)
    except TimeoutError:
        return None


def bridge_fault(st: Stack, kind: str) -> dict[str, Any]:
    st.engage()
    assert st.bridge is not None
    t_f = time.monotonic()
    os.kill(st.bridge.pid, signal.SIGKILL if kind == "kill" else signal.SIGSTOP)
    t_d = wait_state(st.states, lambda s: s.input.state != "ok", t_f)
    assert t_d is not None
    motion, _ = motion_after(st.states, t_d)
    during = st.states.since(t_d)
    engaged_during = any(s.engaged for _, s in during[3:])
    lost = wait_state(st.states, lambda s: s.input.state == "lost", t_f, 5.0)
    if kind == "kill":
        st.bridge.stop()
        time.sleep(0.5)
        t_r = time.monotonic()
        st.start_bridge()
        rec = wait_state(st.states, lambda s: s.engaged and s.input.state == "ok", t_r, 60.0)
    else:
        time.sleep(max(0.0, t_f + 2.0 - time.monotonic()))
        t_r = time.monotonic()
        os.kill(st.bridge.pid, signal.SIGCONT)
        rec = wait_state(st.states, lambda s: s.input.state == "ok", t_r, 10.0)
    return {
        "detection_ms": round((t_d - t_f) * 1e3, 1),
        "lost_ms": None if lost is None else round((lost - t_f) * 1e3, 1),
        "motion_after_detection_mm": round(motion, 4),
        "recovery_s": None if rec is None else round(rec - t_r, 3),
        "unsafe_events": int(motion > MOTION_TOL_MM) + int(engaged_during),
    }


def server_fault(st: Stack, kind: str) -> dict[str, Any]:
    st.engage()
    assert st.server is not None and st.bridge is not None
    before = st.states.newest()
    assert before is not None
    t_f = time.monotonic()
    os.kill(st.server.pid, signal.SIGKILL if kind == "kill" else signal.SIGSTOP)
    t_d, _ = st.bridge.wait_status(
        lambda s: not s["force_fresh"] or not s["server_alive"], 5.0, t_f
    )
    time.sleep(max(0.0, t_f + 2.0 - time.monotonic()))
    pushed = [s for t, s in st.bridge.status(t_d + 0.006) if s["force_rendered_N"] > 0]
    motion = 0.0
    extra: dict[str, Any] = {}
    if kind == "kill":
        st.server.stop()
        t_up = st.start_server()
        try:
            t_alive, _ = st.bridge.wait_status(lambda s: s["server_alive"], 15.0, t_f + 0.1)
            # From the new server's first state to the bridge's session with it (the token).
            # Negative when the bridge saw the server's token (declared when its bus starts,
            # before the first tick) before this observer's first state arrived.
            extra["reconnect_s"] = round(t_alive - st.t_server_up, 3)
            extra["server_start_to_reconnect_s"] = round(t_alive - st.t_server_spawn, 3)
        except TimeoutError:
            extra["reconnect_s"] = None
    else:
        os.kill(st.server.pid, signal.SIGCONT)
        t_up = time.monotonic()
        time.sleep(1.0)
        # The server itself was frozen: it detects on its first tick after SIGCONT; motion
        # from its first state then (the last state before the fault is up to 10 ms older
        # than the fault, while the hand was moving the tool).
        after = st.states.since(t_up)
        motion = max(dist(s.tip.p_eye_mm, after[0][1].tip.p_eye_mm) for _, s in after)
        extra["input_after_resume"] = after[0][1].input.state
        extra["motion_since_last_state_before_mm"] = round(
            max(dist(s.tip.p_eye_mm, before.tip.p_eye_mm) for _, s in after), 4
        )
        set_omni(st.z)
    try:
        t_rec, _ = st.bridge.wait_status(
            lambda s: s["server_alive"] and s["force_fresh"], 15.0, t_up
        )
        rec = round(t_rec - t_up, 3)
    except TimeoutError:
        rec = None
    return {
        "detection_ms": round((t_d - t_f) * 1e3, 1),
        "motion_after_detection_mm": round(motion, 4),
        "recovery_s": rec,
        "forces_rendered_after_detection": len(pushed),
        "unsafe_events": int(motion > MOTION_TOL_MM) + len(pushed),
        **extra,
    }


def process_faults(log_dir: Path) -> dict[str, Any]:
    ep = f"tcp/127.0.0.1:{free_port()}"
    st = Stack(log_dir, listen=[ep], observe=ep, connect=ep)
    out: dict[str, Any] = {}
    try:
        st.start_server()
        out["bridge_kill9"] = bridge_fault(st, "kill")
        print(json.dumps(out), flush=True)
        out["bridge_sigstop"] = bridge_fault(st, "stop")
        print(json.dumps(out), flush=True)
        st.bridge.stop()  # type: ignore[union-attr]
        st.bridge = None
        out["server_kill9"] = server_fault(st, "kill")
        st.bridge.stop()  # type: ignore[union-attr]
        st.bridge = None
        out["server_sigstop"] = server_fault(st, "stop")
    finally:
        st.close()
    return out


# --- network faults ------------------------------------------------------------------------
_RUN = os.environ.setdefault("SHER_FAULTS_RUN", str(os.getpid()))
"""This run's id (the parent's pid; its ``--network-inner`` child inherits it): the
namespaces and the veth pair are this run's own, so two runs on one host never delete
each other's (``netns_up`` starts by removing any left by a crashed run of the same id)."""
NS_S, NS_B = f"rob-a-{_RUN}", f"rob-b-{_RUN}"
"""Network namespaces of the server and of the bridge."""
VETH_S, VETH_B = f"rva{_RUN}"[:15], f"rvb{_RUN}"[:15]
IP_S, IP_B = "10.212.0.1", "10.212.0.2"


def sh(*argv: str, check: bool = True) -> None:
    subprocess.run(argv, check=check, capture_output=True)


def netns_up() -> None:
    netns_down()
    sh("ip", "netns", "add", NS_S)
    sh("ip", "netns", "add", NS_B)
    sh("ip", "link", "add", VETH_S, "type", "veth", "peer", "name", VETH_B)
    sh("ip", "link", "set", VETH_S, "netns", NS_S)
    sh("ip", "link", "set", VETH_B, "netns", NS_B)
    for ns, dev, ip in ((NS_S, VETH_S, IP_S), (NS_B, VETH_B, IP_B)):
        sh("ip", "-n", ns, "addr", "add", f"{ip}/24", "dev", dev)
        sh("ip", "-n", ns, "link", "set", dev, "up")
        sh("ip", "-n", ns, "link", "set", "lo", "up")


def netns_down() -> None:
    for ns in (NS_S, NS_B):
        sh("ip", "netns", "del", ns, check=False)


def loss(on: bool) -> None:
    op = "-A" if on else "-D"
    for chain, flag in (("INPUT", "-i"), ("OUTPUT", "-o")):
        sh(
            "ip",
            "netns",
            "exec",
            NS_S,
            "iptables-legacy",
            op,
            chain,
            flag,
            VETH_S,
            "-m",
            "statistic",
            "--mode",
            "random",
            "--probability",
            "0.1",
            "-j",
            "DROP",
            check=on,
        )


def network_inner(log_dir: Path) -> dict[str, Any]:
    """Runs inside ``rob-a``: the server and the observer here, bridge and relay in rob-b."""
    port = 7447
    relay_port = 7500
    relay = subprocess.Popen(
        [
            "ip",
            "netns",
            "exec",
            NS_B,
            PY,
            str(ROOT / "bench" / "relay.py"),
            f"127.0.0.1:{relay_port}",
            f"{IP_S}:{port}",
        ],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    assert relay.stdout is not None and relay.stdin is not None
    relay.stdout.readline()

    def ctl(line: str) -> None:
        assert relay.stdin is not None and relay.stdout is not None
        relay.stdin.write(line + "\n")
        relay.stdin.flush()
        relay.stdout.readline()

    st = Stack(
        log_dir,
        listen=[f"tcp/{IP_S}:{port}", f"tcp/127.0.0.1:{port}"],
        observe=f"tcp/127.0.0.1:{port}",
        connect=f"tcp/127.0.0.1:{relay_port}",
        bridge_prefix=["ip", "netns", "exec", NS_B],
    )
    out: dict[str, Any] = {}

    def engage_again() -> None:
        if st.bridge is not None:
            st.bridge.stop()
            st.bridge = None
        time.sleep(0.3)
        st.engage()

    try:
        st.start_server()
        # Delay 100 ms each way.
        st.engage()
        rtt0 = st.states.newest().input.rtt_ms  # type: ignore[union-attr]
        t_f = time.monotonic()
        ctl("delay 0.1")
        t_d = wait_state(st.states, lambda s: s.input.state != "ok", t_f)
        t_lost = wait_state(st.states, lambda s: not s.engaged, t_f)
        motion, _ = motion_after(st.states, t_d) if t_d else (float("nan"), None)
        time.sleep(2.0)
        rtt_delayed = max((s.input.rtt_ms or 0) for _, s in st.states.since(t_f))
        t_r = time.monotonic()
        ctl("delay 0")
        rec = wait_state(st.states, lambda s: s.input.state == "ok", t_r, 10.0)
        out["delay_100ms"] = {
            "rtt_ms_before": rtt0,
            "rtt_ms_max": round(rtt_delayed, 1),
            "detection_ms": None if t_d is None else round((t_d - t_f) * 1e3, 1),
            "disengaged_ms": None if t_lost is None else round((t_lost - t_f) * 1e3, 1),
            # The round trip passes 50 ms when a force sent at the fault is 50 ms old.
            "disengaged_after_rtt_over_50ms_ms": None
            if t_lost is None
            else round((t_lost - t_f - 0.05) * 1e3, 1),
            "motion_after_detection_mm": round(motion, 4),
            "recovery_s": None if rec is None else round(rec - t_r, 3),
            "unsafe_events": int(motion > MOTION_TOL_MM) + int(t_lost is None),
        }
        # 10 % packet loss for 5 s.
        engage_again()
        t_f = time.monotonic()
        loss(True)
        time.sleep(5.0)
        loss(False)
        t_r = time.monotonic()
        items = [s for a, s in st.states.since(t_f) if a <= t_r]
        t_d = wait_state(st.states, lambda s: s.input.state != "ok", t_f, 0.1) if items else None
        t_d = next((a for a, s in st.states.since(t_f) if s.input.state != "ok"), None)
        motion = motion_after(st.states, t_d)[0] if t_d is not None and t_d < t_r else 0.0
        rec = wait_state(st.states, lambda s: s.input.state == "ok", t_r, 10.0)
        out["loss_10pct"] = {
            "states": len(items),
            "not_ok_pct": round(
                100 * sum(s.input.state != "ok" for s in items) / max(1, len(items)), 1
            ),
            "rtt_ms_max": round(max((s.input.rtt_ms or 0) for s in items), 1) if items else None,
            "detection_ms": None if t_d is None or t_d > t_r else round((t_d - t_f) * 1e3, 1),
            "disengaged": any(not s.engaged for s in items),
            "motion_after_detection_mm": round(motion, 4),
            "recovery_s": None if rec is None else round(rec - t_r, 3),
            "unsafe_events": int(motion > MOTION_TOL_MM),
        }
        # 2 s cut.
        engage_again()
        t_f = time.monotonic()
        ctl("cut")
        t_d = wait_state(st.states, lambda s: s.input.state != "ok", t_f)
        motion = motion_after(st.states, t_d)[0] if t_d else float("nan")
        time.sleep(max(0.0, t_f + 2.0 - time.monotonic()))
        engaged_during = any(s.engaged for a, s in st.states.since(t_f + 0.3))
        t_r = time.monotonic()
        ctl("uncut")
        rec = wait_state(st.states, lambda s: s.input.state == "ok", t_r, 15.0)
        out["cut_2s"] = {
            "detection_ms": None if t_d is None else round((t_d - t_f) * 1e3, 1),
            "motion_after_detection_mm": round(motion, 4),
            "recovery_s": None if rec is None else round(rec - t_r, 3),
            "unsafe_events": int(motion > MOTION_TOL_MM) + int(engaged_during),
        }
    finally:
        st.close()
        relay.terminate()
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--log-dir", default="artifacts/bench-faults")
    ap.add_argument("--skip-process", action="store_true")
    ap.add_argument("--skip-network", action="store_true")
    ap.add_argument(
        "--rt-priority",
        type=int,
        default=0,
        help="SCHED_FIFO priority of the server loop and the bridge's device loop (default 0: "
        "normal scheduling, the default configuration)",
    )
    ap.add_argument("--network-inner", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    log_dir = Path(args.log_dir)
    log_dir.mkdir(parents=True, exist_ok=True)
    RT_PRIORITY[0] = args.rt_priority
    if args.network_inner:
        print(json.dumps(network_inner(log_dir)), flush=True)
        return 0
    result: dict[str, Any] = {}
    if not args.skip_process:
        result.update(process_faults(log_dir))
        print(json.dumps(result), flush=True)
    if not args.skip_network and shutil.which("iptables-legacy") is None:
        result["network_error"] = (
            "the network faults need iptables-legacy (10 % loss): apt-get install -y iptables"
        )
    elif not args.skip_network:
        netns_up()
        try:
            r = subprocess.run(
                [
                    "ip",
                    "netns",
                    "exec",
                    NS_S,
                    PY,
                    __file__,
                    "--network-inner",
                    "--rt-priority",
                    str(args.rt_priority),
                    "--log-dir",
                    str(log_dir / "net"),
                ],
                capture_output=True,
                text=True,
                timeout=600,
            )
            lines = [x for x in r.stdout.splitlines() if x.startswith("{")]
            if lines:
                result.update(json.loads(lines[-1]))
            else:
                result["network_error"] = r.stderr[-2000:]
        finally:
            netns_down()
    print(json.dumps(result), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
