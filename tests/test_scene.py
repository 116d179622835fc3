"""The scene and the plots (issue #32): labels that never overlap in a preset view, layer
toggles, the tip close-up, and charts that pause, zoom and show more channels.

The first tests need no browser: the labels' text boxes projected with each preset camera
(viser's field of view, its 12 px label em), the scene's layer groups, and the channel chart
on a real viser server fed real states. The browser tests share one real ``python -m server``
and its page's process (as ``make run`` starts them) and one 1280×720 page in Chromium: they
read the page's own scene tree and charts (viser exposes them to end-to-end tests as
``window.__viserSceneTree``, ``__viserMutable`` and ``__viserTestpoints``).
"""

from __future__ import annotations

import time
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
import viser

from server.client import SherClient
from server.loop import ControlLoop, to_state
from server.protocol import decode_state, encode_state
from server.pytest_plugin import free_port
from tests.test_console import Console, console, page, sher
from tests.test_web_ui import browser, chromium_path, open_page, wait_for
from web_ui.cameras import (
    OVERVIEW_FOV_DEG,
    TIP_CLOSEUP_MM,
    CameraPose,
    camera_presets,
    tip_closeup,
)
from web_ui.frames import SceneFrame
from web_ui.link import UiView, _Kinematics, view_of
from web_ui.plots import ChannelPlot, ForcePlot
from web_ui.scene import LAYER_GROUPS, SceneView, eye_labels

__all__ = ["browser", "chromium_path", "console", "page", "sher"]  # The fixtures it uses.

SHOTS = Path("/tmp/shots")
FOV_DEG = OVERVIEW_FOV_DEG
"""viser's default vertical field of view, the one every browser's camera has."""
EM_PX = 12.0
"""A screen-sized label's em in CSS px (viser's LabelRenderer, font_screen_scale 1)."""
CHAR_EM = 0.62
"""A generous advance per character of viser's sans-serif label font (measured: about 0.46)."""
LINE_EM = 1.25
MIN_GAP_PX = 4.0
VIEWS_3D = {"1280x720": (620.0, 720.0), "1600x1000": (940.0, 1000.0)}
"""The 3D view between the panels (340 px readouts, 320 px controls) at both tested sizes."""


def view_of_loop(loop: ControlLoop) -> UiView:
    state = decode_state(encode_state(to_state(loop.snapshot)))
    return view_of(state, _Kinematics(loop.sim.model), time.monotonic(), loop.eye.center_eye)


@pytest.fixture(scope="module")
def home() -> tuple[ControlLoop, UiView]:
    loop = ControlLoop()
    loop.step(20)
    return loop, view_of_loop(loop)


def project(pose: CameraPose, p: np.ndarray, size: tuple[float, float]) -> tuple[np.ndarray, float]:
    """Pinhole projection as three.js does it: screen px (x right, y up) and depth."""
    w, h = size
    f = pose.look_at - pose.position
    f = f / np.linalg.norm(f)
    right = np.cross(f, pose.up)
    right /= np.linalg.norm(right)
    up = np.cross(right, f)
    v = p - pose.position
    depth = float(v @ f)
    s = h / 2 / np.tan(np.radians(FOV_DEG) / 2)
    return np.array([w / 2 + s * (v @ right) / depth, h / 2 + s * (v @ up) / depth]), depth


def text_box(text: str, anchor: str, at: np.ndarray) -> tuple[float, float, float, float]:
    """The padded text block viser draws (labelLayout.ts): (x0, y0, x1, y1), y up."""
    line = LINE_EM * EM_PX
    pad = 0.2 * line
    w, h = len(text) * CHAR_EM * EM_PX + pad, line + pad
    vertical, horizontal = anchor.split("-")
    x0 = {"left": 0.0, "center": -w / 2, "right": -w}[horizontal]
    y1 = {"top": 0.0, "center": h / 2, "bottom": h}[vertical]
    return at[0] + x0, at[1] + y1 - h, at[0] + x0 + w, at[1] + y1


def gap(a: tuple[float, ...], b: tuple[float, ...]) -> float:
    """Distance between two boxes along the axis that separates them most (< 0: overlap)."""
    return max(b[0] - a[2], a[0] - b[2], b[1] - a[3], a[1] - b[3])


def test_eye_labels_never_overlap_in_any_preset_view(home: tuple[ControlLoop, UiView]) -> None:
    """Each label's text box, placed by its anchor at its projected point: at least
    MIN_GAP_PX apart in the eye, microscope, side and overview presets and the tip close-up,
    at 1280×720 and 1600×1000 (the overview is the hard one: the eye is ~20 px there)."""
    loop, view = home
    frame = SceneFrame.eye_mm(loop.eye.port_world)
    fixed = camera_presets(loop.eye, frame, frame.from_world(view.body_xpos[1:]))
    presets: dict[str, CameraPose] = {str(name): pose for name, pose in fixed.items()}
    tip = frame.from_eye(view.scene_p(view.tip_p_eye))
    presets["tip"] = tip_closeup(tip, view.scene_dir(view.tip_dir))
    pivot = frame.from_world(loop.eye.center_world)
    labels = eye_labels(loop.eye, frame)
    assert {lb.text for lb in labels} == {"sclerotomy", "lens keep-out"}
    checked = 0
    for size_name, size in VIEWS_3D.items():
        for name, pose in presets.items():
            boxes = []
            for label in labels:
                at, depth = project(pose, pivot + label.position, size)
                box = text_box(label.text, label.anchor, at)
                on_screen = box[2] > 0 and box[0] < size[0] and box[3] > 0 and box[1] < size[1]
                if depth > 0 and on_screen:
                    boxes.append((label.text, box))
            for i, (a_text, a) in enumerate(boxes):
                for b_text, b in boxes[i + 1 :]:
                    checked += 1
                    assert gap(a, b) >= MIN_GAP_PX, (size_name, name, a_text, b_text, a, b)
    assert checked >= 8  # Both labels are in view in every fixed preset, at both sizes.


def test_the_layers_hang_from_their_groups(home: tuple[ControlLoop, UiView]) -> None:
    """What a browser can hide is under its layer's group node: a node outside would stay
    drawn when its box is unticked."""
    loop, view = home
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    try:
        link: Any = SimpleNamespace(config=loop.config, eye=loop.eye, sim=loop.sim, snapshot=view)
        scene = SceneView(server.scene, link, SceneFrame.eye_mm(loop.eye.port_world))
        assert scene.trail.name.startswith(LAYER_GROUPS["trail"] + "/")
        assert scene.vessel.name.startswith(LAYER_GROUPS["vessel"] + "/")
        assert {h.name.rsplit("/", 1)[0] for h in scene.labels.values()} == {LAYER_GROUPS["labels"]}
        # The goals are not the gizmo's: hiding the gizmo must not hide them.
        for handle in (scene.requested, scene.ghost):
            assert not handle.name.startswith(LAYER_GROUPS["gizmo"] + "/")
        assert not scene.tip_mark.name.startswith(tuple(g + "/" for g in LAYER_GROUPS.values()))
        from web_ui import controls

        source = Path(controls.__file__).read_text()
        assert f'"{LAYER_GROUPS["gizmo"]}/gizmo"' in source
        assert f'"{LAYER_GROUPS["preview"]}/preview"' in source
    finally:
        server.stop()


def test_the_channel_chart_records_every_channel_and_pauses(
    home: tuple[ControlLoop, UiView],
) -> None:
    """Real states through a real viser GUI: the chosen channel's chart carries its values,
    a channel chosen later shows its past at once, and a pause freezes every chart."""
    loop, _ = home
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    try:
        link: Any = SimpleNamespace(config=loop.config)
        force = ForcePlot(
            server.gui,
            "tip mN",
            loop.config.safety.tip_force_mN,
            window_s=2.0,
            sample_hz=10.0,
            stroke="#000",
        )
        plot = ChannelPlot(server.gui, link, window_s=2.0, sample_hz=10.0, also=(force,))
        assert list(plot.handles) == [
            "RCM error (µm)",
            "Tip depth (mm)",
            "Eye angle (°)",
            "Joints (% of range)",
        ]
        loop.commands.set_goal([0.0, 1.0, -4.0])
        views = []
        for _ in range(12):
            loop.step(120)  # 0.12 s: every state is a sample (10 Hz).
            views.append(view_of_loop(loop))
            plot.push(views[-1])
            force.push(views[-1].t, views[-1].tip_force_mN)
        now = views[-1].t
        plot.refresh(now)
        force.refresh(now)
        rcm = plot.handles["RCM error (µm)"]
        assert rcm.visible and not plot.handles["Joints (% of range)"].visible
        assert rcm.data[1][-1] == pytest.approx(views[-1].rcm_err_mm * 1e3)
        plot.choice.value = "Joints (% of range)"
        joints = plot.handles["Joints (% of range)"]
        assert joints.visible and not rcm.visible
        lo, hi = np.array(loop.config.robot.lower()), np.array(loop.config.robot.upper())
        newest = 100 * (views[-1].q - lo) / (hi - lo)
        assert np.allclose([s[-1] for s in joints.data[1:]], newest)
        assert len(joints.data) == 8 and joints.data[0][-1] == pytest.approx(0.0)
        # A channel chosen now has its past already: depth past the port, retina distance.
        plot.choice.value = "Tip depth (mm)"
        depth = plot.handles["Tip depth (mm)"]
        assert depth.visible and not joints.visible
        assert depth.data[1][-1] == pytest.approx(np.linalg.norm(views[-1].tip_p_eye) * 1e3)
        assert depth.data[2][-1] == pytest.approx(views[-1].state.retina_dist_mm)
        assert np.ptp(depth.data[1][-10:]) > 0.5  # The tip went deeper over these states.
        # Paused: nothing is sent, neither the channel's chart nor the force chart.
        plot.pause.value = True
        frozen, frozen_force = depth.data, force.handle.data
        for _ in range(3):
            loop.step(120)
            v = view_of_loop(loop)
            plot.push(v)
            force.push(v.t, v.tip_force_mN)
            plot.refresh(v.t)
            force.refresh(v.t)
        assert depth.data is frozen and force.handle.data is frozen_force
        plot.pause.value = False  # The newest window at once.
        assert depth.data is not frozen and force.handle.data is not frozen_force
        assert depth.data[0][-1] == pytest.approx(0.0)
    finally:
        server.stop()


# --- In Chromium, against a real server ----------------------------------------------------


SHOWN = """names => {
  const tree = window.__viserSceneTree.getState();
  return names.map(n => tree[n] === undefined ? null : tree[n].effectiveVisibility !== false);
}"""
"""Whether each named node is drawn in this page (its own and its parents' visibility)."""

LAYER_NODES = {
    "Gizmo": "/goal/gizmo",
    "Labels": "/eye/labels/port",
    "Path preview": "/trajectory/preview",
    "Trail": "/trail/line",
    "Vessel": "/eye/vessel/centreline",
}
KEPT = ["/tip", "/tip_mark", "/goals/requested", "/goals/shaped", "/eye/globe"]
"""Nodes no layer box may hide."""


def shown(page: Any, names: list[str]) -> list[bool | None]:
    return page.evaluate(SHOWN, names)


def tick(page: Any, label: str) -> None:
    """Click a checkbox by its label (dispatched: a real click waits for the software
    renderer's slow frames to see the panel stand still, seconds each)."""
    page.get_by_text(label, exact=True).locator("xpath=../../..").locator("input").dispatch_event(
        "click"
    )


def scene_fold(page: Any) -> None:
    box = page.get_by_text("Vessel", exact=True)
    if not box.is_visible():
        page.get_by_text("Scene", exact=True).click()
    box.wait_for()


@pytest.mark.browser
@pytest.mark.process
def test_layer_boxes_hide_their_nodes_in_this_browser_only(
    browser: Any, page: Any, console: Console
) -> None:
    """Each box of the Scene fold hides its layer's nodes in this page and nothing else,
    an observer's page still draws them, and ticking it again draws them again."""
    scene_fold(page)
    names = list(LAYER_NODES.values())
    wait_for(lambda: shown(page, names) == [True] * len(names), 20.0, "every layer drawn")
    before = page.screenshot()
    try:
        # One box after the other: each hides its own nodes, and nothing else.
        for k, (label, node) in enumerate(LAYER_NODES.items()):
            tick(page, label)
            wait_for(lambda node=node: shown(page, [node]) == [False], 10.0, f"{label} hidden")
            rest = names[k + 1 :] + KEPT
            assert shown(page, rest) == [True] * len(rest), label
        time.sleep(1.0)
        changed = _view_diff(before, page.screenshot())
        assert changed > 1000, changed  # Really gone from the 3D view (the gizmo, labels...).
        # Another browser (an observer: it has no gizmo) still draws every other layer.
        other = open_page(browser, console.ui, {"width": 640, "height": 480})
        try:
            observer = dict(zip(names, shown(other, names), strict=True))
        finally:
            other.context.close()
        assert observer.pop(LAYER_NODES["Gizmo"]) is False
        assert all(observer.values()), observer
    finally:
        for label, node in LAYER_NODES.items():
            if not shown(page, [node])[0]:
                tick(page, label)
    wait_for(lambda: shown(page, names) == [True] * len(names), 10.0, "every layer back")
    time.sleep(1.0)
    assert _view_diff(before, page.screenshot()) < 300  # As it was (the tip has not moved).


def _view_diff(a: bytes, b: bytes) -> int:
    """Pixels of the 3D view (between the panels) that differ by more than a fifth."""
    import io

    from PIL import Image

    def view(png: bytes) -> np.ndarray:
        img = np.asarray(Image.open(io.BytesIO(png)).convert("L"), dtype=float)
        return img[:, 360:940]

    return int(np.count_nonzero(np.abs(view(a) - view(b)) > 50))


CAMERA_TO_TIP = """() => {
  const m = window.__viserMutable;
  const tip = m.nodeRefFromName["/tip"];
  if (!m.camera || !tip) return null;
  tip.updateWorldMatrix(true, false);
  m.camera.updateMatrixWorld();
  const e = tip.matrixWorld.elements, c = m.camera.matrixWorld.elements;
  const v = [e[12] - c[12], e[13] - c[13], e[14] - c[14]];
  const d = Math.hypot(v[0], v[1], v[2]);
  const ahead = -(v[0] * c[8] + v[1] * c[9] + v[2] * c[10]) / d;  // cos(angle off axis)
  return [d, Math.acos(Math.min(1, ahead)) * 180 / Math.PI];
}"""
"""The camera's distance from the tip in this page (scene mm: the three.js world is the
scene, turned) and how far off the view's axis the tip is, degrees."""


def camera_to_tip(page: Any) -> tuple[float, float]:
    d, off = page.evaluate(CAMERA_TO_TIP)
    return d, off


@pytest.mark.browser
@pytest.mark.process
def test_the_tip_closeup_sits_by_the_tip_and_follows_it(page: Any, sher: SherClient) -> None:
    """Tip, beside Microscope: the camera a few mm from the tip, still there after the tip
    has moved 4 mm, and Follow tip ticked; another preset ends it."""
    assert camera_to_tip(page)[0] > 3 * TIP_CLOSEUP_MM  # The default Eye view.
    buttons = page.get_by_role("button", name="Microscope").locator("xpath=..")
    assert "Tip" in buttons.inner_text()
    page.get_by_role("button", name="Tip", exact=True).click()
    wait_for(lambda: abs(camera_to_tip(page)[0] - TIP_CLOSEUP_MM) < 0.1, 10.0, "the close-up")
    assert camera_to_tip(page)[1] < 1.0  # Looking at the tip.
    start = np.array(sher.state.tip.p_eye_mm)
    sher.goal([0.0, 1.0, -5.5])
    final = sher.wait_reached(tol_mm=0.05, timeout=60)
    assert np.linalg.norm(np.array(final.tip.p_eye_mm) - start) > 3.5

    # Following puts the camera at the tip plus its offset from its look-at point, looking at
    # the tip. Left behind, it would look at where the tip was, some 60 deg off the tip now
    # (the page may take a few frames to catch up).
    def on_tip() -> tuple[float, float] | None:
        distance, off_axis = camera_to_tip(page)
        return (distance, off_axis) if off_axis < 8.0 else None

    distance, _ = wait_for(on_tip, 10.0, "the camera on the tip")
    assert distance == pytest.approx(TIP_CLOSEUP_MM, abs=0.5)
    follow = page.get_by_text("Follow tip", exact=True).locator("xpath=../../..")
    assert follow.locator("input").is_checked()
    SHOTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(SHOTS / "tip_closeup.png"))
    scene_fold(page)  # The same without the gizmo, which is big at this range.
    tick(page, "Gizmo")
    wait_for(lambda: shown(page, [LAYER_NODES["Gizmo"]]) == [False], 10.0, "the gizmo hidden")
    time.sleep(1.0)
    page.screenshot(path=str(SHOTS / "tip_closeup_no_gizmo.png"))
    tick(page, "Gizmo")
    wait_for(lambda: shown(page, [LAYER_NODES["Gizmo"]]) == [True], 10.0, "the gizmo back")
    page.get_by_role("button", name="Eye", exact=True).click()
    wait_for(lambda: camera_to_tip(page)[0] > 3 * TIP_CLOSEUP_MM, 10.0, "the eye view")
    assert not follow.locator("input").is_checked()


CHARTS = """() => {
  const charts = Object.values((window.__viserTestpoints || {}).uplots || {});
  return charts.map(c => ({
    labels: c.chart.series.slice(1).map(s => s.label),
    x: [c.chart.scales.x.min, c.chart.scales.x.max],
    last: c.chart.data[1][c.chart.data[1].length - 1],
    head: Array.from(c.chart.data[1].slice(-5)),
    created: c.createCount,
  }));
}"""


def chart(page: Any, first_label: str) -> dict[str, Any] | None:
    """The page's chart whose first series is ``first_label`` (None: not drawn)."""
    for c in page.evaluate(CHARTS):
        if c["labels"] and c["labels"][0] == first_label:
            return c
    return None


def tip_chart(page: Any) -> dict[str, Any]:
    c = chart(page, "tip mN")
    assert c is not None
    return c


@pytest.mark.browser
@pytest.mark.process
def test_plots_pause_zoom_and_show_a_chosen_channel(page: Any, sher: SherClient) -> None:
    """The Plot dropdown swaps the channel chart; drag zooms a chart and the zoom outlives
    data updates; double-click zooms out; Pause plots freezes the charts' data."""
    tip = wait_for(lambda: chart(page, "tip mN"), 20.0, "the tip force chart")
    assert tip["x"] == pytest.approx([-10.0, 0.0], abs=0.05)
    wait_for(lambda: chart(page, "RCM error µm"), 20.0, "the RCM error chart (the first)")
    page.get_by_role("combobox", name="Plot").click()
    page.get_by_role("option", name="Joints (% of range)").click()
    wait_for(lambda: chart(page, "q1 (y stage)"), 20.0, "the joints chart")
    assert chart(page, "RCM error µm") is None  # Only the chosen channel is drawn.
    # Zoom: drag across the middle of the tip force chart.
    over = page.locator(".u-over").first
    over.scroll_into_view_if_needed()
    box = over.bounding_box()
    y = box["y"] + box["height"] / 2
    page.mouse.move(box["x"] + 0.3 * box["width"], y)
    page.mouse.down()
    page.mouse.move(box["x"] + 0.5 * box["width"], y, steps=8)
    page.mouse.move(box["x"] + 0.7 * box["width"], y, steps=8)
    page.mouse.up()
    zoomed = wait_for(
        lambda: (c := chart(page, "tip mN")) and c["x"][1] - c["x"][0] < 6.0 and c, 5.0, "zoom"
    )
    assert -9.5 < zoomed["x"][0] < zoomed["x"][1] < -0.5
    time.sleep(1.0)  # Ten data updates later the zoom holds.
    assert tip_chart(page)["x"] == pytest.approx(zoomed["x"], abs=1e-6)
    # Pause: the charts' data stop changing (the force is noisy: it changes every update).
    page.get_by_text("Pause plots", exact=True).click()
    time.sleep(0.5)
    paused = tip_chart(page)["head"]
    time.sleep(1.5)
    assert tip_chart(page)["head"] == paused
    page.get_by_text("Pause plots", exact=True).click()
    wait_for(lambda: tip_chart(page)["head"] != paused, 5.0, "live again")
    page.mouse.dblclick(box["x"] + 0.5 * box["width"], y)
    wait_for(
        lambda: tip_chart(page)["x"] == pytest.approx([-10.0, 0.0], abs=0.05),
        5.0,
        "zoomed out",
    )


@pytest.mark.browser
@pytest.mark.process
def test_a_paths_preview_goes_when_its_run_ends(page: Any, sher: SherClient) -> None:
    """The orange preview is drawn while a path runs and goes once the run is done (the
    spiral's stayed after its run), and comes back when a path is chosen, also while the
    finished run is still held (before, it was hidden again every frame until Stop)."""
    preview = LAYER_NODES["Path preview"]
    sher.max_speed(20.0)  # A quick run.
    try:
        sher.trajectory("line")
        sher.wait_until(lambda s: s.trajectory.phase == "run", timeout=60)
        assert shown(page, [preview]) == [True]
        sher.wait_until(lambda s: s.trajectory.phase == "done", timeout=90)
        wait_for(lambda: shown(page, [preview]) == [False], 5.0, "the preview gone")
        assert shown(page, ["/tip", "/goals/requested"]) == [True, True]
        page.get_by_role("combobox", name="Path").click()
        page.get_by_role("option", name="arc").click()  # The done run still held.
        wait_for(lambda: shown(page, [preview]) == [True], 10.0, "the chosen path's preview")
        assert sher.state.trajectory.phase == "done"
        sher.stop_trajectory()
        time.sleep(0.5)
        assert shown(page, [preview]) == [True]  # The chosen path's, until it has run.
    finally:
        sher.stop_trajectory()
        sher.max_speed(5.0)
