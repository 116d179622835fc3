"""One browser's control panel, goal gizmo and camera (client-scoped handles).

Each browser gets its own controls so that the operator's are live and everyone else's are
disabled. Callbacks stay small: they forward one command through ``Session.submit`` and, for
buttons, show the refusal if the loop answered with an error. ``sync`` (UI thread) mirrors
the loop's state back into the controls without fighting a user who is editing them.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import viser

from server.control.paths import make_path
from server.model.eye import EyeGeometry
from server.protocol import MAX_SPEED_RANGE_MM_S, MODES, MOTION_SCALE_RANGE, PATH_NAMES
from server.protocol.commands import EYE_MOTIONS, RCM_POLICIES
from server.safety import SafetyState
from web_ui.cameras import FOLLOW_OFFSET_MM, CameraPose, PresetName, tip_closeup_offset
from web_ui.fields import FieldError, format_vector, parse_vector
from web_ui.frames import SceneFrame, dir_from_quat, quat_from_dir
from web_ui.link import ServerLink, UiView
from web_ui.session import Session

USER_EDIT_GRACE_S = 0.6
"""A control the user touched this recently is not overwritten from the loop's state."""
GIZMO_SCALE_MM = 2.5
PRESET_LABELS: dict[str, PresetName] = {
    "Eye": "eye",
    "Microscope": "microscope",
    "Tip": "tip",
    "Side": "side",
    "Overview": "overview",
}
CONFIRM_S = 10.0
"""A goal outside the eye is sent only if Send goal is pressed again within this time."""
PREVIEW_RGB = (230, 120, 20)


_PATHS: dict[tuple[str, int], np.ndarray] = {}


def _path_points(name: str, eye: EyeGeometry) -> np.ndarray:
    """The built-in path's points in the eye frame, m (N, 3), made once per page."""
    key = (name, id(eye))
    if key not in _PATHS:
        _PATHS[key] = np.array([p.p_eye for p in make_path(name, eye)])
    return _PATHS[key]


def _sync(handle: Any, value: Any) -> None:
    """Show the loop's value unless the user edited this control a moment ago."""
    if handle.value != value and time.time() - handle.update_timestamp > USER_EDIT_GRACE_S:
        handle.value = value


POSITION_HINT = "x, y, z of the tip in the eye frame, mm; sent by Send goal"
DIRECTION_HINT = "x, y, z of the tool axis in the eye frame (any length); sent by Send goal"


COMMAND_TITLES = {
    "record/start": "Recording",
    "record/stop": "Recording",
    "eye/motion": "Eye motion",
    "rcm/policy": "RCM policy",
    "input/engage": "Engage",
    "input/switch": "Input",
    "task/start": "Vessel task",
    "task/stop": "Vessel task",
    "trajectory/start": "Trajectory",
}
"""Notice titles of the commands whose name does not read as one ("record/start"): a
refusal is "Recording: refused", with the reason below."""


class ClientControls:
    """The controls of one browser; ``set_role`` enables them for the operator only."""

    def __init__(
        self,
        client: viser.ClientHandle,
        session: Session,
        frame: SceneFrame,
        presets: dict[PresetName, CameraPose],
        link: ServerLink,
    ):
        snap = link.snapshot
        self.client = client
        self._session = session
        self._frame = frame
        self._presets = presets
        self._link = link
        self._eye = link.eye
        self._latest = snap
        self._dragging = False
        self._follow_tip: np.ndarray | None = None
        self._operator: int | None = None
        self._stale_s: float | None = None
        self._pending_goal: tuple[tuple[float, ...], float] | None = None
        self._pending_notice: viser.NotificationHandle | None = None
        self._preview_done: str | None = None
        """The path whose run ended: its preview stays hidden until a path is chosen."""
        self._preview_name: str | None = None
        self._traj_phase = "idle"
        self._traj_text = ""
        gui = client.gui

        self.role = gui.add_markdown("")
        self.take = gui.add_button("Take control", icon=viser.Icon.STEERING_WHEEL)
        self.release = gui.add_button("Release control", icon=viser.Icon.STEERING_WHEEL_OFF)
        self.reset = gui.add_button("Reset", icon=viser.Icon.REFRESH, hint="Clear an E-STOP")
        self.ack = gui.add_button("Acknowledge", icon=viser.Icon.CHECK, hint="Clear alarms")
        self.mode = gui.add_dropdown("Mode", MODES, initial_value=snap.mode)
        self.engage = gui.add_button(
            "Engage",
            icon=viser.Icon.HAND_CLICK,
            hint="Ask the sim or replay Omni for a clutch click (a real Omni: press its clutch)",
            visible=False,
        )
        # The eye's motion and the RCM policy near the top: at 1280×720 they are in view with
        # the goal (a moving eye is what the operator must answer first).
        with gui.add_folder("Eye and RCM"):
            eye = snap.state.eye
            self.eye_motion = gui.add_dropdown(
                "Eye motion", EYE_MOTIONS, initial_value=eye.motion, hint="the patient's"
            )
            self.rcm_policy = gui.add_dropdown(
                "RCM policy", RCM_POLICIES, initial_value=eye.rcm_policy
            )
        with gui.add_folder("Goal (eye frame)"):
            self.goal_p = gui.add_text(
                "Position mm", format_vector(snap.tip_p_eye * 1e3), hint=POSITION_HINT
            )
            self.goal_dir = gui.add_text(
                "Direction", format_vector(snap.tip_dir), hint=DIRECTION_HINT
            )
            self.goal_check = gui.add_markdown("", visible=False)
            self.send_goal = gui.add_button("Send goal", icon=viser.Icon.TARGET)
            self.copy_tip = gui.add_button("Copy tip pose")
        with gui.add_folder("Motion"):
            self.max_speed = gui.add_slider(
                "Max speed mm/s",
                *MAX_SPEED_RANGE_MM_S,
                step=0.1,
                initial_value=float(np.clip(snap.max_speed_mm_s, *MAX_SPEED_RANGE_MM_S)),
            )
            self.motion_scale = gui.add_slider(
                "Motion scale",
                *MOTION_SCALE_RANGE,
                step=0.005,
                initial_value=float(np.clip(snap.motion_scale, *MOTION_SCALE_RANGE)),
            )
            self.motion_text = gui.add_markdown("", visible=False)
        with gui.add_folder("Trajectory"):
            self.path = gui.add_dropdown("Path", PATH_NAMES)
            self.traj_start = gui.add_button("Start trajectory", icon=viser.Icon.PLAYER_PLAY)
            self.traj_stop = gui.add_button("Stop trajectory", icon=viser.Icon.PLAYER_STOP)
            self.progress = gui.add_progress_bar(0.0)
            self.traj_status = gui.add_markdown("No trajectory running")
        with gui.add_folder("Vessel task"):
            task = snap.state.task
            self.task_start = gui.add_button("Start task", icon=viser.Icon.PLAYER_PLAY)
            self.task_stop = gui.add_button("Stop task", icon=viser.Icon.PLAYER_STOP)
            self.fixture = gui.add_checkbox(
                "Guidance fixture", task is not None and task.fixture, hint="pull to the vessel"
            )
        with gui.add_folder("Recording"):
            self.rec_start = gui.add_button("Start recording", icon=viser.Icon.PLAYER_RECORD)
            self.rec_stop = gui.add_button("Stop recording", icon=viser.Icon.PLAYER_STOP)
            self.rec_status = gui.add_markdown("Not recording")
        with gui.add_folder("Camera"):
            self.view = gui.add_button_group("View", tuple(PRESET_LABELS))
            self.follow = gui.add_checkbox("Follow tip", False)

        self.gizmo = client.scene.add_transform_controls(
            "/goal/gizmo",
            scale=GIZMO_SCALE_MM,
            depth_test=False,
            opacity=0.6,
            position=frame.from_eye(snap.scene_p(snap.requested_p_eye)),
            wxyz=quat_from_dir(snap.requested_dir),
            visible=False,
        )
        self.preview = client.scene.add_line_segments(
            "/trajectory/preview",
            points=np.zeros((1, 2, 3)),
            colors=PREVIEW_RGB,
            thickness=2.0,
            thickness_units="screen",
            visible=False,
        )
        self._operator_only: list[Any] = [
            self.mode,
            self.goal_p,
            self.goal_dir,
            self.send_goal,
            self.copy_tip,
            self.max_speed,
            self.motion_scale,
            self.path,
            self.eye_motion,
            self.rcm_policy,
            self.task_start,
            self.fixture,
        ]
        self._show_preview(self.path.value)
        self._wire()

    # --- callbacks: each forwards one command ---------------------------------------------
    @staticmethod
    def _title(name: str) -> str:
        """A command's name as a notice's title: "record/start" is "Recording"."""
        return COMMAND_TITLES.get(name) or name.replace("/", " ").replace("_", " ").capitalize()

    def _send(self, event: Any, name: str, args: dict[str, Any] | None = None) -> None:
        """Submit for the browser that raised ``event``; show the reply's error or path."""
        if event.client_id is None:  # Our own sync wrote the value: nothing to send.
            return
        reply = self._session.submit(event.client_id, name, args).result(timeout=1.0)
        if not reply["ok"]:
            self.client.add_notification(
                f"{self._title(name)}: refused",
                reply.get("error", ""),
                color="yellow",
                auto_close_seconds=5.0,
            )
        elif "path" in reply:
            self.client.add_notification(
                self._title(name), str(reply["path"]), auto_close_seconds=5.0
            )
        elif "note" in reply:  # What the command also did, and why (eye/motion's policy).
            self.client.add_notification(
                self._title(name), str(reply["note"]), auto_close_seconds=8.0
            )

    def _wire(self) -> None:
        s = self._send
        self.reset.on_click(lambda e: s(e, "reset"))
        self.ack.on_click(lambda e: s(e, "ack"))
        self.mode.on_update(lambda e: s(e, "mode", {"mode": self.mode.value}))
        self.engage.on_click(lambda e: s(e, "input/engage"))
        self.send_goal.on_click(self._send_goal)
        self.goal_p.on_update(self._on_goal_edit)
        self.goal_dir.on_update(self._on_goal_edit)
        self.path.on_update(lambda e: self._choose_path(self.path.value))
        self.copy_tip.on_click(lambda e: self._copy_tip())
        self.max_speed.on_update(
            lambda e: s(e, "max_speed", {"max_speed_mm_s": self.max_speed.value})
        )
        self.motion_scale.on_update(lambda e: s(e, "scale", {"scale": self.motion_scale.value}))
        self.traj_start.on_click(lambda e: s(e, "trajectory/start", {"path": self.path.value}))
        self.traj_stop.on_click(lambda e: s(e, "trajectory/stop"))
        self.rec_start.on_click(lambda e: s(e, "record/start"))
        self.eye_motion.on_update(lambda e: s(e, "eye/motion", {"motion": self.eye_motion.value}))
        self.rcm_policy.on_update(lambda e: s(e, "rcm/policy", {"policy": self.rcm_policy.value}))
        self.task_start.on_click(lambda e: s(e, "task/start", {"fixture": self.fixture.value}))
        self.task_stop.on_click(lambda e: s(e, "task/stop"))
        self.fixture.on_update(lambda e: s(e, "task/fixture", {"on": self.fixture.value}))
        self.rec_stop.on_click(lambda e: s(e, "record/stop"))
        self.take.on_click(lambda e: self._notify_reply(self._session.take(self.client.client_id)))
        self.release.on_click(
            lambda e: self._notify_reply(self._session.release(self.client.client_id))
        )
        self.view.on_click(lambda e: self.show_preset(PRESET_LABELS[self.view.value]))
        self.follow.on_update(lambda e: self._set_follow(self.follow.value))

        @self.gizmo.on_update
        async def _(event: viser.TransformControlsEvent) -> None:
            # async: runs on the event loop in arrival order; submit() only queues.
            self._dragging = event.phase != "end"
            # The gizmo sits in the scene (the registered frame): back into the eye frame.
            view = self._latest
            p_eye_mm = view.eye_p(self._frame.to_eye_mm(event.target.position) * 1e-3) * 1e3
            direction = view.eye_dir(dir_from_quat(event.target.wxyz))
            self._session.submit(
                event.client_id, "goal", {"p_eye_mm": p_eye_mm.tolist(), "dir": direction.tolist()}
            )
            # The typed fields follow the drag, so Send goal afterwards sends where it ended.
            self._show_goal(p_eye_mm, direction)

    def _goal_fields(self) -> tuple[np.ndarray, np.ndarray]:
        """The typed goal as numbers (mm, direction); FieldError names the part that is not."""
        p = parse_vector(self.goal_p.value, name="Position mm")
        d = parse_vector(self.goal_dir.value, name="Direction")
        return p, d

    def _on_goal_edit(self, _: Any) -> None:
        self._check_goal_fields()

    def _check_goal_fields(self) -> str | None:
        """Say under the fields what will not parse (hidden once both do); the error."""
        try:
            self._goal_fields()
            error = None
        except FieldError as e:
            error = str(e)
        text = "" if error is None else f"**Not a goal yet**: {error}"
        if self.goal_check.content != text:
            self.goal_check.content = text
        self.goal_check.visible = error is not None
        return error

    def _send_goal(self, event: Any) -> None:
        """Send the typed goal; one outside the eye only after a second press (confirmed)."""
        error = self._check_goal_fields()
        if error is not None:
            self.client.add_notification(
                "Goal not sent", error, color="yellow", auto_close_seconds=5.0
            )
            return
        if self._latest.safety.state == SafetyState.ESTOP:
            self.client.add_notification(
                "Goal not sent: E-STOP active",
                "Every motion is refused until Reset.",
                color="red",
                auto_close_seconds=5.0,
            )
            return
        p_mm, direction = self._goal_fields()
        p = tuple(float(x) for x in p_mm)
        outside = self._outside_eye_mm(np.array(p))
        pending = self._pending_goal
        confirmed = (
            pending is not None and pending[0] == p and time.monotonic() - pending[1] < CONFIRM_S
        )
        if outside > 0.0 and not confirmed:
            self._pending_goal = (p, time.monotonic())
            margin = self._link.config.ik.shaping.goal_margin_m * 1e3
            self._close_pending_notice()
            self._pending_notice = self.client.add_notification(
                "Goal outside the eye: not sent",
                f"({', '.join(f'{x:.2f}' for x in p)}) mm is {outside:.2f} mm outside the globe. "
                f"If sent, the tool stops {margin:.2f} mm above the retina, toward it. "
                f"Press Send goal again within {CONFIRM_S:.0f} s to send it anyway.",
                color="yellow",
                auto_close_seconds=CONFIRM_S,
                with_close_button=True,
            )
            return
        self._pending_goal = None
        self._close_pending_notice()  # Its "not sent" is no longer true.
        self._send(event, "goal", {"p_eye_mm": list(p), "dir": direction.tolist()})

    def _close_pending_notice(self) -> None:
        if self._pending_notice is not None:
            self._pending_notice.remove()
            self._pending_notice = None

    def _outside_eye_mm(self, p_eye_mm: np.ndarray) -> float:
        """How far a goal is outside the globe's outer surface, mm (<= 0 inside)."""
        eye = self._eye
        r = float(np.linalg.norm(p_eye_mm * 1e-3 - eye.center_eye))
        return (r - eye.config.outer_radius_m) * 1e3

    def _show_preview(self, name: str | None) -> None:
        """Draw the path ``name`` in the eye (this browser only); None hides it."""
        if name == self._preview_name:
            return
        self._preview_name = name
        if name is None or name not in PATH_NAMES:
            self.preview.visible = False
            return
        pts = self._frame.from_eye(_path_points(name, self._eye))
        step = max(1, len(pts) // 400)
        pts = pts[::step] if len(pts) > 2 else pts
        self.preview.points = np.stack([pts[:-1], pts[1:]], axis=1)
        self.preview.visible = True

    def set_stale(self, age_s: float | None) -> None:
        """No state for ``age_s`` (None: live again): the role line says so."""
        self._stale_s = age_s
        self._role_text()

    def _role_text(self) -> None:
        operator = self._operator
        mine = operator == self.client.client_id
        me = f"viewer {self.client.client_id}"
        if not self._session.trusted(self.client.client_id):
            text = (
                f"**View only** ({me}): open the page with its access token (the URL in the "
                "server's log) to command the robot."
            )
        elif mine:
            text = f"**Operator** ({me}): you hold control."
        elif operator is None:
            text = f"**Observer** ({me}): control is free, take it to command."
        else:
            text = f"**Observer** ({me}): viewer {operator} holds control."
        if self._stale_s is not None:
            text = (
                f"**DISCONNECTED**: no state from the server for {self._stale_s:.0f} s; "
                f"commands will not arrive. " + text.replace("**", "")
            )
        if self.role.content != text:
            self.role.content = text

    def _notify_reply(self, reply: dict[str, Any]) -> None:
        if not reply["ok"]:
            self.client.add_notification(
                "Control", reply.get("error", ""), color="yellow", auto_close_seconds=5.0
            )

    def _copy_tip(self) -> None:
        snap = self._latest
        self._show_goal(snap.tip_p_eye * 1e3, snap.tip_dir)

    def _show_goal(self, p_eye_mm: np.ndarray, direction: np.ndarray) -> None:
        """Write a goal into the typed fields (Copy tip pose, a gizmo drag)."""
        self.goal_p.value = format_vector(p_eye_mm)
        self.goal_dir.value = format_vector(direction)
        self._check_goal_fields()

    # --- camera ---------------------------------------------------------------------------
    def show_preset(self, name: PresetName) -> None:
        if name == "tip":  # The close-up follows the tip (cameras.tip_closeup_offset).
            self._set_follow(True, tip_closeup_offset(self._latest.scene_dir(self._latest.tip_dir)))
            return
        pose = self._presets[name]
        self._set_follow(False)
        camera = self.client.camera
        camera.up_direction = pose.up
        camera.position = pose.position
        camera.look_at = pose.look_at

    def _set_follow(self, on: bool, offset: np.ndarray = FOLLOW_OFFSET_MM) -> None:
        if self.follow.value != on:
            self.follow.value = on
        if not on:
            self._follow_tip = None
            return
        tip = self._frame.from_eye(self._latest.scene_p(self._latest.tip_p_eye))
        camera = self.client.camera
        camera.up_direction = (0.0, 0.0, 1.0)
        camera.position = tip + offset
        camera.look_at = tip
        self._follow_tip = tip

    # --- role and state -------------------------------------------------------------------
    def set_role(self, operator: int | None) -> None:
        mine = operator == self.client.client_id
        self._operator = operator
        for handle in self._operator_only:
            handle.disabled = not mine
        self.take.disabled = operator is not None or not self._session.trusted(
            self.client.client_id
        )
        self.release.disabled = not mine
        self.gizmo.visible = mine
        # Observers read the operator's motion settings; a disabled slider still looks editable.
        self.max_speed.visible = mine
        self.motion_scale.visible = mine
        self.motion_text.visible = not mine
        self._sync_trajectory(self._latest)
        self._sync_engage(self._latest)
        self._sync_buttons(self._latest)
        self._role_text()

    def _sync_buttons(self, snap: UiView) -> None:
        """Buttons with nothing to do are disabled, not silent: Reset outside an E-STOP,
        Acknowledge with nothing latched (in HALT it stays pressable), Stop recording when
        not recording, Start recording while recording, Stop task with no task running."""
        operator = self._session.is_operator(self.client.client_id)
        safety = snap.safety
        idle = (
            (self.reset, safety.state != SafetyState.ESTOP),
            (self.ack, not safety.latched and safety.state != SafetyState.HALT),
            (self.rec_start, snap.recording is not None),
            (self.rec_stop, snap.recording is None),
            (self.task_stop, snap.state.task is None or not snap.state.task.active),
        )
        for handle, nothing_to_do in idle:
            disabled = not operator or nothing_to_do
            if handle.disabled != disabled:
                handle.disabled = disabled

    def _sync_engage(self, snap: UiView) -> None:
        """Engage: shown in omni mode until engaged; pressable by the operator when the
        locked stream is a scripted device's (a real Omni's clutch is the hand's). Not
        enabled by ``clutch_wanted``, which flickers with the input's ok/hold on a loaded
        machine; a click the server cannot answer gets its reason as a notice."""
        waiting = snap.mode == "omni" and not snap.engaged
        if self.engage.visible != waiting:
            self.engage.visible = waiting
        scripted = snap.state.input.scripted
        disabled = not (scripted and self._session.is_operator(self.client.client_id))
        if self.engage.disabled != disabled:
            self.engage.disabled = disabled

    def _sync_trajectory(self, snap: UiView) -> None:
        """Progress with its phase, Start/Stop enabled when they can act, and the preview."""
        traj = snap.state.trajectory
        operator = self._session.is_operator(self.client.client_id)
        running = traj.name is not None and traj.phase in ("approach", "run")
        self.traj_start.disabled = not operator or running
        self.traj_stop.disabled = not operator or traj.name is None
        if traj.name is None:
            text, value, animated = "No trajectory running", 0.0, False
        elif traj.phase == "approach":
            gap = float(np.linalg.norm(snap.requested_p_eye - snap.tip_p_eye)) * 1e3
            text = f"**Approaching the start** of {traj.name}: {gap:.1f} mm to go"
            value, animated = 0.0, True
        elif traj.phase == "run":
            text = (
                f"**Running** {traj.name}: {traj.progress:.0%} (point {traj.index} of {traj.count})"
            )
            value, animated = 100.0 * traj.progress, False
        else:
            text = f"**Done**: {traj.name} finished, holding its last point. Stop to clear it."
            value, animated = 100.0, False
        if text != self._traj_text:
            self._traj_text = text
            self.traj_status.content = text
        self.progress.value = value
        self.progress.animated = animated
        self.progress.color = "green" if traj.phase == "done" else None
        if traj.phase == "done" and traj.name is not None and self._traj_phase != "done":
            self._preview_done = traj.name  # The run is over: its preview goes (once: a
            # path chosen while the finished run is held shows its preview).
        self._traj_phase = traj.phase
        if traj.name is not None and traj.phase in ("approach", "run"):
            self._show_preview(traj.name)
        elif self._preview_done is not None:
            self._show_preview(None)
        else:
            self._show_preview(self.path.value)

    def _choose_path(self, name: str) -> None:
        """A path chosen in the dropdown: its preview, until it has run."""
        self._preview_done = None
        self._show_preview(name)

    def sync(self, snap: UiView) -> None:
        """Mirror the loop's state into this browser's controls (UI thread, every frame)."""
        self._latest = snap
        operator = self._session.is_operator(self.client.client_id)
        _sync(self.mode, snap.mode)
        _sync(self.eye_motion, snap.state.eye.motion)
        _sync(self.rcm_policy, snap.state.eye.rcm_policy)
        if snap.state.task is not None:
            _sync(self.fixture, snap.state.task.fixture)
        if not operator:
            # The operator's sliders are the source of these values; everyone else follows.
            _sync(self.max_speed, float(np.clip(snap.max_speed_mm_s, *MAX_SPEED_RANGE_MM_S)))
            _sync(self.motion_scale, float(np.clip(snap.motion_scale, *MOTION_SCALE_RANGE)))
        if not operator:
            text = (
                f"Max speed **{snap.max_speed_mm_s:.1f} mm/s** · motion scale "
                f"**{snap.motion_scale:.3f}** (set by the operator)"
            )
            if self.motion_text.content != text:
                self.motion_text.content = text
        self._sync_trajectory(snap)
        self._sync_engage(snap)
        self._sync_buttons(snap)
        recording = f"Recording to `{snap.recording}`" if snap.recording else "Not recording"
        if self.rec_status.content != recording:  # Markdown is re-parsed on every assignment.
            self.rec_status.content = recording
        idle = time.time() - self.gizmo.update_timestamp > USER_EDIT_GRACE_S
        if operator and not self._dragging and idle:  # Observers' gizmos are hidden.
            self.gizmo.position = self._frame.from_eye(snap.scene_p(snap.requested_p_eye))
            self.gizmo.wxyz = quat_from_dir(snap.scene_dir(snap.requested_dir))
        if self._follow_tip is not None:
            tip = self._frame.from_eye(snap.scene_p(snap.tip_p_eye))
            if float(np.linalg.norm(tip - self._follow_tip)) > 1e-3:
                # The camera is put at the tip plus its offset from what it looks at, and
                # looks at the tip: the user's orbit (the offset) is kept. Adding the tip's
                # step to the reported position instead left the camera behind whenever the
                # page's report was older than the last move (17-20 deg off after 4 mm).
                camera = self.client.camera
                offset = np.asarray(camera.position) - np.asarray(camera.look_at)
                with self.client.atomic():
                    camera.position = tip + offset
                    camera.look_at = tip
                self._follow_tip = tip
