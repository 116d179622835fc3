"""Bridge side without the network: protocol helpers and device backends."""

from __future__ import annotations

import ctypes.util
import json
import math
import threading
from pathlib import Path

import numpy as np
import pytest

from haptics_bridge.devices.base import DeviceUnavailable
from haptics_bridge.devices.openhaptics import load_libhd, quat_wxyz_from_matrix
from haptics_bridge.devices.replay import ReplayDevice, ReplayFileError
from haptics_bridge.devices.sim import (
    MOTIONS,
    ButtonPress,
    Motion,
    SimOmni,
    SimOmniConfig,
    parse_button_schedule,
)
from server.protocol import (
    MCAP_POSE_TOPIC,
    Keys,
    PayloadError,
    PayloadFault,
    decode_force,
    decode_pose,
    encode_force,
    encode_pose,
)
from server.teleop.mapping import rotation_from_wxyz
from server.teleop.teleop_config import ValidationConfig
from server.teleop.validation import PoseValidator


def test_keys_and_prefix_checks() -> None:
    k = Keys()
    assert (k.pose, k.force, k.bridge_alive, k.server_alive) == (
        "sher/omni/pose",
        "sher/omni/force",
        "sher/omni/alive",
        "sher/server/alive",
    )
    assert k.mcap_pose_topic == MCAP_POSE_TOPIC
    assert Keys("lab/sher").pose == "lab/sher/omni/pose"
    for bad in ("", "/sher", "sher/", "sher/*", "a//b"):
        with pytest.raises(ValueError):
            Keys(bad)


def test_pose_and_force_round_trip() -> None:
    payload = encode_pose(
        seq=3, t_ns=99, p_m=[0.1, 0.2, 0.3], q_wxyz=[1, 0, 0, 0], clutch=True, grip=False
    )
    msg = decode_pose(payload)
    assert (msg.seq, msg.t_ns, msg.p_m, msg.q_wxyz, msg.clutch, msg.grip) == (
        3, 99, (0.1, 0.2, 0.3), (1.0, 0.0, 0.0, 0.0), True, False,
    )  # fmt: skip
    assert json.loads(payload)["buttons"] == {"clutch": True, "grip": False}
    force = decode_force(encode_force(seq=1, f_N=[0.5, 0.0, -0.5], engaged=True))
    assert force.f_N == (0.5, 0.0, -0.5) and force.engaged
    with pytest.raises(ValueError):
        encode_pose(
            seq=0, t_ns=0, p_m=[math.nan, 0, 0], q_wxyz=[1, 0, 0, 0], clutch=False, grip=False
        )
    with pytest.raises(PayloadError) as info:
        decode_force(b'{"v":1,"seq":1,"f_N":[0,0],"engaged":true}')
    assert info.value.fault is PayloadFault.WRONG_TYPE


@pytest.mark.parametrize("motion", MOTIONS)
def test_sim_motion_is_slow_inside_the_workspace_and_validates(motion: Motion) -> None:
    sim = SimOmni(SimOmniConfig(motion=motion, tremor=True, seed=3))
    validator = PoseValidator(ValidationConfig())
    for k in range(0, 6000):
        t = k * 1e-3
        p, q, b = sim.read(t)
        payload = encode_pose(seq=k, t_ns=k, p_m=p, q_wxyz=q, clutch=b.clutch, grip=b.grip)
        validator.accept(payload, t)
        assert np.all(np.abs(sim.voluntary_position(t)) <= [0.045, 0.035, 0.025])
    spectrum_p = np.array([sim.voluntary_position(k * 1e-3) for k in range(20000)])
    window = np.hanning(len(spectrum_p))[:, None]  # against leakage of non-periodic motion
    power = np.abs(np.fft.rfft((spectrum_p - spectrum_p.mean(axis=0)) * window, axis=0)) ** 2
    f = np.fft.rfftfreq(len(spectrum_p), 1e-3)
    if motion != "hold":
        assert power[f < 2.0].sum() / power.sum() > 0.999  # voluntary motion < 2 Hz


def test_sim_tremor_amplitude_band_and_determinism() -> None:
    sim = SimOmni(SimOmniConfig(tremor=True, seed=7))
    t = np.arange(20000) * 1e-3
    d = np.array([sim.tremor_displacement(ti) for ti in t])
    rms_m = math.sqrt(np.mean(np.sum(d**2, axis=1)))
    print(f"sim tremor RMS at the device: {rms_m * 1e3:.3f} mm (tip {rms_m * 0.115e6:.1f} µm)")
    assert rms_m * 0.115 == pytest.approx(100e-6, rel=0.05)
    power = np.sum(np.abs(np.fft.rfft(d, axis=0)) ** 2, axis=1)
    f = np.fft.rfftfreq(len(t), 1e-3)
    assert power[(f >= 7.9) & (f <= 12.1)].sum() / power.sum() > 0.95
    again = SimOmni(SimOmniConfig(tremor=True, seed=7))
    np.testing.assert_array_equal(again.read(1.234).p_m, sim.read(1.234).p_m)
    other = SimOmni(SimOmniConfig(tremor=True, seed=8))
    assert not np.array_equal(other.read(1.234).p_m, sim.read(1.234).p_m)


def test_sim_buttons_default_click_and_schedule() -> None:
    sim = SimOmni()
    assert not sim.read(0.4).buttons.clutch
    assert sim.read(0.6).buttons.clutch
    assert not sim.read(0.8).buttons.clutch
    presses = parse_button_schedule("clutch:1-1.5, grip:2-3")
    assert presses == (ButtonPress("clutch", 1.0, 1.5), ButtonPress("grip", 2.0, 3.0))
    sim = SimOmni(SimOmniConfig(buttons=presses))
    assert sim.read(2.5).buttons == (False, True)
    assert parse_button_schedule("") == ()
    for bad in ("thumb:1-2", "clutch:2-1", "clutch:1"):
        with pytest.raises(ValueError):
            parse_button_schedule(bad)


def test_sim_keeps_force_stats() -> None:
    sim = SimOmni()
    sim.render_force([0.0, 0.0, 0.0])
    sim.render_force([0.3, 0.4, 0.0])
    s = sim.stats()
    assert s["force_rendered_max_N"] == pytest.approx(0.5)
    assert s["force_rendered_nonzero"] == 1


def _poses(n: int, period_ns: int = 2_000_000) -> list[bytes]:
    return [
        encode_pose(
            seq=i,
            t_ns=10**9 + i * period_ns,
            p_m=[0.001 * i, 0.0, 0.0],
            q_wxyz=[1, 0, 0, 0],
            clutch=5 <= i < 8,
            grip=False,
        )
        for i in range(n)
    ]


def _check_replay(dev: ReplayDevice) -> None:
    assert dev.n_records == 20 and dev.duration_s == pytest.approx(0.038)
    assert dev.read(0.0).p_m[0] == pytest.approx(0.0)
    assert dev.read(0.0051).p_m[0] == pytest.approx(0.002)  # hold the newest at or before t
    assert dev.read(0.011).buttons.clutch
    assert not dev.finished
    dev.read(0.039)
    assert dev.finished


def test_replay_jsonl(tmp_path: Path) -> None:
    path = tmp_path / "rec.jsonl"
    path.write_bytes(b"# recorded pose stream\n" + b"\n".join(_poses(20)) + b"\n\n")
    _check_replay(ReplayDevice(path))


def test_replay_mcap(tmp_path: Path) -> None:
    from mcap.writer import Writer

    path = tmp_path / "rec.mcap"
    with path.open("wb") as f:
        w = Writer(f)
        w.start()
        schema = w.register_schema("sher.omni.pose", "jsonschema", b"{}")
        pose_ch = w.register_channel(MCAP_POSE_TOPIC, "json", schema)
        other_ch = w.register_channel("/sher/state", "json", schema)
        for i, data in enumerate(_poses(20)):
            w.add_message(pose_ch, 10**9 + i * 2_000_000, data, 10**9 + i * 2_000_000)
            w.add_message(other_ch, 10**9 + i * 2_000_000, b"{}", 10**9 + i * 2_000_000)
        w.finish()
    _check_replay(ReplayDevice(path))
    with pytest.raises(ReplayFileError, match="no topic"):
        ReplayDevice(path, topic="/other/omni/pose")


def test_replay_refuses_bad_files(tmp_path: Path) -> None:
    with pytest.raises(ReplayFileError, match="not found"):
        ReplayDevice(tmp_path / "missing.jsonl")
    bad = tmp_path / "bad.jsonl"
    bad.write_bytes(_poses(2)[0] + b"\n{not json}\n")
    with pytest.raises(ReplayFileError, match="line 2"):
        ReplayDevice(bad)
    backwards = tmp_path / "backwards.jsonl"
    backwards.write_bytes(b"\n".join(reversed(_poses(3))))
    with pytest.raises(ReplayFileError, match="backwards"):
        ReplayDevice(backwards)
    empty = tmp_path / "empty.jsonl"
    empty.write_bytes(b"")
    with pytest.raises(ReplayFileError, match="no pose"):
        ReplayDevice(empty)
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"this is not mcap")
    with pytest.raises(ReplayFileError):
        ReplayDevice(junk)


@pytest.mark.skipif(ctypes.util.find_library("HD") is not None, reason="libHD is installed here")
def test_openhaptics_missing_library_named() -> None:
    with pytest.raises(
        DeviceUnavailable, match=r"libHD\.so not found: install the OpenHaptics SDK"
    ):
        load_libhd()
    with pytest.raises(DeviceUnavailable, match=r"libHD\.so not found"):
        load_libhd("/nonexistent/libHD.so")


def test_quaternion_from_matrix_round_trip() -> None:
    rng = np.random.default_rng(0)
    for _ in range(200):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        q = q if q[0] >= 0 else -q
        np.testing.assert_allclose(quat_wxyz_from_matrix(rotation_from_wxyz(q)), q, atol=1e-12)


def test_bridge_device_loop_asks_for_real_time_and_reports_a_refusal(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    """The device loop asks for SCHED_FIFO at ``rt_priority`` (as the server's loop does); a
    refusal is a warning in the log and ``rt_sched: false`` with its reason in every status
    line (the old bridge said so only in its log)."""
    import io

    import zenoh

    import haptics_bridge.bridge as bridge_mod
    from haptics_bridge.bridge import Bridge, BridgeConfig
    from server.protocol.realtime import RtSetup
    from server.pytest_plugin import free_port

    asked: list[int] = []

    def refuse(priority: int, cpu_latency_us: int = -1) -> RtSetup:
        asked.append(priority)
        return RtSetup(False, False, "SCHED_FIFO refused (test); it needs CAP_SYS_NICE")

    monkeypatch.setattr(bridge_mod, "request_realtime", refuse)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    peer = zenoh.open(conf)
    out = io.StringIO()
    try:
        cfg = BridgeConfig(connect=(endpoint,), duration_s=0.3, stats_period_s=0.05, rt_priority=7)
        with caplog.at_level("WARNING", logger="haptics_bridge"):
            stats = Bridge(SimOmni(SimOmniConfig(motion="hold")), cfg, out=out).run(
                threading.Event()
            )
    finally:
        peer.close()
    assert asked == [7]
    assert not stats.rt_sched and "refused" in stats.rt_detail
    lines = [json.loads(x.split(" ", 1)[1]) for x in out.getvalue().splitlines()]
    assert lines and all(r["rt_sched"] is False and "refused" in r["rt_detail"] for r in lines)
    assert any("refused" in r.getMessage() for r in caplog.records)


def test_bridge_renders_no_force_older_than_20_ms() -> None:
    """A killed server's link closes only after the kernel has freed its memory (12-61 ms
    measured): a force older than 20 ms is not rendered (the old bridge kept rendering the
    last force for 100 ms, and bench/faults.py saw the kill after 46-61 ms)."""
    from haptics_bridge.bridge import Bridge, BridgeConfig

    b = Bridge(SimOmni(SimOmniConfig(motion="hold")), BridgeConfig())
    b.stats.server_alive = True
    b._handle_force(encode_force(seq=1, f_N=[0.3, 0.4, 0.0], engaged=True), 10.0)
    assert np.linalg.norm(b._force_to_render(10.019)) == pytest.approx(0.5)
    assert not b._force_to_render(10.021).any()
    assert not b.stats.force_fresh
