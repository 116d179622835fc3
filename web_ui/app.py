"""The teleoperation page: ``start_ui(loop, config)`` serves it and keeps it live.

A viser server (loopback by default) with the shared scene and readouts, per-browser controls,
and one UI thread that reads the loop's newest snapshot at ``config.rate_hz`` and pushes it
in one ``server.atomic()`` batch. The UI never waits on the control loop: it only reads
immutable snapshots and queues commands.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np
import viser

from server.config import UiConfig
from web_ui.cameras import camera_presets
from web_ui.controls import ClientControls
from web_ui.frames import SceneFrame
from web_ui.layers import SceneLayers
from web_ui.link import ServerLink, UiView
from web_ui.page_script import ESTOP_KEY, install
from web_ui.readouts import STALE_S, AlarmNotifier, Readouts
from web_ui.scene import SceneView
from web_ui.session import Session
from web_ui.token import presented

log = logging.getLogger(__name__)

TEXT_HZ = 10.0
"""Readout text and plots refresh rate: faster than anyone reads, slower than the scene."""
CATCH_UP_PERIODS = 3
"""A UI thread held up (the GIL, a busy machine) by up to this many frames makes them up."""
SNAPSHOT_POLL_S = 0.002
NEAR_MM = 0.2
FAR_MM = 5000.0
READOUT_PANEL_WIDTH = 340


class MalformedClients(logging.Filter):
    """viser closes a browser connection whose message it cannot decode (random bytes, a
    text frame, an unknown type, missing fields), and websockets logs each such close with
    its full traceback: a hostile client could fill the log a traceback a frame. Installed
    on ``websockets.server``, this makes each one a count, and a one-line warning for the
    first and every 100th. Errors raised past the decoding (in the page's handlers) are
    logged as before."""

    def __init__(self) -> None:
        super().__init__()
        self.count = 0

    def filter(self, record: logging.LogRecord) -> bool:
        exc = record.exc_info[1] if record.exc_info else None
        if exc is None or not _in_decoding(exc.__traceback__):
            return True
        self.count += 1
        if self.count == 1 or self.count % 100 == 0:
            log.warning(
                "a browser sent a message the page cannot decode (%s: %s); its connection "
                "was closed (%d so far)",
                type(exc).__name__,
                str(exc)[:120],
                self.count,
            )
        return False


def _in_decoding(tb: Any) -> bool:
    """The error rose from viser's reading of a client's message: raised in its consumer
    (the frame-type check) or in the message's ``deserialize``, not in a handler."""
    names: list[str] = []
    while tb is not None:
        names.append(tb.tb_frame.f_code.co_name)
        tb = tb.tb_next
    if "_message_consumer" not in names:
        return False
    below = names[names.index("_message_consumer") + 1 :]
    return not below or below[0] == "deserialize"


MALFORMED = MalformedClients()
"""The process's one filter (the websockets logger is process-wide)."""


class UiHandle:
    """The running page: ``port`` is where it is served (viser moves on from a busy port)."""

    def __init__(
        self,
        server: viser.ViserServer,
        thread: _UiThread,
        session: Session,
        notifier: AlarmNotifier,
    ):
        self.server = server
        self.session = session
        self._thread = thread
        self._notifier = notifier

    @property
    def port(self) -> int:
        return self.server.get_port()

    @property
    def url(self) -> str:
        return f"http://{self.server.get_host()}:{self.port}"

    def stats(self) -> dict[str, float]:
        """UI thread numbers: frames pushed, their rate, frame times, states refused, notices
        shown."""
        return {
            **self._thread.stats(),
            "notified": float(self._notifier.notified),
            "malformed_clients": float(MALFORMED.count),
        }

    def info(self) -> dict[str, Any]:
        """What tests and benchmarks ask the page's process (``<prefix>/ui/<port>/info``)."""
        return {
            "port": self.port,
            "operator": self.session.operator,
            "clients": sorted(self.server.get_clients()),
            "stats": self.stats(),
        }

    def close(self) -> None:
        self._thread.stop()
        self.server.stop()


class _UiThread:
    """Pushes snapshots to the page at a fixed rate, in its own daemon thread."""

    def __init__(
        self,
        server: viser.ViserServer,
        loop: ServerLink,
        scene: SceneView,
        readouts: Readouts,
        notifier: AlarmNotifier,
        controls: dict[int, ClientControls],
        session: Session,
        rate_hz: float,
    ):
        self._server = server
        self._session = session
        self._loop = loop
        self._scene = scene
        self._readouts = readouts
        self._notifier = notifier
        self._controls = controls
        self._period = 1.0 / rate_hz
        self._text_every = max(1, round(rate_hz / TEXT_HZ))
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="web-ui", daemon=True)
        self._frames = 0
        self._frame_s: deque[float] = deque(maxlen=600)
        self._frame_lock = threading.Lock()
        """``stats`` reads the frame times from another thread (the page's info query): a
        deque iterated while appended to raises "deque mutated during iteration"."""
        self._stale = False
        self._t0 = time.perf_counter()

    def start(self) -> _UiThread:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)

    def stats(self) -> dict[str, float]:
        elapsed = time.perf_counter() - self._t0
        with self._frame_lock:
            frame = np.asarray(self._frame_s) if self._frame_s else np.zeros(1)
        return {
            "frames": float(self._frames),
            "hz": self._frames / elapsed if elapsed > 0 else 0.0,
            "frame_ms_p50": float(np.median(frame)) * 1e3,
            "frame_ms_p99": float(np.percentile(frame, 99)) * 1e3,
            "states_refused": float(self._loop.rejected),
        }

    def _run(self) -> None:
        last: UiView | None = None
        next_t = time.perf_counter()
        next_stale = 0.0
        while not self._stop.is_set():
            snap = self._loop.poll()
            if snap is None or snap is last:  # Nothing new: keep this frame's slot, look again.
                now = time.monotonic()
                if snap is not None and now - snap.received_s > STALE_S and now >= next_stale:
                    next_stale = now + 1.0 / TEXT_HZ
                    try:
                        self._push_stale(snap, now - snap.received_s)
                    except Exception:
                        log.exception("web UI stale frame failed")
                self._stop.wait(SNAPSHOT_POLL_S)
                continue
            if self._stale:
                self._stale = False
                self._for_each_client(lambda c: c.set_stale(None))
            started = time.perf_counter()
            try:
                self._push(snap)
            except Exception:  # A drawing bug must not stop the page updating.
                log.exception("web UI frame failed")
            last = snap
            self._frames += 1
            with self._frame_lock:
                self._frame_s.append(time.perf_counter() - started)
            next_t += self._period
            delay = next_t - time.perf_counter()
            if delay < -CATCH_UP_PERIODS * self._period:
                next_t = time.perf_counter()  # Far behind: keep the rate, drop the backlog.
            self._stop.wait(max(delay, 0.0))

    def _for_each_client(self, fn: Callable[[ClientControls], None]) -> None:
        connected = self._server.get_clients()
        for client_id, controls in list(self._controls.items()):
            if client_id in connected:  # Disconnecting: its handles are gone.
                with controls.client.atomic():
                    fn(controls)

    def _free_a_dead_seat(self) -> None:
        """The operator's browser is gone but kept the seat (viser saw it leave before its
        first camera message was handled, so no disconnect callback came): release it, so
        the next browser gets control. The operator is read first: viser lists a browser
        before its connect callback can make it the operator, so a live one is listed."""
        operator = self._session.operator
        if operator is not None and operator not in self._server.get_clients():
            log.warning("web UI: viewer %d left without a disconnect; control released", operator)
            self._session.leave(operator)

    def _push_stale(self, snap: UiView, age_s: float) -> None:
        """No state for a while: grey readouts with the data's age, and say so per browser."""
        self._free_a_dead_seat()
        self._stale = True
        with self._server.atomic():
            self._readouts.update(snap, stale_s=age_s)
        self._for_each_client(lambda c: c.set_stale(age_s))

    def _push(self, snap: UiView) -> None:
        text = self._frames % self._text_every == 0
        with self._server.atomic():
            self._scene.update(snap)
            self._readouts.sample(snap)
            if text:
                self._readouts.update(snap)
        self._notifier.update(snap)
        self._free_a_dead_seat()
        connected = self._server.get_clients()
        for client_id, controls in list(self._controls.items()):
            if client_id not in connected:  # Disconnecting: its handles are gone.
                continue
            try:
                with controls.client.atomic():
                    controls.sync(snap)
            except RuntimeError:
                # A browser that leaves while its controls are written: viser's disconnect
                # (its own thread) empties the client's message buffer under this write
                # ("deque mutated during iteration"). Only a live browser's error is a bug;
                # the others still get this frame.
                if client_id in self._server.get_clients():
                    raise
                log.info("web UI: viewer %d left during a frame", client_id)


def start_ui(
    loop: ServerLink, config: UiConfig | None = None, *, token: str | None = None
) -> UiHandle:
    """Serve the page for ``loop`` and start its UI thread; with ``token``, only browsers
    that present it may command (``web_ui/token.py``), the others are view-only."""
    config = config or UiConfig()
    ws_log = logging.getLogger("websockets.server")
    if MALFORMED not in ws_log.filters:
        ws_log.addFilter(MALFORMED)
    server = viser.ViserServer(
        host=config.host, port=config.port, label="SHER + I²RIS teleoperation", verbose=False
    )
    server.gui.configure_theme(
        control_layout="fixed", control_width="medium", show_share_button=False
    )
    frame = SceneFrame.eye_mm(loop.eye.port_world)
    presets = camera_presets(loop.eye, frame, frame.from_world(loop.snapshot.body_xpos[1:]))
    overview = presets["eye"]
    server.initial_camera.position = overview.position
    server.initial_camera.look_at = overview.look_at
    server.initial_camera.up = overview.up
    server.initial_camera.near = NEAR_MM
    server.initial_camera.far = FAR_MM

    scene = SceneView(server.scene, loop, frame)
    session = Session(loop.commands, token_required=token is not None)
    controls: dict[int, ClientControls] = {}

    def on_estop(event: viser.GuiEvent) -> None:
        reply = session.submit(event.client_id, "estop").result(timeout=1.0)
        if not reply["ok"] and event.client is not None:
            event.client.add_notification(
                "E-STOP refused", reply.get("error", ""), color="red", auto_close_seconds=10.0
            )

    panel = server.gui.add_panel()
    with panel.add_tab("Readouts", viser.Icon.ACTIVITY):
        readouts = Readouts(
            server.gui,
            loop,
            plot_window_s=config.plot_window_s,
            rate_hz=config.rate_hz,
            on_estop=on_estop,
        )
    panel.dock_left()
    panel.set_width(READOUT_PANEL_WIDTH)
    notifier = AlarmNotifier(server, loop.snapshot)

    estop = server.gui.add_command(
        "E-STOP", description="Stop all motion", hotkey=ESTOP_KEY, icon=viser.Icon.HAND_STOP
    )

    @estop.on_trigger
    def _(event: viser.CommandEvent) -> None:
        session.submit(event.client_id, "estop")

    def on_role_change(_: Any) -> None:
        connected = server.get_clients()
        for client_id, c in list(controls.items()):
            if client_id in connected:
                c.set_role(session.operator)

    session.on_change(on_role_change)

    # viser runs each (synchronous) connect and disconnect callback on its thread pool, so a
    # browser that leaves right after its first camera message (a quick reload, a hostile
    # client) may be seen leaving before its joining has run: it then joined a dead client,
    # which kept the operator's seat and left every later browser observing. Under
    # ``membership`` the later of the two sees the earlier: a join after its leave is undone.
    membership = threading.Lock()
    left_early: set[int] = set()

    @server.on_client_connect
    def _(client: viser.ClientHandle) -> None:
        install(client)
        client.camera.near = NEAR_MM
        client.camera.far = FAR_MM
        c = ClientControls(client, session, frame, presets, loop)
        SceneLayers(client)  # Its Scene fold: the layer toggles (web_ui/layers.py).
        trusted = token is None or presented(server, client.client_id, token)
        with membership:
            if client.client_id in left_early:
                left_early.discard(client.client_id)
                return
            controls[client.client_id] = c
            session.join(client.client_id, token_ok=trusted)
        c.set_role(session.operator)

    @server.on_client_disconnect
    def _(client: viser.ClientHandle) -> None:
        with membership:
            if controls.pop(client.client_id, None) is None:
                left_early.add(client.client_id)  # Its connect callback has not joined yet.
                return
            session.leave(client.client_id)

    thread = _UiThread(
        server, loop, scene, readouts, notifier, controls, session, config.rate_hz
    ).start()
    handle = UiHandle(server, thread, session, notifier)
    loop.serve_info(handle.port, handle.info)
    return handle
