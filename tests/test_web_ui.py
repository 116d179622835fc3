"""The teleoperation page: scene-frame maths and the operator gate, then the real viser page in
Debian's Chromium driven by Playwright against a live control loop.

The browser tests run the loop in this process with ``RealtimeDriver`` (at 250 Hz, so the
machine's two cores leave room for a software-rendering browser) and its Zenoh bus on a free
port; the page is its own process (``python -m web_ui``), a Zenoh client of that bus, as
``python -m server`` starts it. They run in file order and share one server: forces, numeric
goal and its readout, a goal in the lens and one far below the retina with the reasons the
page gives, render (screenshots at 1600×1000 and 1280×720), observer, E-STOP (click, Esc, and
Esc with the focus in a goal field), and the server stopped and restarted under the
page (stale data, then recovery). Last, ``python -m server`` itself, whose page's process is
killed under an open page and restarted.
"""

from __future__ import annotations

import io
import json
import math
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from server.app.bus import ZenohBus
from server.config import ServerConfig, UiConfig, ZenohConfig, merge
from server.loop import ControlLoop, RealtimeDriver, to_state
from server.protocol import decode_state, encode_state
from server.pytest_plugin import free_port
from server.safety import SafetyState
from web_ui import readouts
from web_ui.browser import CHROMIUM, CHROMIUM_ARGS
from web_ui.frames import SceneFrame, dir_from_quat, quat_from_dir, quat_multiply, quat_rotate
from web_ui.link import _Kinematics, view_of
from web_ui.process import UiProcess
from web_ui.session import Session

ARTIFACTS = Path(__file__).resolve().parent.parent / "artifacts"
LOOP_HZ = 250.0
VIEWPORT = {"width": 1600, "height": 1000}
LAPTOP = {"width": 1280, "height": 720}
PAGE_TIMEOUT_MS = 45_000


def wait_for(predicate: Callable[[], Any], timeout: float, what: str) -> Any:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


@dataclass
class Running:
    """A loop with its bus in this process, and the page's process connected to it."""

    loop: ControlLoop
    driver: RealtimeDriver
    bus: ZenohBus
    ui: UiProcess
    probe: zenoh.Session
    endpoint: str

    def stop_server(self) -> None:
        """Stop the loop and its bus (the page's process keeps running)."""
        self.driver.stop()
        self.bus.close()

    def start_server(self) -> None:
        """A new loop and bus on the same Zenoh endpoint: a server restart."""
        self.loop = make_loop()
        self.bus = ZenohBus(self.loop, ZenohConfig(listen=(self.endpoint,))).start()
        self.driver = RealtimeDriver(self.loop).start()

    def info(self) -> dict[str, Any]:
        return page_info(self.probe, self.ui)

    def close(self) -> None:
        self.ui.close()
        self.driver.stop()
        self.bus.close()
        self.probe.close()


def make_loop() -> ControlLoop:
    return ControlLoop(merge(ServerConfig(), {"loop": {"rate_hz": LOOP_HZ, "rt_priority": 0}}))


def page_info(probe: zenoh.Session, ui: UiProcess) -> dict[str, Any]:
    """The page process's own answer: operator, viewers, notices shown."""
    key = f"sher/ui/{ui.config.port}/info"
    deadline = time.monotonic() + 10.0  # The page declares it just after it serves.
    while time.monotonic() < deadline:
        for reply in probe.get(key, timeout=2.0):
            if reply.ok is not None:
                return json.loads(reply.ok.payload.to_bytes())
        time.sleep(0.1)
    raise AssertionError(f"no answer on {key}")


def probe_session(endpoint: str) -> zenoh.Session:
    """A peer that connects to ``endpoint`` only (for the page process's own answers)."""
    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("connect/endpoints", json.dumps([endpoint]))
    c.insert_json5("listen/endpoints", "[]")
    c.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(c)


def start_running() -> Running:
    zport = free_port()
    endpoint = f"tcp/127.0.0.1:{zport}"
    loop = make_loop()
    bus = ZenohBus(loop, ZenohConfig(listen=(endpoint,))).start()
    driver = RealtimeDriver(loop).start()
    ui = UiProcess(UiConfig(port=free_port()), connect=endpoint)
    running = Running(loop, driver, bus, ui, probe_session(endpoint), endpoint)
    try:
        ui.wait_ready()
    except Exception:
        running.close()
        raise
    return running


@pytest.fixture(scope="module")
def chromium_path() -> str:
    # The browser tests are part of `make test`: a missing browser is a failure, not a skip.
    if not (os.path.exists(CHROMIUM) or shutil.which("chromium")):
        pytest.fail(f"{CHROMIUM} is missing: apt-get install -y chromium (.ci/run does)")
    return CHROMIUM


@pytest.fixture(scope="module")
def running() -> Iterator[Running]:
    r = start_running()
    yield r
    r.close()


@pytest.fixture(scope="module")
def browser(chromium_path: str) -> Iterator[Any]:
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=chromium_path, args=CHROMIUM_ARGS)
        yield b
        b.close()


def open_page(browser: Any, ui: UiProcess, viewport: dict[str, int] = VIEWPORT) -> Any:
    """A new browser (own context), loaded until the readouts and controls are there."""
    page = browser.new_context(viewport=viewport).new_page()
    page.set_default_timeout(PAGE_TIMEOUT_MS)
    page.goto(ui.url)
    page.locator("#sher-banner").wait_for()
    page.get_by_role("button", name="Send goal").wait_for()
    # Software WebGL notice (expected under SwiftShader): close it so it does not cover the scene.
    notice = page.locator("#webgl-software-rendering .mantine-Notification-closeButton")
    if notice.count():
        notice.dispatch_event("click")
    return page


@pytest.fixture(scope="module")
def operator(browser: Any, running: Running) -> Any:
    page = open_page(browser, running.ui)
    page.get_by_text("Operator", exact=False).first.wait_for()
    # Control itself, not a word on the page: an observer's page reads "the operator" too.
    send = page.get_by_role("button", name="Send goal")
    wait_for(lambda: not send.is_disabled(), 30.0, "this page to hold control")
    return page


def goal_field(page: Any, label: str) -> Any:
    """The text input of the goal panel's field ``label`` (label > p > div > row)."""
    return page.get_by_text(label, exact=True).locator("xpath=../../..").locator("input")


def view_variance(png: bytes) -> float:
    """Pixel standard deviation of the middle of the window: the 3D view, between the panels,
    where the default camera puts the eye."""
    from PIL import Image

    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=float)
    h, w = img.shape[:2]
    return float(img[int(0.15 * h) : int(0.85 * h), int(0.4 * w) : int(0.6 * w)].std())


# --- no browser --------------------------------------------------------------------------
def test_scene_frame_maps_world_metres_to_eye_millimetres() -> None:
    port = np.array([0.0, 0.62, 0.17])
    page = SceneFrame.eye_mm(port)
    p_world = port + np.array([0.001, -0.002, -0.004])
    assert np.allclose(page.from_world(p_world), [1.0, -2.0, -4.0])
    assert np.allclose(page.to_eye_mm(page.from_world(p_world)), [1.0, -2.0, -4.0])
    # A scene drawn in world metres (other origin, other scale) gives the same eye-mm goal.
    metres = SceneFrame(origin_world=np.zeros(3), port_world=port, scale=1.0)
    assert np.allclose(metres.to_eye_mm(p_world), [1.0, -2.0, -4.0])


def test_goal_direction_round_trips_through_the_gizmo_orientation() -> None:
    rng = np.random.default_rng(7)
    for d in [np.array([0.0, 0.0, -1.0]), np.array([0.0, 0.0, 1.0]), *rng.normal(size=(20, 3))]:
        d = d / np.linalg.norm(d)
        q = quat_from_dir(d)
        assert np.isclose(np.linalg.norm(q), 1.0)
        assert np.allclose(dir_from_quat(q), d, atol=1e-9)
    q1, q2 = quat_from_dir([1.0, 0.0, 0.0]), quat_from_dir([0.0, 1.0, -1.0])
    v = np.array([0.3, -0.2, 0.5])
    assert np.allclose(quat_rotate(quat_multiply(q1, q2), v), quat_rotate(q1, quat_rotate(q2, v)))


def test_session_gate_forwards_only_the_operator_except_estop() -> None:
    loop = ControlLoop()
    session = Session(loop.commands)
    session.join(1)
    session.join(2)
    assert session.operator == 1
    assert not session.take(2)["ok"]
    refused = session.submit(2, "mode", {"mode": "gizmo"}).result(0.0)
    assert not refused["ok"] and "observing" in refused["error"]
    assert loop.commands.queue.empty()
    session.submit(1, "mode", {"mode": "gizmo"})
    session.submit(2, "estop")
    assert loop.commands.queue.qsize() == 2
    loop.step(1)
    cause = loop.arm.safety.status.events[-1].cause
    assert "observer, viewer 2" in cause, cause  # The E-STOP names who pressed it.
    session.leave(1)
    assert session.operator is None and session.take(2)["ok"]


def test_state_on_the_wire_gives_the_page_the_loops_scene() -> None:
    """The page sees the loop only through ``sher/state``: events by number, poses from q."""
    loop = ControlLoop()
    loop.commands.set_goal([0.5, 1.0, -4.0])
    loop.step(400)
    loop.commands.estop()
    loop.step(loop.config.loop.snapshot_every)
    snap = loop.snapshot
    wire = encode_state(to_state(snap))
    view = view_of(
        decode_state(wire), _Kinematics(loop.sim.model), time.monotonic(), loop.eye.center_eye
    )
    assert view.safety.state == SafetyState.ESTOP
    assert [e.seq for e in view.safety.events] == [e.seq for e in snap.safety.events[-8:]]
    assert view.safety.events[-1].to_state == SafetyState.ESTOP
    assert np.allclose(view.tip_p_eye, snap.tip_p_eye, atol=1e-12)
    # Body poses recomputed from q agree with the simulation's own.
    assert np.allclose(view.body_xpos, loop.sim.data.xpos, atol=1e-6)
    assert np.allclose(np.abs(np.sum(view.body_xquat * loop.sim.data.xquat, axis=1)), 1.0)


def test_the_page_draws_the_eye_where_it_is_and_the_task_score() -> None:
    """A turned eye: the globe's body (and its port) where the simulation has it, the tip
    drawn where it is in the world, and the vessel task's score in the panel."""
    loop = ControlLoop(merge(ServerConfig(), {"rcm": {"policy": "tracked"}}))
    loop.commands.set_goal([0.0, 0.0, -18.0])
    loop.step(3000)
    loop.commands.call("eye/motion", {"motion": "saccade"})
    loop.commands.call("task/start", {"fixture": True})
    loop.step(1500)
    snap = loop.snapshot
    view = view_of(
        decode_state(encode_state(to_state(snap))),
        _Kinematics(loop.sim.model),
        time.monotonic(),
        loop.eye.center_eye,
    )
    eye = loop.sim.model.body("eye").id
    assert np.allclose(view.body_xpos, loop.sim.data.xpos, atol=1e-6)
    assert np.allclose(abs(float(view.body_xquat[eye] @ loop.sim.data.xquat[eye])), 1.0)
    assert np.degrees(np.arccos((np.trace(view.eye_R) - 1) / 2)) > 3.0
    tip_world = view.scene_p(view.tip_p_eye) + loop.eye.port_world
    assert np.allclose(tip_world, loop.sim.tip()[0], atol=1e-6)
    assert np.allclose(view.eye_p(view.scene_p(view.goal_p_eye)), view.goal_p_eye, atol=1e-12)
    html = readouts.task_html(view)
    assert 'data-active="1"' in html and "fixture on" in html
    assert "tracked" in readouts.eye_html(view)


def test_the_input_row_names_what_was_not_used_once_there_is_any() -> None:
    """A quiet input reads state, age and rejections; poses missed, shed by a flood or of
    another stream appear once there are any (each has an id for scripts)."""
    import msgspec

    loop = ControlLoop(ServerConfig())
    loop.step(10)
    quiet = decode_state(encode_state(to_state(loop.snapshot))).input
    html = readouts.input_html(quiet)
    assert f"{quiet.rejected} rejected" in html
    assert not any(w in html for w in ("missed", "shed", "foreign"))
    flooded = msgspec.structs.replace(quiet, missed=3, shed=136, foreign=60_026)
    html = readouts.input_html(flooded)
    for name, n in (("missed", 3), ("shed", 136), ("foreign", 60_026)):
        assert f'<span id="sher-input-{name}">{n} {name}</span>' in html


def test_a_browser_that_leaves_at_once_does_not_keep_the_operators_seat() -> None:
    """Twenty browsers that close right after their first camera message (a quick reload):
    viser may run a leaving browser's disconnect callback before its connect callback. None
    of them may stay the operator, and the next real browser gets control. Before, a dead
    client kept the seat and every later browser was an observer."""
    import msgspec
    import viser
    from viser import _messages
    from websockets.sync.client import connect
    from websockets.typing import Subprotocol

    r = start_running()
    try:
        url = f"ws://127.0.0.1:{r.ui.config.port}"
        protocol = [Subprotocol(f"viser-v{viser.__version__}")]
        camera = _messages.ViewerCameraMessage(
            (1.0, 0.0, 0.0, 0.0), (40.0, 30.0, 20.0), 1.3, 0.2, 5000.0, 720, 1280,
            (0.0, 0.0, -4.0), (0.0, 0.0, 1.0),
        )  # fmt: skip
        hello = msgspec.msgpack.encode(camera.as_serializable_dict())
        for _ in range(20):
            with connect(url, subprotocols=protocol) as ws:
                ws.send(hello)
        wait_for(lambda: not r.info()["clients"], 20.0, "every quick browser gone")
        time.sleep(1.0)  # Let any late connect callback run.
        assert r.info()["operator"] is None
        with connect(url, subprotocols=protocol) as ws:
            ws.send(hello)
            wait_for(lambda: r.info()["operator"] is not None, 20.0, "the next browser's control")
            assert r.info()["clients"] == [r.info()["operator"]]
    finally:
        r.close()


def test_the_recording_row_shows_why_a_recording_stopped_by_itself() -> None:
    assert readouts.recording_html("/data/a.mcap", None) == "/data/a.mcap"
    assert readouts.recording_html(None, None) == "—"
    why = "/data/<a>.mcap stopped: OSError: [Errno 28] No space left on device"
    html = readouts.recording_html(None, why)
    assert 'id="sher-recording-error"' in html and "&lt;a&gt;.mcap stopped" in html
    assert readouts.recording_html("/data/b.mcap", why) == "/data/b.mcap"  # A new one runs.


def test_malformed_browser_messages_are_counted_and_the_page_lives_on(running: Running) -> None:
    """Eight kinds of message viser cannot decode, each on its own connection: each closes
    its connection and is counted (``malformed_clients``) instead of a traceback in the
    log, and the page's process keeps serving (a well-formed viewer is seen after)."""
    import msgspec
    import viser
    from viser import _messages
    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect
    from websockets.typing import Subprotocol

    pack = msgspec.msgpack.encode
    frames: list[bytes | str] = [
        bytes(range(256)) * 3,
        b"\xc1",
        pack({"type": "Nope", "junk": [1, 2]}),
        pack({"junk": 1}),
        pack([1, 2, 3]),
        "a text frame",
        pack({"type": "ViewerCameraMessage", "wxyz": "abc"}),
        pack({"type": "GuiUpdateMessage", "updates": {"value": 1}}),
    ]
    url = f"ws://127.0.0.1:{running.ui.config.port}"
    protocol = [Subprotocol(f"viser-v{viser.__version__}")]
    before = running.info()["stats"]["malformed_clients"]
    for frame in frames:
        with connect(url, subprotocols=protocol) as ws:
            ws.send(frame)
            with pytest.raises(ConnectionClosed):  # viser's close, after what it had sent.
                while True:
                    ws.recv(timeout=10.0)
    wait_for(
        lambda: running.info()["stats"]["malformed_clients"] - before == len(frames),
        10.0,
        "every malformed message counted",
    )
    with connect(url, subprotocols=protocol) as ws:
        camera = _messages.ViewerCameraMessage(
            (1.0, 0.0, 0.0, 0.0), (40.0, 30.0, 20.0), 1.3, 0.2, 5000.0, 720, 1280,
            (0.0, 0.0, -4.0), (0.0, 0.0, 1.0),
        )  # fmt: skip
        ws.send(pack(camera.as_serializable_dict()))
        wait_for(lambda: len(running.info()["clients"]) >= 1, 10.0, "a viewer after them")


def test_gizmo_drag_over_viser_protocol_sets_the_goal_in_eye_mm() -> None:
    """A browser's gizmo messages (scene mm) become ``set_goal`` in eye-frame mm."""
    import msgspec
    import viser
    from viser import _messages
    from websockets.sync.client import connect
    from websockets.typing import Subprotocol

    r = start_running()
    loop = r.loop
    try:
        with connect(
            f"ws://127.0.0.1:{r.ui.config.port}",
            subprotocols=[Subprotocol(f"viser-v{viser.__version__}")],
        ) as ws:

            def send(message: _messages.Message) -> None:
                ws.send(msgspec.msgpack.encode(message.as_serializable_dict()))

            send(
                _messages.ViewerCameraMessage(
                    (1.0, 0.0, 0.0, 0.0),
                    (40.0, 30.0, 20.0),
                    1.3,
                    0.2,
                    5000.0,
                    720,
                    1280,
                    (0.0, 0.0, -4.0),
                    (0.0, 0.0, 1.0),
                )
            )
            wait_for(lambda: r.info()["operator"] is not None, 10.0, "the viewer to get control")
            owner = str(r.info()["operator"])
            target_mm = loop.snapshot.tip_p_eye * 1e3 + np.array([0.6, -0.4, -0.8])
            w, x, y, z = (float(v) for v in quat_from_dir([0.0, 0.3, -1.0]))
            px, py, pz = (float(v) for v in target_mm)
            send(_messages.TransformControlsDragStartMessage("/goal/gizmo", owner=owner))
            send(
                _messages.TransformControlsUpdateMessage(
                    "/goal/gizmo", (w, x, y, z), (px, py, pz), owner=owner
                )
            )
            send(_messages.TransformControlsDragEndMessage("/goal/gizmo", owner=owner))

            def goal_arrived() -> bool:
                snap = loop.snapshot
                return snap.mode == "gizmo" and bool(
                    np.allclose(snap.requested_p_eye * 1e3, target_mm, atol=1e-6)
                )

            wait_for(goal_arrived, 10.0, "the gizmo goal to reach the loop")
            d = np.array([0.0, 0.3, -1.0]) / np.linalg.norm([0.0, 0.3, -1.0])
            assert np.allclose(loop.snapshot.requested_dir, d, atol=1e-6)
    finally:
        r.close()


# --- browser -----------------------------------------------------------------------------
@pytest.mark.browser
def test_panel_shows_the_forces(operator: Any, running: Running) -> None:
    loop = running.loop
    for key, band in (("tip", 10.0), ("sclera", 60.0)):
        text = operator.locator(f"#sher-{key}-force").inner_text()
        match = re.fullmatch(r"(\d+\.\d+) mN", text.strip())
        assert match, f"{key} force readout is {text!r}"
        shown = float(match.group(1))
        actual = getattr(loop.snapshot, f"{key}_force_mN")
        assert math.isfinite(actual) and abs(shown - actual) < band
    assert "warn 5" in operator.locator("#sher-tip-force").locator("xpath=..").inner_text()


def send_goal(page: Any, goal_mm: Any) -> None:
    goal_field(page, "Position mm").fill(", ".join(f"{x:.2f}" for x in goal_mm))
    time.sleep(0.5)  # The page throttles value messages (50 ms); let them land first.
    page.get_by_role("button", name="Send goal").click()


def page_and_loop(page: Any, running: Running) -> str:
    """What the page shows against what the loop has, for a failure's message."""
    snap = running.loop.snapshot
    banner = page.locator("#sher-banner")
    reasons = page.locator("#sher-goal-reasons")
    shown = reasons.inner_text() if reasons.count() else "(none)"
    return (
        f"page: state {banner.get_attribute('data-state')} at t={banner.get_attribute('data-t')}"
        f", reasons {shown!r} (visible {reasons.first.is_visible() if reasons.count() else 0})"
        f"; loop: t={snap.t:.1f} {snap.safety.state.name} mods {snap.modifications}"
        f"; ui {ui_info(running)}"
    )


def ui_info(running: Running) -> Any:
    try:
        return running.info()
    except AssertionError as e:
        return str(e)


def shown_row(page: Any, row: str) -> np.ndarray:
    """A row of the goal panel (requested, shaped, tip) as numbers, mm."""
    cells = page.locator(f"#sher-goal-{row} td").all_inner_texts()[1:]
    return np.array([float(c) for c in cells])


@pytest.mark.browser
def test_numeric_goal_moves_the_tip_and_its_readout(operator: Any, running: Running) -> None:
    loop = running.loop
    start = loop.snapshot.tip_p_eye * 1e3
    goal = np.round(start + np.array([0.8, 0.0, -0.6]), 2)
    send_goal(operator, goal)

    def closer() -> bool:
        tip = loop.snapshot.tip_p_eye * 1e3
        return bool(np.linalg.norm(tip - goal) < 0.3 * np.linalg.norm(start - goal))

    wait_for(closer, 20.0, "the tip to move toward the numeric goal")
    assert loop.snapshot.mode == "gizmo"
    requested = loop.snapshot.requested_p_eye * 1e3
    assert np.allclose(requested, goal, atol=2e-3)
    # The page's readout follows: requested as typed, the tip where the loop has it.
    wait_for(
        lambda: np.allclose(shown_row(operator, "requested"), goal, atol=0.006),
        10.0,
        "the requested goal readout",
    )
    wait_for(
        lambda: np.allclose(shown_row(operator, "tip"), goal, atol=0.05),
        20.0,
        "the tip readout to reach the goal",
    )
    assert operator.locator("#sher-goal-reasons").inner_text().strip() == "goal as requested"


@pytest.mark.browser
def test_goal_in_the_lens_is_explained(operator: Any, running: Running) -> None:
    loop = running.loop
    eye = loop.eye
    # Inside the keep-out, between the port and the lens: shaping moves it 1.8 mm, onto the
    # keep-out's surface, where the tool stops (deeper in, the wrist meets a joint limit).
    lens_mm = np.array([-2.0, 0.0, -4.5])
    M = eye.lens_metric(eye.config.lens_margin_m + loop.config.ik.shaping.goal_margin_m)
    assert np.linalg.norm((lens_mm * 1e-3 - (eye.lens_center_world - eye.port_world)) @ M) < 1
    send_goal(operator, lens_mm)
    reason = operator.locator('#sher-goal-reasons li[data-reason="lens"]')
    reason.wait_for()
    assert "outside the lens keep-out" in reason.inner_text()
    shaped, requested = shown_row(operator, "shaped"), shown_row(operator, "requested")
    assert np.allclose(requested, lens_mm, atol=0.006)
    gap = float(np.linalg.norm(shaped - requested))
    assert gap > 1.0  # The shaped goal sits on the keep-out's surface.
    shown_gap = operator.locator("#sher-goal-gap").inner_text()
    assert abs(float(re.findall(r"[\d.]+", shown_gap)[0]) - gap) < 0.02
    wait_for(
        lambda: np.linalg.norm(loop.snapshot.tip_p_eye * 1e3 - shaped) < 0.05,
        30.0,
        "the tip to stop at the shaped goal",
    )
    assert loop.snapshot.safety.state < SafetyState.HALT


@pytest.mark.browser
def test_goal_below_the_retina_asks_then_is_explained(operator: Any, running: Running) -> None:
    """A goal 30 mm deep (a typo for 3) is outside the eye: the page asks before sending, and
    once sent, says the tool is held above the retina."""
    loop = running.loop
    goal = np.array([0.0, 0.0, -30.0])
    before = loop.snapshot.requested_p_eye.copy()
    send_goal(operator, goal)
    notice = operator.locator(".mantine-Notification-root", has_text="Goal outside the eye")
    notice.first.wait_for()
    time.sleep(0.5)
    assert np.allclose(loop.snapshot.requested_p_eye, before)  # Not sent.
    operator.get_by_role("button", name="Send goal").click()  # Confirmed.
    wait_for(
        lambda: np.allclose(loop.snapshot.requested_p_eye * 1e3, goal, atol=1e-6),
        10.0,
        "the confirmed goal to reach the loop",
    )
    reason = operator.locator('#sher-goal-reasons li[data-reason="retina_margin"]')
    try:
        reason.wait_for()
    except Exception as e:  # Say what the page showed instead (once seen under CI's load).
        raise AssertionError(f"no retina_margin reason: {page_and_loop(operator, running)}") from e
    text = reason.inner_text()
    assert "held 0.30 mm above the retina" in text and "past it" in text
    # Back to a goal near home for the tests that follow.
    send_goal(operator, np.array([0.0, 0.0, -2.5]))
    try:
        wait_for(
            lambda: np.linalg.norm(loop.snapshot.tip_p_eye * 1e3 - [0.0, 0.0, -2.5]) < 0.1,
            30.0,
            "the tip back near home",
        )
    except AssertionError:
        snap = loop.snapshot
        raise AssertionError(
            f"{snap.safety.state.name} {snap.safety.latched} tip {snap.tip_p_eye * 1e3} "
            f"req {snap.requested_p_eye * 1e3} {snap.modifications} {snap.mode}"
        ) from None


@pytest.mark.browser
def test_page_renders_the_3d_scene(operator: Any, browser: Any, running: Running) -> None:
    canvas = operator.locator("canvas").first
    canvas.wait_for()
    time.sleep(3.0)  # Meshes arrive once; give the software renderer a few frames.
    png = operator.screenshot()
    ARTIFACTS.mkdir(exist_ok=True)
    (ARTIFACTS / "ui.png").write_bytes(png)
    (ARTIFACTS / "ui_1600x1000.png").write_bytes(png)
    std = view_variance(png)
    assert std > 12.0, f"the 3D view looks blank (pixel std {std:.1f})"


@pytest.mark.browser
def test_laptop_layout_keeps_the_essentials_in_view(browser: Any, running: Running) -> None:
    """At 1280×720: banner, E-STOP, forces and the whole eye in view, nothing scrolled."""
    page = open_page(browser, running.ui, LAPTOP)
    time.sleep(3.0)
    ARTIFACTS.mkdir(exist_ok=True)
    (ARTIFACTS / "ui_1280x720.png").write_bytes(page.screenshot())

    def box(locator: Any) -> dict[str, float]:
        # The readouts are re-rendered ten times a second (Playwright's bounding_box() then
        # finds the element gone): ask the browser in one step.
        return locator.evaluate(
            "e => { const r = e.getBoundingClientRect();"
            " return {x: r.x, y: r.y, width: r.width, height: r.height}; }"
        )

    for what in ("#sher-banner", "#sher-tip-force", "#sher-sclera-force"):
        b = box(page.locator(what))
        assert b["y"] >= 0 and b["y"] + b["height"] <= LAPTOP["height"], what
    estop = box(page.get_by_role("button", name=re.compile("E-STOP")))
    assert 0 <= estop["y"] and estop["y"] + estop["height"] <= LAPTOP["height"]
    # The goal panel, the input chip, the eye's readout and its controls too (issue 32).
    for what in ("#sher-input-chip", "#sher-goal", "#sher-eye"):
        b = box(page.locator(what))
        assert b["y"] >= 0 and b["y"] + b["height"] <= LAPTOP["height"], what
    for label in ("Eye motion", "RCM policy", "Position mm"):
        b = box(page.get_by_text(label, exact=True).first)
        assert b["y"] >= 0 and b["y"] + b["height"] <= LAPTOP["height"], label
    # The 3D view sits between the panels, not under them.
    canvas = box(page.locator("canvas").first)
    banner = box(page.locator("#sher-banner"))
    controls = box(page.get_by_role("button", name="Send goal"))
    assert canvas["x"] >= banner["x"] + banner["width"] - 1
    assert canvas["x"] + canvas["width"] <= controls["x"] + 1
    page.context.close()


@pytest.mark.browser
def test_second_browser_is_an_observer(browser: Any, operator: Any, running: Running) -> None:
    loop, ui = running.loop, running.ui
    observer = open_page(browser, ui)
    observer.get_by_text("Observer", exact=False).first.wait_for()
    operator_id = running.info()["operator"]
    assert operator_id is not None
    for name in ("Send goal", "Start trajectory", "Reset", "Take control", "Start recording"):
        assert observer.get_by_role("button", name=name).is_disabled(), name
    # A stop is always safe: E-STOP stays live for observers (see docs/ui.md).
    assert not observer.get_by_role("button", name=re.compile("E-STOP")).is_disabled()
    # Observers read the operator's motion settings as text, not as a dead slider.
    assert not observer.get_by_label("Max speed mm/s").count()
    observer.get_by_text("set by the operator").wait_for()
    mode_before = loop.snapshot.mode
    requested_before = loop.snapshot.requested_p_eye.copy()
    observer.get_by_role("button", name="Start trajectory").click(force=True)
    observer.get_by_role("button", name="Send goal").click(force=True)
    time.sleep(1.0)
    assert loop.snapshot.mode == mode_before
    assert loop.snapshot.trajectory is None
    assert np.allclose(loop.snapshot.requested_p_eye, requested_before)
    # The operator's page is still live.
    assert not operator.get_by_role("button", name="Send goal").is_disabled()
    # The observer's E-STOP works and names who pressed it.
    observer.get_by_role("button", name=re.compile("E-STOP")).click()
    wait_for(lambda: loop.snapshot.safety.state == SafetyState.ESTOP, 10.0, "observer E-STOP")
    assert "observer, viewer" in loop.snapshot.safety.events[-1].cause
    operator.get_by_role("button", name="Reset").click()
    wait_for(lambda: loop.snapshot.safety.state < SafetyState.HALT, 10.0, "reset")
    observer.context.close()


def wait_reset(operator: Any, running: Running) -> None:
    operator.get_by_role("button", name="Reset").click()
    wait_for(lambda: running.loop.snapshot.safety.state < SafetyState.HALT, 10.0, "reset")
    operator.locator('#sher-banner:not([data-state="ESTOP"])').wait_for()


@pytest.mark.browser
def test_estop_click_and_hotkey(operator: Any, running: Running) -> None:
    loop = running.loop
    operator.get_by_role("button", name=re.compile("E-STOP")).click()
    operator.locator('#sher-banner[data-state="ESTOP"]').wait_for()
    assert loop.snapshot.safety.state == SafetyState.ESTOP
    # Exactly one notice for the one transition, however many states repeat it.
    notices = operator.locator(".mantine-Notification-root", has_text="→ ESTOP")
    notices.first.wait_for()
    count = notices.count()
    notified = running.info()["stats"]["notified"]
    time.sleep(2.0)  # 200 state messages, each carrying the event.
    # No more than there were: an earlier test's notice on this shared page may close
    # meanwhile (a fresh run saw 2, then 1); a flood would add one per state.
    assert notices.count() <= count
    assert running.info()["stats"]["notified"] == notified

    wait_reset(operator, running)
    before = running.info()["stats"]["notified"]
    operator.keyboard.press("Escape")
    wait_for(lambda: loop.snapshot.safety.state == SafetyState.ESTOP, 10.0, "E-STOP by hotkey")
    operator.locator('#sher-banner[data-state="ESTOP"]').wait_for()
    wait_for(lambda: running.info()["stats"]["notified"] > before, 10.0, "the E-STOP notice")
    time.sleep(1.0)
    # Reset (ESTOP → NORMAL) and the hotkey E-STOP: one notice each.
    assert running.info()["stats"]["notified"] == before + 1


@pytest.mark.browser
def test_estop_key_with_the_focus_in_a_goal_field(operator: Any, running: Running) -> None:
    """Right after typing a goal the focus is in a goal field, where viser's hotkeys are
    off: the page's own key handler still stops the robot."""
    loop = running.loop
    wait_reset(operator, running)
    field = goal_field(operator, "Position mm")
    field.fill("0.00, 1.00, -2.40")
    field.focus()
    assert operator.evaluate("() => document.activeElement.tagName") == "INPUT"
    operator.keyboard.press("Escape")
    wait_for(lambda: loop.snapshot.safety.state == SafetyState.ESTOP, 10.0, "E-STOP from input")
    operator.locator('#sher-banner[data-state="ESTOP"]').wait_for()
    assert operator.evaluate("() => window.__sherEscForwarded") >= 1
    wait_reset(operator, running)


@pytest.mark.browser
def test_stale_data_then_recovery_after_a_server_restart(operator: Any, running: Running) -> None:
    """The server stops: DISCONNECTED with the data's age, greyed readouts, the role line
    says so. A new server on the same endpoint: all live again, without a reload."""
    running.stop_server()
    banner = operator.locator('#sher-banner[data-state="DISCONNECTED"]')
    banner.wait_for()
    assert re.search(r"DISCONNECTED — data \d+\.\d s old", banner.inner_text())
    assert operator.locator("#sher-tip-force").get_attribute("data-stale") == "1"
    colour = operator.locator("#sher-tip-force").evaluate("e => getComputedStyle(e).color")
    assert colour == "rgb(128, 128, 128)"
    operator.get_by_text("DISCONNECTED: no state from the server").wait_for()
    time.sleep(1.5)
    assert "DISCONNECTED" in operator.locator("#sher-banner").inner_text()  # Ages, stays.

    running.start_server()
    operator.locator('#sher-banner[data-state="NORMAL"]').wait_for(timeout=30_000)
    assert operator.locator("#sher-tip-force").get_attribute("data-stale") == "0"
    operator.get_by_text("Operator", exact=False).first.wait_for()
    assert not operator.get_by_text("DISCONNECTED: no state").count()
    # Commands reach the new server.
    operator.get_by_role("button", name=re.compile("E-STOP")).click()
    wait_for(
        lambda: running.loop.snapshot.safety.state == SafetyState.ESTOP,
        10.0,
        "E-STOP after restart",
    )
    # The new run's transition is notified although its event numbers start again at 1.
    operator.locator(".mantine-Notification-root", has_text="NORMAL → ESTOP").first.wait_for()


# --- the page's process dies ----------------------------------------------------------------
def _make_run(tmp_path: Path) -> tuple[subprocess.Popen[bytes], Path, int]:
    """``python -m server`` as ``make run`` starts it (normal scheduling, free ports): the
    process, its log (stdout and stderr) and the page's port."""
    zport, uport = free_port(), free_port()
    log = tmp_path / "server.log"
    argv = [sys.executable, "-m", "server", "--zenoh-listen", f"tcp/127.0.0.1:{zport}"]
    argv += ["--port", str(uport), "--set", "loop.rt_priority=0"]
    with open(log, "w") as out:
        return subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT), log, uport


TIMELINE = """() => {
  const seen = window.__sherTimeline = {banner: 0, gate: 0, bar: 0};
  new MutationObserver(() => {
    const b = document.getElementById("sher-banner");
    const now = Date.now();
    if (b && b.closest('div[style*="pointer-events: none"]')) seen.gate = seen.gate || now;
    else if (b) seen.banner = now;
    if (document.getElementById("sher-page-dead")) seen.bar = seen.bar || now;
  }).observe(document.body, {subtree: true, childList: true, attributes: true});
}"""
"""When, in the page's wall clock, the banner last changed, viser gated the GUI (its socket
closed) and the PAGE DISCONNECTED bar came."""


def test_a_dead_page_process_is_restarted_and_the_open_page_comes_back(
    browser: Any, chromium_path: str, tmp_path: Path
) -> None:
    """``python -m server`` as ``make run`` starts it; kill -9 of its page's process: the
    server says so, starts a new one on the same port, and the page open in the browser
    reconnects by itself, live again (the loop never stopped)."""
    server, log, uport = _make_run(tmp_path)
    try:

        def ui_pids() -> list[int]:
            text = log.read_text()
            return [
                int(p) for p in re.findall(r"web UI: (?:starting .*|restarted) \(pid (\d+)", text)
            ]

        first = wait_for(ui_pids, 60.0, "the page's process")[0]
        url = f"http://127.0.0.1:{uport}"
        wait_for(lambda: _answers(url), 60.0, "the page")
        # A browser of its own, the one page in it, as a user has it.
        own = browser.browser_type.launch(executable_path=chromium_path, args=CHROMIUM_ARGS)
        page = own.new_context(viewport=VIEWPORT).new_page()
        page.set_default_timeout(PAGE_TIMEOUT_MS)
        page.goto(url)
        page.locator('#sher-banner[data-state="NORMAL"]').wait_for()

        banner = page.locator("#sher-banner")
        dead_bar = page.locator("#sher-page-dead")
        # A hung process (SIGSTOP): the socket stays open and the banner stops changing.
        os.kill(first, signal.SIGSTOP)
        try:
            dead_bar.wait_for(timeout=20_000)
            assert "no update for" in dead_bar.inner_text()
            # It reads, it never takes a click meant for a control under it (the E-STOP).
            events = "() => getComputedStyle(document.getElementById('sher-page-dead'))"
            assert page.evaluate(events + ".pointerEvents") == "none"
        finally:
            os.kill(first, signal.SIGCONT)
        dead_bar.wait_for(state="detached", timeout=20_000)  # Live again: the bar goes.
        t_kill = float(banner.get_attribute("data-t") or "nan")
        page.evaluate(TIMELINE)
        killed_s, killed_ms = time.monotonic(), time.time() * 1e3
        os.kill(first, signal.SIGKILL)
        # The page says so: viser's websocket closed, whatever the page is still drawing.
        dead_bar.wait_for(timeout=10_000)
        cause = dead_bar.get_attribute("data-cause")
        seen = page.evaluate("() => window.__sherTimeline")
        after = {k: round((v - killed_ms) / 1e3, 2) for k, v in seen.items() if v}
        print(
            f"\nPAGE DISCONNECTED ({cause}) {time.monotonic() - killed_s:.2f} s after kill -9; "
            f"in the page, s after the kill: {after}"
        )
        assert "connection to the page's process is lost" in dead_bar.inner_text()
        pids = wait_for(lambda: len(ui_pids()) > 1 and ui_pids(), 60.0, "a restart")
        assert pids[1] != first
        assert re.search(rf"pid {first}\) exited with -9; restarting it in 1 s", log.read_text())
        # The same browser page, not reloaded, shows the new process's live states (the
        # dead one's last frame stays on the page until the websocket is back).
        wait_for(
            lambda: float(banner.get_attribute("data-t") or "nan") > t_kill + 1.0,
            60.0,
            "live states on the open page",
        )
        page.locator('#sher-banner[data-state="NORMAL"]').wait_for(timeout=30_000)
        page.get_by_text("Operator", exact=False).first.wait_for()
        dead_bar.wait_for(state="detached", timeout=10_000)
        assert server.poll() is None
        own.close()
    finally:
        server.terminate()
        try:
            server.wait(timeout=15)
        except subprocess.TimeoutExpired:
            server.kill()
    # The server stopped its page's process (the restarted one) on its way out.
    assert wait_for(lambda: not _alive(pids[1]), 10.0, "the page's process to stop")


def test_the_page_process_goes_with_a_killed_server(tmp_path: Path) -> None:
    """kill -9 of ``python -m server``: its page's process does not live on, orphaned, on
    the page's port (a new server's page would move to the next port, and the README's URL
    would show the orphan); it exits, and the port is free again."""
    server, log, uport = _make_run(tmp_path)
    try:
        found = wait_for(
            lambda: re.search(r"web UI: starting .*\(pid (\d+)", log.read_text()), 60.0, "page"
        )
        ui_pid = int(found.group(1))
        wait_for(lambda: _answers(f"http://127.0.0.1:{uport}"), 60.0, "the page")
        server.kill()
        server.wait(timeout=10)
        wait_for(lambda: not _alive(ui_pid), 10.0, "the page's process to exit")
    finally:
        if server.poll() is None:
            server.kill()
    assert "the server that started this page has gone" in log.read_text()
    with socket.socket() as s:
        s.bind(("127.0.0.1", uport))  # Free again.


def test_a_page_process_that_keeps_dying_is_given_up_on(monkeypatch: pytest.MonkeyPatch) -> None:
    """A page that cannot start is not started for ever: after MAX_QUICK_RESTARTS quick deaths
    the watcher says so and stops."""
    import web_ui.process as process

    monkeypatch.setattr(process, "RESTART_DELAY_S", 0.01)
    # A setting the page's process refuses: it exits with 2 at once, every time.
    ui = UiProcess(
        UiConfig(port=free_port()), connect="tcp/127.0.0.1:1", config_args=("--set=ui.nope=1",)
    ).supervise()
    assert ui._watcher is not None
    ui._watcher.join(timeout=60.0)
    assert not ui._watcher.is_alive()
    assert ui.restarts == process.MAX_QUICK_RESTARTS
    assert ui._process.poll() == 2
    ui.close()


def _answers(url: str) -> bool:
    try:
        with urllib.request.urlopen(url, timeout=1.0):
            return True
    except OSError:
        return False


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True
