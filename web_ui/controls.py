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

from server.protocol import MAX_SPEED_RANGE_MM_S, MODES, MOTION_SCALE_RANGE, PATH_NAMES
from web_ui.cameras import FOLLOW_OFFSET_MM, CameraPose, PresetName
from web_ui.frames import SceneFrame, dir_from_quat, quat_from_dir
from web_ui.link import UiView
from web_ui.session import Session

USER_EDIT_GRACE_S = 0.6
"""A control the user touched this recently is not overwritten from the loop's state."""
GIZMO_SCALE_MM = 2.5
PRESET_LABELS: dict[str, PresetName] = {
    "Overview": "overview",
    "Microscope": "microscope",
    "Side": "side",
}


def _sync(handle: Any, value: Any) -> None:
    """Show the loop's value unless the user edited this control a moment ago."""
    if handle.value != value and time.time() - handle.update_timestamp > USER_EDIT_GRACE_S:
        handle.value = value


def _vec3(v: np.ndarray) -> tuple[float, float, float]:
    """A vector for a GUI field, rounded to what the field shows."""
    return (round(float(v[0]), 3), round(float(v[1]), 3), round(float(v[2]), 3))


class ClientControls:
    """The controls of one browser; ``set_role`` enables them for the operator only."""

    def __init__(
        self,
        client: viser.ClientHandle,
        session: Session,
        frame: SceneFrame,
        presets: dict[PresetName, CameraPose],
        snap: UiView,
    ):
        self.client = client
        self._session = session
        self._frame = frame
        self._presets = presets
        self._latest = snap
        self._dragging = False
        self._follow_tip: np.ndarray | None = None
        gui = client.gui

        self.role = gui.add_markdown("")
        self.take = gui.add_button("Take control", icon=viser.Icon.STEERING_WHEEL)
        self.release = gui.add_button("Release control", icon=viser.Icon.STEERING_WHEEL_OFF)
        self.estop = gui.add_button(
            "E-STOP  (Esc)", color="red", icon=viser.Icon.HAND_STOP, hint="Stops all motion"
        )
        self.reset = gui.add_button("Reset", icon=viser.Icon.REFRESH, hint="Clear an E-STOP")
        self.ack = gui.add_button("Acknowledge", icon=viser.Icon.CHECK, hint="Clear alarms")
        self.mode = gui.add_dropdown("Mode", MODES, initial_value=snap.mode)
        with gui.add_folder("Goal (eye frame)"):
            self.goal_p = gui.add_vector3("Position mm", _vec3(snap.tip_p_eye * 1e3), step=0.1)
            self.goal_dir = gui.add_vector3("Direction", _vec3(snap.tip_dir), step=0.05)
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
        with gui.add_folder("Trajectory"):
            self.path = gui.add_dropdown("Path", PATH_NAMES)
            self.traj_start = gui.add_button("Start trajectory", icon=viser.Icon.PLAYER_PLAY)
            self.traj_stop = gui.add_button("Stop trajectory", icon=viser.Icon.PLAYER_STOP)
            self.progress = gui.add_progress_bar(0.0)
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
            position=frame.from_eye(snap.requested_p_eye),
            wxyz=quat_from_dir(snap.requested_dir),
            visible=False,
        )
        self._operator_only: list[Any] = [
            self.reset,
            self.ack,
            self.mode,
            self.goal_p,
            self.goal_dir,
            self.send_goal,
            self.copy_tip,
            self.max_speed,
            self.motion_scale,
            self.path,
            self.traj_start,
            self.traj_stop,
            self.rec_start,
            self.rec_stop,
        ]
        self._wire()

    # --- callbacks: each forwards one command ---------------------------------------------
    def _send(self, event: Any, name: str, args: dict[str, Any] | None = None) -> None:
        """Submit for the browser that raised ``event``; show the reply's error or path."""
        if event.client_id is None:  # Our own sync wrote the value: nothing to send.
            return
        reply = self._session.submit(event.client_id, name, args).result(timeout=1.0)
        if not reply["ok"]:
            self.client.add_notification(
                f"{name} refused", reply.get("error", ""), color="yellow", auto_close_seconds=5.0
            )
        elif "path" in reply:
            self.client.add_notification(name, str(reply["path"]), auto_close_seconds=5.0)

    def _wire(self) -> None:
        s = self._send
        self.estop.on_click(lambda e: s(e, "estop"))
        self.reset.on_click(lambda e: s(e, "reset"))
        self.ack.on_click(lambda e: s(e, "ack"))
        self.mode.on_update(lambda e: s(e, "mode", {"mode": self.mode.value}))
        self.send_goal.on_click(
            lambda e: s(e, "goal", {"p_eye_mm": self.goal_p.value, "dir": self.goal_dir.value})
        )
        self.copy_tip.on_click(lambda e: self._copy_tip())
        self.max_speed.on_update(
            lambda e: s(e, "max_speed", {"max_speed_mm_s": self.max_speed.value})
        )
        self.motion_scale.on_update(lambda e: s(e, "scale", {"scale": self.motion_scale.value}))
        self.traj_start.on_click(lambda e: s(e, "trajectory/start", {"path": self.path.value}))
        self.traj_stop.on_click(lambda e: s(e, "trajectory/stop"))
        self.rec_start.on_click(lambda e: s(e, "record/start"))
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
            p_eye_mm = self._frame.to_eye_mm(event.target.position)
            direction = dir_from_quat(event.target.wxyz)
            self._session.submit(
                event.client_id, "goal", {"p_eye_mm": p_eye_mm.tolist(), "dir": direction.tolist()}
            )

    def _notify_reply(self, reply: dict[str, Any]) -> None:
        if not reply["ok"]:
            self.client.add_notification(
                "Control", reply.get("error", ""), color="yellow", auto_close_seconds=5.0
            )

    def _copy_tip(self) -> None:
        snap = self._latest
        self.goal_p.value = _vec3(snap.tip_p_eye * 1e3)
        self.goal_dir.value = _vec3(snap.tip_dir)

    # --- camera ---------------------------------------------------------------------------
    def show_preset(self, name: PresetName) -> None:
        pose = self._presets[name]
        self._set_follow(False)
        camera = self.client.camera
        camera.up_direction = pose.up
        camera.position = pose.position
        camera.look_at = pose.look_at

    def _set_follow(self, on: bool) -> None:
        if self.follow.value != on:
            self.follow.value = on
        if not on:
            self._follow_tip = None
            return
        tip = self._frame.from_eye(self._latest.tip_p_eye)
        camera = self.client.camera
        camera.up_direction = (0.0, 0.0, 1.0)
        camera.position = tip + FOLLOW_OFFSET_MM
        camera.look_at = tip
        self._follow_tip = tip

    # --- role and state -------------------------------------------------------------------
    def set_role(self, operator: int | None) -> None:
        mine = operator == self.client.client_id
        for handle in self._operator_only:
            handle.disabled = not mine
        self.take.disabled = operator is not None
        self.release.disabled = not mine
        self.gizmo.visible = mine
        me = f"viewer {self.client.client_id}"
        if mine:
            self.role.content = f"**Operator** ({me}): you hold control."
        elif operator is None:
            self.role.content = f"**Observer** ({me}): control is free, take it to command."
        else:
            self.role.content = f"**Observer** ({me}): viewer {operator} holds control."

    def sync(self, snap: UiView) -> None:
        """Mirror the loop's state into this browser's controls (UI thread, every frame)."""
        self._latest = snap
        operator = self._session.is_operator(self.client.client_id)
        _sync(self.mode, snap.mode)
        if not operator:
            # The operator's sliders are the source of these values; everyone else follows.
            _sync(self.max_speed, float(np.clip(snap.max_speed_mm_s, *MAX_SPEED_RANGE_MM_S)))
            _sync(self.motion_scale, float(np.clip(snap.motion_scale, *MOTION_SCALE_RANGE)))
        traj = snap.state.trajectory
        self.progress.value = 100.0 * traj.progress if traj.name else 0.0
        recording = f"Recording to `{snap.recording}`" if snap.recording else "Not recording"
        if self.rec_status.content != recording:  # Markdown is re-parsed on every assignment.
            self.rec_status.content = recording
        idle = time.time() - self.gizmo.update_timestamp > USER_EDIT_GRACE_S
        if operator and not self._dragging and idle:  # Observers' gizmos are hidden.
            self.gizmo.position = self._frame.from_eye(snap.requested_p_eye)
            self.gizmo.wxyz = quat_from_dir(snap.requested_dir)
        if self._follow_tip is not None:
            tip = self._frame.from_eye(snap.tip_p_eye)
            step = tip - self._follow_tip
            if float(np.linalg.norm(step)) > 1e-3:
                # Moving the camera moves its look-at point with it: the user's orbit is kept.
                self.client.camera.position = self.client.camera.position + step
                self._follow_tip = tip
