"""The client library, ``sherctl`` and the recordings' schemas, against a real server process.

One headless server (``python -m server --no-ui``) for the module, started by the
``server.pytest_plugin`` launcher on a free loopback port; every test talks to it only over
Zenoh, as a script on another host would.
"""

from __future__ import annotations

import inspect
import json
import math
import os
import subprocess
import sys
import time
import tomllib
from collections.abc import Iterator
from importlib import import_module
from pathlib import Path
from typing import Any, get_args

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader

from server.client import (
    COMMAND_METHODS,
    CommandError,
    CommandRefused,
    Mode,
    ServerTimeout,
    SherClient,
    State,
    WaitTimeout,
    tip_error_mm,
)
from server.client.cli import EXIT_NO_SERVER, EXIT_OK, EXIT_REFUSED, EXIT_USAGE
from server.protocol import MODES, REGISTRY, decode_pose, decode_state, encode_pose
from server.protocol.recording import (
    TOPIC_EVENTS,
    TOPIC_POSE,
    TOPIC_STATE,
    channel_schemas,
    recorded_json,
    struct_schema,
    wire_pose,
)
from server.pytest_plugin import SherServer, start_server

pytestmark = pytest.mark.process

REPO = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(REPO), "PYTHONUNBUFFERED": "1"}


@pytest.fixture(scope="module")
def sher_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[SherServer]:
    """This module's own server (the plugin's is per session), stopped after the module."""
    server = start_server(tmp_path_factory.mktemp("client-server"))
    try:
        yield server
    finally:
        server.stop()


def sherctl(server: SherServer, *args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "server.client", "--connect", server.endpoint, *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=ENV,
        cwd=REPO,
    )


# --- the client's surface is the registry's ---------------------------------------------------
def test_one_method_per_registry_command_with_its_arguments() -> None:
    assert set(COMMAND_METHODS) == set(REGISTRY)
    for name, method in COMMAND_METHODS.items():
        params = inspect.signature(getattr(SherClient, method)).parameters
        keywords = {p for p in params if p != "self"}
        assert set(REGISTRY[name].args) <= keywords, (name, keywords)
        assert keywords - set(REGISTRY[name].args) <= {"dir"}, (name, keywords)
    assert get_args(Mode) == MODES


def test_console_scripts_and_plugin_entry_point_resolve() -> None:
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    scripts = project["scripts"]
    assert set(scripts) == {"sher-server", "sher-bridge", "sher-eval", "sherctl"}
    for target in [*scripts.values(), *project["entry-points"]["pytest11"].values()]:
        module, _, attr = target.partition(":")
        obj = import_module(module)
        assert callable(getattr(obj, attr)) if attr else obj


def test_bad_arguments_fail_before_sending(sher: SherClient) -> None:
    with pytest.raises(CommandError, match=r"max_speed_mm_s must be in \[0.05, 50\]"):
        sher.max_speed(500.0)
    with pytest.raises(CommandError, match="p_eye_mm must be within 50"):
        sher.goal([0.0, 0.0, -80.0])
    with pytest.raises(CommandError, match="exactly one of path, points"):
        sher.trajectory("arc", points=[[0.0, 0.0, -5.0]])
    with pytest.raises(CommandError, match=r"\(N, 3\) array"):
        sher.trajectory(points=np.zeros((4, 2)))


def test_bad_endpoint_times_out_with_a_clear_error() -> None:
    from server.pytest_plugin import free_port

    endpoint = f"tcp/127.0.0.1:{free_port()}"  # Nobody listens there.
    t0 = time.monotonic()
    with pytest.raises(ServerTimeout, match="no server at " + endpoint) as info:
        SherClient(endpoint, timeout=1.0)
    assert info.value.endpoint == endpoint
    assert isinstance(info.value, TimeoutError)
    assert time.monotonic() - t0 < 5.0


# --- every command against the server -----------------------------------------------------------
def test_every_command_method_round_trips(sher: SherClient, sher_server: SherServer) -> None:
    modes: tuple[Mode, ...] = get_args(Mode)
    for mode in modes:
        sher.mode(mode)
        assert sher.wait_until(lambda s, m=mode: s.mode == m, 5.0).mode == mode
    sher.reset()
    sher.max_speed(7.5)
    sher.wait_until(lambda s: s.max_speed_mm_s == 7.5, 5.0)
    sher.scale(0.2)
    sher.wait_until(lambda s: math.isclose(s.motion_scale, 0.2), 5.0)
    sher.goal(np.array([0.0, 1.0, -5.0]), dir=(0.0, 0.0, -1.0))
    assert tip_error_mm(sher.wait_reached(0.05, 30.0)) <= 0.05
    # Inline points as a numpy array in mm, one direction for all.
    ys = np.linspace(1.0, -1.0, 41)
    path = np.column_stack([np.zeros_like(ys), ys, np.full_like(ys, -5.0)])
    assert sher.trajectory(points=path, dir=[0.0, 0.0, -1.0]) == 41
    final = sher.wait_reached(0.05, 60.0)
    assert final.trajectory.phase == "done"
    assert math.dist(final.tip.p_eye_mm, (0.0, -1.0, -5.0)) <= 0.05
    sher.stop_trajectory()
    sher.wait_until(lambda s: s.mode == "hold" and s.trajectory.phase == "idle", 5.0)
    assert sher.trajectory("line") > 100
    sher.wait_until(lambda s: s.trajectory.name == "line", 5.0)
    sher.stop_trajectory()
    assert sher_server.workdir is not None
    target = sher_server.workdir / "recordings" / "round-trip.mcap"
    with sher.record("round-trip.mcap") as recorded:
        assert recorded == str(target)
        sher.wait_until(lambda s: s.recording == str(target), 5.0)
    sher.wait_until(lambda s: s.recording is None, 5.0)
    sher.estop("round trip", by="test_client")
    stopped = sher.wait_until(lambda s: s.safety.state == "ESTOP", 5.0)
    assert "round trip (by test_client)" in stopped.safety.events[-1].cause
    sher.reset()
    sher.ack()
    assert sher.wait_until(lambda s: s.safety.state != "ESTOP", 5.0).mode == "hold"
    # An E-STOP is sent whatever its arguments (a reason over 200 characters is dropped).
    sher.estop("r" * 500, by="test_client")
    stopped = sher.wait_until(lambda s: s.safety.state == "ESTOP", 5.0)
    assert stopped.safety.events[-1].cause == "estop: E-STOP (by test_client)"
    sher.reset()
    sher.wait_until(lambda s: s.safety.state != "ESTOP", 5.0)
    sher.max_speed(5.0)


def test_refused_command_raises_with_the_servers_reason(sher: SherClient) -> None:
    sher.estop()
    with pytest.raises(CommandRefused) as info:
        sher.goal([0.0, 0.0, -5.0])
    assert info.value.command == "goal"
    assert info.value.reason == "E-STOP is active: reset first"
    with pytest.raises(CommandRefused, match="not recording"):
        sher.record_stop()
    sher.reset()


def test_waits_see_only_states_after_the_command(sher: SherClient) -> None:
    sher.goal([0.0, 0.0, -5.0])
    sher.wait_reached(0.05, 30.0)
    sher.goal([0.0, 2.0, -6.0])
    # The tip was at rest at the old goal: a stale state would "reach" at once.
    first = sher.wait_until(lambda s: True, 5.0)
    assert first.goal.requested_p_eye_mm == pytest.approx((0.0, 2.0, -6.0))
    with pytest.raises(WaitTimeout, match="mm from the goal") as info:
        sher.wait_reached(1e-9, 0.3)
    assert isinstance(info.value.state, State)


def test_subscribe_and_iterate_states(sher: SherClient) -> None:
    got: list[State] = []
    with sher.subscribe(got.append):
        with sher.states() as stream:
            streamed = [s for _, s in zip(range(10), stream, strict=False)]
        time.sleep(0.1)
    ticks = [s.tick for s in streamed]
    assert ticks == sorted(ticks) and len(set(ticks)) >= 5
    assert len(got) >= 10 and all(isinstance(s, State) for s in got)
    n = len(got)
    time.sleep(0.1)
    assert len(got) == n  # Closed: no more calls.


# --- sherctl --------------------------------------------------------------------------------------
def test_sherctl_state_json_is_one_state_line(sher_server: SherServer) -> None:
    out = sherctl(sher_server, "state", "--json")
    assert out.returncode == EXIT_OK, out.stderr
    lines = out.stdout.splitlines()
    assert len(lines) == 1
    assert isinstance(decode_state(lines[0]), State)


def test_sherctl_goal_moves_the_tip(sher: SherClient, sher_server: SherServer) -> None:
    out = sherctl(sher_server, "goal", "0", "2", "-6")
    assert out.returncode == EXIT_OK, out.stderr
    s = sher.wait_until(lambda s: math.dist(s.tip.p_eye_mm, (0.0, 2.0, -6.0)) < 0.05, 30.0)
    assert s.mode == "gizmo"


def test_sherctl_exit_codes(sher_server: SherServer) -> None:
    assert sherctl(sher_server, "estop", "exit codes").returncode == EXIT_OK
    refused = sherctl(sher_server, "goal", "0", "0", "-5")
    assert refused.returncode == EXIT_REFUSED
    assert "E-STOP is active" in refused.stderr
    assert sherctl(sher_server, "reset").returncode == EXIT_OK
    usage = sherctl(sher_server, "max-speed", "1000")
    assert usage.returncode == EXIT_USAGE and "max_speed_mm_s must be in" in usage.stderr
    assert sherctl(sher_server, "mode", "fly").returncode == EXIT_USAGE
    unseen = sherctl(sher_server, "input-switch", "0123456789abcdef")
    assert unseen.returncode == EXIT_REFUSED and "no input stream" in unseen.stderr
    released = sherctl(sher_server, "input-switch")
    assert released.returncode == EXIT_OK and "released" in released.stdout
    assert sherctl(sher_server, "input-switch", "../x").returncode == EXIT_USAGE
    gone = SherServer("tcp/127.0.0.1:9")  # Nothing listens on the discard port.
    missing = sherctl(gone, "--timeout", "1", "state")
    assert missing.returncode == EXIT_NO_SERVER and "no server at" in missing.stderr
    help_text = sherctl(sher_server, "--help").stdout
    for code in ("0  done", "1  the server refused", "2  bad usage", "3  no server"):
        assert code in help_text


# --- recordings -----------------------------------------------------------------------------------
def _foxglove_datatypes(schema: dict[str, Any], type_name: str) -> dict[str, list[str]]:
    """Foxglove's JSON Schema reader (``parseJsonSchema`` of its MCAP support, ported rule
    for rule): type name → its typed fields, or ValueError where Foxglove throws (and then
    shows the channel without typed fields)."""
    out: dict[str, list[str]] = {}
    scalars = {"boolean": "bool", "number": "float64", "integer": "float64"}

    def visit(node: dict[str, Any], name: str) -> None:
        if node.get("type") != "object":
            raise ValueError(f'Expected "type": "object" for schema {name}')
        if not isinstance(node.get("properties"), dict):
            raise ValueError(f"{name}: Object.entries(undefined)")  # A TypeError there.
        fields = []
        for field, sub in node["properties"].items():
            if isinstance(sub.get("oneOf"), list):
                if not all(isinstance(o.get("const"), (int, float)) for o in sub["oneOf"]):
                    raise ValueError(f"{name}.{field}: oneOf alternatives must be numbers")
                fields.append(f"{field}: uint32")
                continue
            kind = sub.get("type")
            if not isinstance(kind, str):  # ["number", "null"] falls to the default case.
                raise ValueError(f"Unsupported type {kind!r} for {name}.{field}")
            if kind in scalars:
                fields.append(f"{field}: {scalars[kind]}")
            elif kind == "string":
                if sub.get("contentEncoding") not in (None, "base64"):
                    raise ValueError(f"{name}.{field}: unsupported contentEncoding")
                fields.append(f"{field}: string")
            elif kind == "object":
                visit(sub, f"{name}.{field}")
                fields.append(f"{field}: {name}.{field}")
            elif kind == "array":
                item = sub["items"]  # Foxglove reads items.type unguarded.
                if item.get("type") in (*scalars, "string"):
                    fields.append(f"{field}: {item['type']}[]")
                elif item.get("type") == "object":
                    visit(item, f"{name}.{field}")
                    fields.append(f"{field}: {name}.{field}[]")
                else:
                    raise ValueError(
                        f"Unsupported type {item.get('type')!r} for array item {field}"
                    )
            else:
                raise ValueError(f"Unsupported type {kind!r} for {name}.{field}")
        out[name] = fields

    visit(schema, type_name)
    return out


def test_channel_schemas_are_in_the_foxglove_subset() -> None:
    for name, schema in channel_schemas().values():
        jsonschema.Draft202012Validator.check_schema(schema)
        types = _foxglove_datatypes(schema, name)  # Raises where Foxglove would.
        assert types[name], name
    state = _foxglove_datatypes(channel_schemas()[TOPIC_STATE][1], "s")
    assert "tip_mN: float64" in state["s.forces"]  # Nullable on the wire, typed here.
    assert "rtt_ms: float64" in state["s.input"]
    with pytest.raises(ValueError, match="Unsupported type"):  # What the wire schema holds.
        _foxglove_datatypes(struct_schema(State), "s")


def _read_when_finished(path: Path, timeout: float = 10.0) -> dict[str, Any]:
    """The MCAP file once the server has finished it (it closes files after replying)."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            with path.open("rb") as f:
                reader = make_reader(f)
                summary = reader.get_summary()
                assert summary is not None
                messages = [
                    (schema, channel, message)
                    for schema, channel, message in reader.iter_messages()
                ]
            return {"summary": summary, "messages": messages}
        except Exception:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


def test_recording_validates_against_its_channel_schemas(
    sher: SherClient, sher_server: SherServer, tmp_path: Path
) -> None:
    assert sher_server.workdir is not None
    path = sher_server.workdir / "recordings" / "session.mcap"
    bridge_args = [
        "--device",
        "sim",
        "--motion",
        "circle",
        "--duration",
        "20",
        "--wait-server",
        "5",
    ]
    bridge = subprocess.Popen(
        [sys.executable, "-m", "haptics_bridge", "--connect", sher_server.endpoint, *bridge_args],
        env=ENV,
        cwd=REPO,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        with sher.record(path.name):
            sher.mode("omni")
            # Poses flow once the bridge is up; an E-STOP and a reset make safety events.
            sher.wait_until(lambda s: s.input.age_ms is not None and s.input.age_ms < 100, 30.0)
            sher.estop("schema test")
            sher.wait_until(lambda s: s.safety.state == "ESTOP", 5.0)
            sher.reset()
            sher.goal([0.0, 1.0, -5.0])
            reached = sher.wait_reached(0.05, 30.0)
            # At least half a second of states after the goal is reached (50 at 100 Hz).
            sher.wait_until(lambda s: s.t >= reached.t + 0.5, 10.0)
    finally:
        bridge.terminate()
        bridge.wait(timeout=10)
    recording = _read_when_finished(path)
    expected = channel_schemas()
    counts = dict.fromkeys(expected, 0)
    validators: dict[int, Any] = {}
    for schema, channel, message in recording["messages"]:
        assert schema is not None and schema.encoding == "jsonschema"
        assert channel.message_encoding == "json"
        name, want = expected[channel.topic]
        assert schema.name == name and json.loads(schema.data) == want
        if schema.id not in validators:
            validators[schema.id] = jsonschema.Draft202012Validator(json.loads(schema.data))
        validators[schema.id].validate(json.loads(message.data))
        counts[channel.topic] += 1
    print(f"\nrecorded and validated: {counts}")
    assert counts[TOPIC_POSE] > 100
    assert counts[TOPIC_STATE] > 50
    assert counts[TOPIC_EVENTS] >= 2  # Into ESTOP and out of it.


def test_recorded_messages_leave_out_their_nulls() -> None:
    pose = encode_pose(
        seq=1, t_ns=5, p_m=[0.0, 0.0, 0.0], q_wxyz=[1.0, 0.0, 0.0, 0.0], clutch=False, grip=False
    )
    assert b'"force_seq":null' in pose  # The wire's v2 pose before the first force.
    recorded = json.loads(recorded_json(pose))
    assert "force_seq" not in recorded and recorded["seq"] == 1
    jsonschema.validate(recorded, channel_schemas()[TOPIC_POSE][1])
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(json.loads(pose), channel_schemas()[TOPIC_POSE][1])
    nested = b'{"a":{"b":null,"c":[1,null],"d":[1,2]},"e":"null"}'
    assert json.loads(recorded_json(nested)) == {"a": {"d": [1, 2]}, "e": "null"}
    plain = b'{"a": 1}'
    assert recorded_json(plain) is plain  # Byte for byte when there is no null.
    assert decode_pose(wire_pose(recorded_json(pose))) == decode_pose(pose)  # Replayable.
