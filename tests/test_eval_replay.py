"""``python -m server.eval --replay``: recorded sessions through a headless loop."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from haptics_bridge.devices.sim import SimOmni, SimOmniConfig, parse_button_schedule
from server.app.recorder import TOPIC_POSE, TOPIC_STATE, Recorder
from server.config import ServerConfig
from server.loop import ControlLoop, to_state
from server.protocol import encode_pose, encode_state

T0_NS = 5_000_000_000


def _eval(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "server.eval", *args],
        capture_output=True,
        text=True,
        timeout=900,
        cwd=cwd,
    )


def record_headless(path: Path, seconds: float = 2.5) -> None:
    """A "live" session made in-process: a simulated Omni (circle, clutch click) drives a
    headless loop, and the recorder writes what the server's bus would: each pose at the
    start of the tick that takes it, each state at the end of its tick (server clock: tick k
    runs from T0 + (k-1) ms)."""
    config = ServerConfig()
    loop = ControlLoop(config)
    loop.apply("max_speed", {"max_speed_mm_s": 20.0})
    loop.apply("scale", {"scale": 0.05})
    loop.apply("goal", {"p_eye_mm": [1.5, 0.0, -12.0], "dir": None})
    loop.step(1500)
    rec = Recorder(path)
    loop.recorder = rec
    device = SimOmni(
        SimOmniConfig(motion="circle", buttons=parse_button_schedule("clutch:0.2-0.4"))
    )
    n = int(seconds / loop.dt)
    for i in range(n + 300):
        k = loop.tick_count + 1  # The tick about to run.
        start_ns = T0_NS + (k - 1) * 1_000_000
        if i == 5:
            loop.apply("mode", {"mode": "omni"})
        if i == 10:
            loop.offer_liveliness(True)
        if 10 <= i < n:
            t = (i - 10) * loop.dt
            p, q, b = device.read(t)
            payload = encode_pose(
                seq=i, t_ns=start_ns, p_m=p, q_wxyz=q, clutch=b.clutch, grip=b.grip
            )
            if loop.offer_pose(payload):
                rec.write(TOPIC_POSE, payload, start_ns + 100_000)
        if i == n + 100:
            loop.offer_liveliness(False)
        loop.step(1)
        if loop.tick_count % config.loop.snapshot_every == 0:
            rec.write(TOPIC_STATE, encode_state(to_state(loop.snapshot)), start_ns + 600_000)
    loop.recorder = None
    rec.close()


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("rec") / "session.mcap"
    record_headless(path)
    return path


def test_replay_reproduces_the_live_tip_and_is_deterministic(recording: Path, tmp_path: Path):
    outs = []
    for k in (1, 2):
        out = tmp_path / f"r{k}"
        plots = ["--no-plots"] if k == 2 else []
        res = _eval("--replay", str(recording), "--out", str(out), *plots, cwd=tmp_path)
        assert res.returncode in (0, 1), res.stderr + res.stdout
        s = json.loads((out / "summary.json").read_text())
        assert res.returncode == (0 if s["within_tolerance"] else 1)
        outs.append(out)
    s = json.loads((outs[0] / "summary.json").read_text())
    print(json.dumps({k: s[k] for k in ("ticks", "engaged_ticks", "pos_err_mm", "replay_vs_live")}))
    assert s["engaged_ticks"] > 1000 and s["poses_accepted"] == s["poses"] > 2000
    lv = s["replay_vs_live"]
    assert lv["available"] and lv["states"] > 200
    # The same input at the same ticks: the replayed tip is the live tip (to within a
    # few nanometres: the replay restores the joints, not the velocities and filter states).
    assert lv["tip_mm"]["max"] < 1e-5
    assert lv["engaged_states_live"] == lv["engaged_states_replay"] > 100
    # The verdict agrees with the samples.
    from server.eval.samples import read_samples

    a = read_samples(outs[0] / "samples.csv")
    assert np.max(a["pos_err_mm"]) == pytest.approx(s["pos_err_mm"]["max"], abs=1e-6)
    ok = np.max(a["pos_err_mm"]) <= s["tolerance_mm"] and np.max(a["dir_err_deg"]) <= 1.5
    assert s["within_tolerance"] == ok
    # The tip moved along the hand's circle.
    a, b = (read_samples(o / "samples.csv") for o in outs)
    tip = np.stack([a["tip_x_mm"], a["tip_y_mm"], a["tip_z_mm"]], axis=1)
    assert np.linalg.norm(np.diff(tip, axis=0), axis=1).sum() > 1.0  # the sim circle moved it
    timing = {"ik_ms", "tick_ms"}
    for name in a:
        if name not in timing:
            assert np.array_equal(a[name], b[name]), name
    s2 = json.loads((outs[1] / "summary.json").read_text())
    for key in ("pos_err_mm", "dir_err_deg", "replay_vs_live", "forces_mN", "safety", "shaping"):
        assert s[key] == s2[key], key
    for f in (
        "path_3d.png",
        "path_top.png",
        "path_axes.png",
        "tip_error.png",
        "replay_vs_live.png",
    ):
        assert (outs[0] / f).stat().st_size > 0, f
    assert "replayed − live tip" in (outs[0] / "report.md").read_text()


def test_replay_of_a_jsonl_pose_stream(recording: Path, tmp_path: Path):
    from mcap.reader import make_reader

    lines = []
    with recording.open("rb") as f:
        for _, _ch, m in make_reader(f).iter_messages(topics=[TOPIC_POSE]):
            lines.append(m.data.decode())
    f = tmp_path / "poses.jsonl"
    f.write_text("\n".join(lines) + "\n")
    out = tmp_path / "o"
    res = _eval("--replay", str(f), "--out", str(out), "--no-plots", cwd=tmp_path)
    assert res.returncode in (0, 1), res.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["kind"] == "jsonl" and s["engaged_ticks"] > 1000
    assert s["replay_vs_live"] == {"available": False}


@pytest.mark.parametrize("content", [b"", b"not json\n", b'{"v": 1}\n'])
def test_unreadable_recording_is_bad_input(content: bytes, tmp_path: Path):
    f = tmp_path / "bad.jsonl"
    f.write_bytes(content)
    res = _eval("--replay", str(f), "--out", str(tmp_path / "o"), cwd=tmp_path)
    assert res.returncode == 2 and "error:" in res.stderr, res.stderr
    assert not (tmp_path / "o").exists()


def test_a_damaged_recording_is_refused_never_a_traceback(recording: Path, tmp_path: Path):
    """200 damaged copies of a real recording (cut short, bytes overwritten, bytes inserted,
    a length field set huge): reading each back for replay gives its poses or a
    RecordingError, whatever part of the MCAP reader failed (the zstd chunks' ZstdError
    escaped before)."""
    import random

    from server.eval.replay_reader import read_recording
    from server.protocol.recording import RecordingError, load_recording

    data = recording.read_bytes()
    rng = random.Random(7)
    causes: set[str] = set()
    for i in range(200):
        b = bytearray(data)
        p = rng.randrange(8, len(b) - 8)
        if i % 4 == 0:
            b = b[:p]
        elif i % 4 == 1:
            for _ in range(rng.randint(1, 8)):
                b[rng.randrange(len(b))] = rng.randrange(256)
        elif i % 4 == 2:
            b[p:p] = rng.randbytes(rng.randint(1, 64))
        else:
            b[p : p + 8] = rng.choice([2**64 - 1, 2**62, 10**9]).to_bytes(8, "little")
        f = tmp_path / f"d{i}.mcap"
        f.write_bytes(bytes(b))
        for read in (load_recording, lambda path: read_recording(path, 0.001)):
            try:
                read(f)
            except RecordingError as e:
                causes.add(type(e.__cause__).__name__)
        f.unlink()
    assert "ZstdError" in causes, causes  # The damage reached the compressed chunks.


def _with_state(recording: Path, out: Path, k: int, edit: Any, *, on: bool = False) -> Path:
    """A copy of ``recording`` whose k-th state message (and every later one if ``on``) is
    ``edit(state dict)`` (bytes as they are if ``edit`` gives bytes)."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    with recording.open("rb") as f_in, out.open("wb") as f_out:
        w = Writer(f_out)
        w.start()
        ids: dict[int, int] = {}
        n = 0
        for schema, channel, message in make_reader(f_in).iter_messages(log_time_order=True):
            if channel.id not in ids:
                sid = w.register_schema(schema.name, schema.encoding, schema.data) if schema else 0
                ids[channel.id] = w.register_channel(channel.topic, "json", sid)
            data = message.data
            if channel.topic == TOPIC_STATE:
                if n == k or (on and n > k):
                    data = edit(json.loads(data))
                    data = data if isinstance(data, bytes) else json.dumps(data).encode()
                n += 1
            w.add_message(ids[channel.id], message.log_time, data, message.publish_time)
        w.finish()
    return out


@pytest.mark.parametrize(
    ("edit", "fragment"),
    [
        (lambda s: {**s, "q": s["q"][:6]}, "not a recorded state: Expected `array` of length"),
        (lambda s: json.dumps(s).replace('"q": [', '"q": [1e400, ').encode(), "out of range"),
        (lambda s: {**s, "tick": 2**60}, "not a recorded state"),
        (lambda s: {**s, "tick": s["tick"] + 10**9}, "ticks > 10000000"),  # Every later state.
        (lambda s: [s], "not a recorded state"),
        (lambda s: {k: v for k, v in s.items() if k != "tip"}, "missing required field `tip`"),
        (lambda s: b"[" * 5000, "not a recorded state"),
    ],
)
def test_a_recording_with_a_hostile_state_is_refused(
    edit: Any, fragment: str, recording: Path, tmp_path: Path
):
    """A state of a server recording sets the replayed loop's joints, time and settings, and
    its tick the replay's length: one mistyped, non-finite, deep or far-off is refused with
    its index, before the loop runs (a 6-joint q, a 10^9-tick jump ran before)."""
    from server.eval.replay_reader import read_recording
    from server.protocol.recording import RecordingError

    span = "ticks" in fragment
    bad = _with_state(recording, tmp_path / "bad.mcap", 3, edit, on=span)
    with pytest.raises(RecordingError) as e:
        read_recording(bad, 0.001)
    assert fragment in str(e.value) and ("span" if span else "state 3:") in str(e.value)
    good = _with_state(recording, tmp_path / "good.mcap", 3, lambda s: s)
    assert len(read_recording(good, 0.001).states) == len(read_recording(recording, 0.001).states)


@pytest.mark.process
def test_replay_of_a_sim_bridge_recording_is_deterministic(tmp_path: Path):
    """A session recorded by the real server from the real sim bridge (over Zenoh),
    replayed twice: identical samples, and the replayed tip near the live one (the live
    loop ran at an uneven rate on a loaded machine, so not bit for bit)."""
    from tests.test_server_zenoh import SIM_CIRCLE, _run_teleop

    rec = tmp_path / "session.mcap"
    _run_teleop(tmp_path, "record", [*SIM_CIRCLE, "--duration", "3"], rec)
    settings = ("--set", "teleop.watchdog.hold_after_s=0.9")
    settings += ("--set", "teleop.watchdog.disengage_after_s=1.0")
    outs = []
    for k in (1, 2):
        out = tmp_path / f"r{k}"
        res = _eval("--replay", str(rec), "--out", str(out), "--no-plots", *settings, cwd=tmp_path)
        assert res.returncode in (0, 1), res.stderr
        outs.append(out)
        print(res.stdout)
    s = json.loads((outs[0] / "summary.json").read_text())
    # The live loop's rate sets the replay's length (970 ticks for 3 s when CI's machine
    # was loaded, about 1,800 on a quiet one): the replay engages for a good part of it,
    # as the live run did.
    assert s["poses"] > 1000 and s["engaged_ticks"] > 0.2 * s["ticks"], s
    lv = s["replay_vs_live"]
    # A state every 10 ticks (loop.snapshot_every), each compared where the replay has its tick.
    assert lv["available"] and lv["states"] >= max(20, 0.5 * s["ticks"] / 10), (lv["states"], s)
    assert lv["engaged_states_replay"] >= 0.8 * lv["engaged_states_live"] > 0, lv
    assert lv["tip_mm"]["p95"] < 0.5  # of a ~1.5 mm-radius circle
    from server.eval.samples import read_samples

    a, b = (read_samples(o / "samples.csv") for o in outs)
    for name in a:
        if name not in ("ik_ms", "tick_ms"):
            assert np.array_equal(a[name], b[name]), name
    s2 = json.loads((outs[1] / "summary.json").read_text())
    assert s["replay_vs_live"] == s2["replay_vs_live"] and s["pos_err_mm"] == s2["pos_err_mm"]
