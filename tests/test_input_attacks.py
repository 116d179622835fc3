"""The two input attacks of issue 16, as an attacker would run them, against the real server
and a real sim bridge over Zenoh on 127.0.0.1.

The attacker is a Zenoh peer connected to the server that writes poses as docs/protocol.md
describes them (session-less v2, or v3 with a session of its own). It is given the real
stream's ``seq`` and position (the bridge also connects to it): the issue's attacker guessed
the sequence to within a few steps. It does not have the bridge's session id. An attacker
who can read the pose stream can copy that id too; only secure mode's access control
(docs/protocol.md, "Secure mode") keeps it from putting poses at all. Even so, a copied
session does not get the one-packet halt through (``seq_gap``).

On the code before the session lock, the forged clutch engaged teleop and the one packet
latched HALT; both tests fail there.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh

from tests.test_server_zenoh import KEYS, Server, free_port

pytestmark = pytest.mark.process

QUIET_HAND = ("--device", "sim", "--motion", "circle", "--buttons", "")
"""A moving hand whose operator never presses the clutch."""


class Attacker:
    """A peer on the bus: sees the real poses (the bridge connects to it), puts its own."""

    def __init__(self, server_endpoint: str) -> None:
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        c = zenoh.Config()
        c.insert_json5("mode", '"peer"')
        c.insert_json5("connect/endpoints", json.dumps([server_endpoint]))
        c.insert_json5("listen/endpoints", json.dumps([self.endpoint]))
        c.insert_json5("scouting/multicast/enabled", "false")
        self.session = zenoh.open(c)
        self.last: dict[str, Any] | None = None
        self.seen = 0
        self._sub = self.session.declare_subscriber(KEYS.pose, self._on_pose)
        self.pub = self.session.declare_publisher(
            KEYS.pose, priority=zenoh.Priority.REAL_TIME, express=True
        )

    def _on_pose(self, sample: zenoh.Sample) -> None:
        self.last = json.loads(sample.payload.to_bytes())
        self.seen += 1

    def forge(self, *, seq: int, clutch: bool, session: str | None = None) -> None:
        """One pose at the real hand's place: v2 as the old docs say, or v3 with a session."""
        real = self.last
        assert real is not None
        obj: dict[str, Any] = {"v": 2} if session is None else {"v": 3, "session": session}
        obj |= {
            "seq": seq,
            "t_ns": time.monotonic_ns(),
            "p_m": real["p_m"],
            "q_wxyz": real["q_wxyz"],
            "buttons": {"clutch": clutch, "grip": False},
            "force_seq": real.get("force_seq"),
        }
        self.pub.put(json.dumps(obj).encode())

    def close(self) -> None:
        self.session.close()


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[tuple[Server, Attacker]]:
    server = Server(tmp_path, "server")
    attacker = Attacker(server.endpoint)
    bridge = None
    try:
        server.prepare("omni")
        bridge = server.bridge("bridge", *QUIET_HAND, "--connect", attacker.endpoint)
        deadline = time.monotonic() + 20.0
        while attacker.seen < 500 or server.c.latest()[1]["input"]["state"] != "ok":
            assert time.monotonic() < deadline, f"bridge not streaming: {bridge.stderr_tail()}"
            time.sleep(0.05)
        yield server, attacker
    finally:
        if bridge is not None:
            bridge.stop()
        attacker.close()
        server.close()


def test_a_forged_clutch_click_does_not_engage(rig: tuple[Server, Attacker]) -> None:
    server, attacker = rig
    c = server.c
    t0 = time.monotonic()
    for _ in range(4):  # A few tries, each a click a little ahead of the real seq.
        assert attacker.last is not None
        ahead = attacker.last["seq"] + 8
        attacker.forge(seq=ahead, clutch=True)
        attacker.forge(seq=ahead, clutch=True, session="0badc0de0badc0de")
        time.sleep(0.25)
    time.sleep(0.5)
    states = [s for _, s in c.since(t0)]
    engaged = [s for s in states if s["engaged"]]
    warned = [
        w["message"]
        for s in states
        for w in s["safety"]["warnings"]
        if isinstance(w, dict) and w.get("name") == "foreign_stream"
    ]
    last = states[-1]
    print(
        f"\nforged clutch: engaged in {len(engaged)} of {len(states)} states; foreign "
        f"{last['input'].get('foreign')}; warning: {warned[-1] if warned else None}"
    )
    assert not engaged, "a forged clutch click engaged teleop"
    assert last["input"]["foreign"] >= 8 and last["input"]["state"] == "ok"
    assert warned and "foreign input stream" in warned[-1]
    assert last["safety"]["latched"] == []


def test_one_packet_with_seq_2_62_does_not_halt(rig: tuple[Server, Attacker]) -> None:
    server, attacker = rig
    c = server.c
    t0 = time.monotonic()
    attacker.forge(seq=2**62, clutch=False)
    assert attacker.last is not None
    copied = attacker.last.get("session")
    if copied is not None:  # Even an attacker who copied the session id.
        attacker.forge(seq=2**62, clutch=False, session=copied)
    time.sleep(1.5)
    states = [s for _, s in c.since(t0)]
    halted = [s for s in states if s["safety"]["state"] in ("HALT", "ESTOP")]
    last = states[-1]
    print(
        f"\nseq=2^62: HALT in {len(halted)} of {len(states)} states; input "
        f"{last['input']['state']}, rejected {last['input']['rejected']}, foreign "
        f"{last['input'].get('foreign')}"
    )
    assert not halted, f"one packet halted the robot: {halted[0]['safety']}"
    assert last["input"]["state"] == "ok" and last["safety"]["latched"] == []
    assert last["input"]["foreign"] >= 1
    assert c.bus_stats()["poses_accepted"] > 0


def test_hostile_states_on_the_bus_do_not_stop_the_page(tmp_path: Path) -> None:
    """Anyone on the bus may publish on ``sher/state`` (outside secure mode). States with
    words outside their vocabulary (a safety state ``ESTOPNORMAL``, an unknown mode or input
    state), truncated or deeply nested ones are refused and counted by the page's process,
    which keeps drawing the server's real states. Before, one unknown safety state raised in
    the page's thread, which died: the page froze on its last frame, still showing NORMAL."""
    from server.pytest_plugin import free_port as port_for
    from tests.test_server_zenoh import Proc

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    ui_port = port_for()
    server = Proc(
        "server", ["-m", "server", "--port", str(ui_port), "--zenoh-listen", endpoint], tmp_path
    )
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    z = zenoh.open(conf)
    try:
        states = z.declare_subscriber(KEYS.state, zenoh.handlers.RingChannel(1))

        def info() -> dict[str, Any] | None:
            for reply in z.get(f"{KEYS.prefix}/ui/{ui_port}/info", timeout=2.0):
                if reply.ok is not None:
                    return json.loads(reply.ok.payload.to_bytes())
            return None

        deadline = time.monotonic() + 60.0
        while (first := info()) is None or first["stats"]["frames"] < 5:
            assert server.alive() and time.monotonic() < deadline, server.stderr_tail()
            time.sleep(0.2)
        sample = None
        while sample is None:
            sample = states.try_recv()
            time.sleep(0.01)
        good = sample.payload.to_bytes()
        state = json.loads(good)
        hostile: list[bytes] = [good[: len(good) // 2], b"[" * 50_000, b"\xff\xfe"]
        for path, word in [
            (("safety", "state"), "ESTOPNORMAL"),
            (("mode",), "<img src=x onerror=alert(1)>"),
            (("input", "state"), "dead"),
        ]:
            bad = json.loads(good)
            bad[path[0]] = {**bad[path[0]], path[1]: word} if len(path) == 2 else word
            hostile.append(json.dumps(bad).encode())
        assert state["safety"]["state"] in ("NORMAL", "WARN", "HALT", "ESTOP")
        pub = z.declare_publisher(KEYS.state)
        for _ in range(40):  # The page takes the newest state 40 times a second.
            for payload in hostile:
                pub.put(payload)
                time.sleep(0.003)
        time.sleep(1.0)
        before = info()
        time.sleep(1.0)
        after = info()
        assert before is not None and after is not None, server.stderr_tail()
        assert after["stats"]["states_refused"] >= len(hostile), after
        assert after["stats"]["frames"] > before["stats"]["frames"] + 5, (before, after)
        assert "Traceback" not in server.err_path.read_text() + server.out_path.read_text()
    finally:
        z.close()
        server.proc.terminate()
        server.proc.wait(timeout=30)


def test_the_state_vocabularies_are_the_servers_own() -> None:
    """The decoder's closed word lists are the safety monitor's and the watchdog's states:
    a state the server publishes is never refused for its words."""
    from server.loop import ControlLoop, to_state
    from server.protocol import MODES, decode_state, encode_state
    from server.protocol.state import INPUT_STATES, SAFETY_STATES, StateError
    from server.safety import SafetyState
    from server.teleop.watchdog import InputState

    assert SAFETY_STATES == tuple(SafetyState.__members__)
    assert INPUT_STATES == tuple(s.value for s in InputState)
    loop = ControlLoop()
    good = encode_state(to_state(loop.step(10)))
    assert decode_state(good).mode in MODES
    loop.commands.estop()
    bad = json.loads(encode_state(to_state(loop.step(10))))
    assert bad["safety"]["events"], bad["safety"]
    bad["safety"]["events"][-1]["to"] = "OFF"
    with pytest.raises(StateError, match=r"safety\.events\.to 'OFF' is not one of"):
        decode_state(json.dumps(bad))
