"""The shared 3D scene: robot, snake, eye, tip trail, goals and force arrows.

Every visual thing is added once and gets one handle; ``SceneView.update`` only assigns
handle properties from a snapshot, and only for what moved (viser drops unchanged values
too, but skipping them here also saves the Python work). The MuJoCo geoms are batched by
mesh: the robot's boxes are one handle, its cylinders another, the snake's 24 links one, so a
moving robot costs a handful of messages per frame per viewer instead of one per link.
Everything is drawn in the ``SceneFrame`` (eye frame, mm).

What a browser may hide hangs from a layer group (``LAYER_GROUPS``): the labels, the trail and
the vessel from the groups made here, the gizmo and the path preview (each browser's own, in
``controls.py``) from theirs. ``web_ui/layers.py`` gives each browser its own variant of
those group frames, which viser draws in place of the shared one for that browser only, so
hiding a layer hides it for that browser alone.
"""

from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import dataclass
from typing import Literal

import mujoco
import numpy as np
import viser

from server.control.vessel_task import default_vessel
from server.model.eye import EyeGeometry
from server.model.mjcf import SNAKE_BODIES
from web_ui.frames import SceneFrame, quat_from_dir, quat_from_matrix, quat_multiply, quat_rotate
from web_ui.geometry import (
    GeomShape,
    drawable_geoms,
    ellipsoid,
    spherical_zone,
    split_capsule,
)
from web_ui.levels import RGB, level_of
from web_ui.link import ServerLink, UiView

VESSEL_RGB = (150, 20, 30)
VESSEL_LIFT_M = 2e-5

TIP_MM_PER_MN = 0.5
"""Tip force arrow length: the 7.5 mN alarm draws a 3.75 mm arrow."""
SCLERA_MM_PER_MN = 0.05
"""Sclera force arrow length: the 120 mN alarm draws a 6 mm arrow."""
MIN_ARROW_MM = 0.15
TRAIL_POINTS = 90
TRAIL_STEP_MM = 0.05
"""The trail records a point each time the tip moved this far: the last 4.5 mm of its path,
whatever the speed (a still tip keeps its trail)."""
POSE_EPS = 1e-6
SHELLS = ("eye_globe", "eye_cornea", "eye_retina")
"""The phantom's shells, drawn from smooth zones here rather than from its STL caps."""
TIP_MARK = "◉"
TIP_MARK_SCALE = 0.6
"""The tip mark's size, of a label's (12 px): a small ring on the tip, not a badge over it."""

LayerName = Literal["gizmo", "labels", "preview", "trail", "vessel"]
LAYER_GROUPS: dict[LayerName, str] = {
    "gizmo": "/goal",  # Only the operator's gizmo (controls.py) is under it; goals: /goals.
    "labels": "/eye/labels",
    "preview": "/trajectory",  # The path preview (controls.py).
    "trail": "/trail",
    "vessel": "/eye/vessel",
}
"""Each layer's group node: hiding it hides everything under it."""

Anchor = Literal[
    "top-left",
    "top-center",
    "top-right",
    "center-left",
    "center-center",
    "center-right",
    "bottom-left",
    "bottom-center",
    "bottom-right",
]


@dataclass(frozen=True)
class EyeLabel:
    """A label on the eye: ``position`` in the eye's pivot frame (scene units, the globe's
    centre at the origin), ``anchor`` the corner of its text box that sits there."""

    name: str
    text: str
    position: np.ndarray
    anchor: Anchor


def eye_labels(eye: EyeGeometry, frame: SceneFrame) -> tuple[EyeLabel, ...]:
    """Where the eye's labels go so that they never overlap in any preset view.

    "sclerotomy" sits on the port with its text above and to the left of it ("bottom-right"
    anchor); "lens keep-out" on the keep-out's back pole (toward the retina) with its text
    below and to the right of it ("top-left"). Every preset has z (or, in the microscope, y)
    up and the port is the eye's top, so the lens label's anchor is below or beside the
    port's: the two text boxes grow away from each other and meet at most at a corner, even
    in the overview, where the whole eye is some twenty pixels across
    (``tests/test_scene.py`` projects them with each preset).
    """
    cfg = eye.config
    pivot = frame.from_world(eye.center_world)
    port = frame.from_world(eye.port_world) - pivot
    lens_at = frame.from_world(eye.lens_center_world) - pivot
    back = frame.length(cfg.lens_semi_axes_m[2] + cfg.lens_margin_m)
    lens_back = lens_at - eye.R_world_anat[:, 2] * back  # Along the optical axis, inward.
    return (
        EyeLabel("port", "sclerotomy", port, "bottom-right"),
        EyeLabel("lens", "lens keep-out", lens_back, "top-left"),
    )


@dataclass
class _Batch:
    """Geoms drawn as instances of one mesh; ``rows`` index the view's per-geom arrays."""

    handle: viser.BatchedMeshHandle
    rows: np.ndarray


_KIND_NAMES = {
    int(mujoco.mjtGeom.mjGEOM_BOX): "boxes",
    int(mujoco.mjtGeom.mjGEOM_CYLINDER): "cylinders",
    int(mujoco.mjtGeom.mjGEOM_SPHERE): "spheres",
    int(mujoco.mjtGeom.mjGEOM_ELLIPSOID): "ellipsoids",
}


def _batch_name(model: mujoco.MjModel, members: list[GeomShape], snake: bool, k: int) -> str:
    if snake:
        return "/snake/links" if k == 0 else f"/snake/part{k}"
    kind = members[0].shape_key[0]
    if kind in _KIND_NAMES and len(members) > 1:
        return f"/model/{_KIND_NAMES[kind]}"
    name = model.geom(members[0].geom_id).name or f"geom{members[0].geom_id}"
    return f"/model/{name}"


class SceneView:
    """Builds the scene on ``scene`` (a server-wide ``SceneApi``) and updates it."""

    def __init__(self, scene: viser.SceneApi, loop: ServerLink, frame: SceneFrame):
        self.frame = frame
        self._safety = loop.config.safety
        model = loop.sim.model
        snap = loop.snapshot
        scene.world_axes.visible = False
        # Plain lights, no shadows and no HDRI: an image-based environment costs a software
        # renderer (a headless or GPU-less viewer) seconds per page load and every frame.
        scene.configure_default_lights(cast_shadow=False)
        scene.configure_environment_map(None)
        scene.add_light_hemisphere(
            "/lights/fill", sky_color=(255, 255, 255), ground_color=(110, 110, 120), intensity=1.6
        )
        self._add_model(scene, model, snap)

        self._add_eye_overlays(scene, loop)

        # The tip, its trail, the goals and the force arrows.
        tip = frame.from_eye(snap.scene_p(snap.tip_p_eye))
        self.tip = scene.add_icosphere(
            "/tip",
            radius=0.25,
            color=RGB["normal"],
            position=tip,
            cast_shadow=False,
            receive_shadow=False,
        )
        # The sphere hides inside the shaft's end and under the gizmo; this mark never does.
        self.tip_mark = scene.add_label(
            "/tip_mark",
            TIP_MARK,
            position=tip,
            depth_test=False,
            anchor="center-center",
            font_screen_scale=TIP_MARK_SCALE,
        )
        self._trail = np.tile(tip, (TRAIL_POINTS, 1))
        fade = np.linspace(0.15, 1.0, TRAIL_POINTS - 1)[:, None, None]
        # Old points pale, the newest dark blue: reads against the pink retina and white sclera.
        trail_rgb = np.array([20, 80, 220]) * fade + np.array([185, 205, 245]) * (1 - fade)
        scene.add_frame(LAYER_GROUPS["trail"], show_axes=False)
        self.trail = scene.add_line_segments(
            "/trail/line",
            points=self._segments(),
            colors=np.repeat(trail_rgb, 2, axis=1).astype(np.uint8),
            thickness=3.5,
            thickness_units="screen",
        )
        self.requested = scene.add_icosphere(
            "/goals/requested",
            radius=0.3,
            color=(40, 110, 255),
            wireframe=True,
            position=frame.from_eye(snap.scene_p(snap.requested_p_eye)),
            cast_shadow=False,
            receive_shadow=False,
        )
        self.ghost = scene.add_frame(
            "/goals/shaped",
            show_axes=False,
            position=frame.from_eye(snap.scene_p(snap.goal_p_eye)),
            wxyz=quat_from_dir(snap.scene_dir(snap.goal_dir)),
        )
        scene.add_icosphere(
            "/goals/shaped/ball",
            radius=0.28,
            color=(0, 200, 220),
            opacity=0.35,
            cast_shadow=False,
            receive_shadow=False,
        )
        scene.add_line_segments(
            "/goals/shaped/axis",
            points=np.array([[[0.0, 0.0, 0.0], [0.0, 0.0, -1.5]]]),
            colors=(0, 200, 220),
            thickness=3.0,
            thickness_units="screen",
        )
        self.tip_arrow = self._add_arrow(scene, "/forces/tip")
        self.sclera_arrow = self._add_arrow(scene, "/forces/sclera")
        self.update(snap)

    def _add_model(self, scene: viser.SceneApi, model: mujoco.MjModel, snap: UiView) -> None:
        """Every geom, grouped into batched handles of identical meshes (sent once)."""
        snake_ids = {model.body(name).id for name in SNAKE_BODIES}
        snake_link = model.geom_size[model.body(SNAKE_BODIES[0]).geomadr[0]]
        geoms: list[GeomShape] = []
        links: list[bool] = []
        for g in drawable_geoms(model, self.frame.scale):
            if model.geom(g.geom_id).name in SHELLS:
                continue
            link = g.body_id in snake_ids and np.allclose(model.geom_size[g.geom_id], snake_link)
            # Every capsule but the snake's links becomes cylinder + caps in the shared batches.
            parts = [g] if link else split_capsule(g, model, self.frame.scale)
            geoms += parts
            links += [link] * len(parts)
        self._geom_body = np.array([g.body_id for g in geoms])
        self._geom_pos = np.array([g.pos for g in geoms])
        self._geom_quat = np.array([g.quat for g in geoms])
        # Bodies welded to the world (the eye, the base plate) never move: never resent.
        moving = model.body_weldid[self._geom_body] != 0
        groups: dict[tuple, list[int]] = defaultdict(list)
        for i, g in enumerate(geoms):
            groups[(links[i], g.opacity, g.shape_key)].append(i)
        order = sorted(groups.items(), key=lambda kv: (not kv[0][0], -len(kv[1])))
        self._batches: list[_Batch] = []
        p, q = self._geom_poses(snap)
        snake_k = 0
        for (snake, opacity, _), rows in order:
            members = [geoms[i] for i in rows]
            colors = np.array([m.rgb for m in members], dtype=np.uint8)
            if snake:
                # The links overlap along the wrist: alternating colours would z-fight.
                colors[:] = members[-1].rgb
            name = _batch_name(model, members, snake, snake_k)
            snake_k += snake
            handle = scene.add_batched_meshes_simple(
                name,
                members[0].vertices,
                members[0].faces,
                batched_wxyzs=q[rows],
                batched_positions=p[rows],
                batched_scales=np.array([m.scale for m in members]),
                batched_colors=colors,
                opacity=opacity,
                # Transparent shells (globe, retina, cornea) show only their far wall, so
                # they never cover the tool or each other, whatever order they draw in.
                side="back" if opacity is not None else "front",
                lod="off",
                cast_shadow=False,
                receive_shadow=False,
            )
            if moving[rows].any():
                self._batches.append(_Batch(handle, np.asarray(rows)))
        self._sent_xpos = snap.body_xpos.copy()
        self._sent_xquat = snap.body_xquat.copy()

    def _geom_poses(self, snap: UiView) -> tuple[np.ndarray, np.ndarray]:
        """World poses of all geoms in scene units: body pose ∘ geom-in-body pose."""
        q_body = snap.body_xquat[self._geom_body]
        p_body = self.frame.from_world(snap.body_xpos[self._geom_body])
        return p_body + quat_rotate(q_body, self._geom_pos), quat_multiply(q_body, self._geom_quat)

    def _add_eye_overlays(self, scene: viser.SceneApi, loop: ServerLink) -> None:
        """The phantom's shells, and what the planner respects drawn over them: the lens
        keep-out and the port, each labelled where it is, and the task's vessel on the
        retina. All hang from one pivot at the globe's centre, which turns with the globe."""
        eye, f = loop.eye, self.frame
        cfg = eye.config
        R = cfg.outer_radius_m
        pivot = f.from_world(eye.center_world)
        self.eye_node = scene.add_frame("/eye", show_axes=False, position=pivot)
        centre, turn = np.zeros(3), quat_from_matrix(eye.R_world_anat)
        # Opaque far walls (seen from inside, the near wall culled): no transparency sorting,
        # no saw-tooth, and nothing behind the eye (the robot, in the side view) shows through.
        limbus_cos = float(np.sqrt(1.0 - (cfg.limbus_radius_m / R) ** 2))
        for name, radius, cos_lo, cos_hi, rgb in (
            ("globe", R, -1.0, limbus_cos, (236, 232, 226)),
            ("retina", cfg.retina_radius_m, -1.0, 0.35, (222, 146, 136)),
        ):
            v, faces = spherical_zone(f.length(radius), cos_lo, cos_hi)
            scene.add_mesh_simple(
                f"/eye/{name}",
                v,
                faces,
                color=rgb,
                side="back",
                cast_shadow=False,
                receive_shadow=False,
                position=centre,
                wxyz=turn,
            )
        cornea_r = 0.64 * R
        v, faces = spherical_zone(f.length(cornea_r), 0.2, 1.0, rings=16)
        v = v + np.array([0.0, 0.0, f.length(R - cornea_r + 0.0008)], dtype=np.float32)
        scene.add_mesh_simple(
            "/eye/cornea",
            v,
            faces,
            color=(180, 215, 255),
            opacity=0.2,
            side="back",
            cast_shadow=False,
            receive_shadow=False,
            position=centre,
            wxyz=turn,
        )
        margin = cfg.lens_margin_m
        semi = [f.length(s + margin) for s in cfg.lens_semi_axes_m]
        keepout = ellipsoid((semi[0], semi[1], semi[2]))
        lens_at = f.from_world(eye.lens_center_world) - pivot
        scene.add_mesh_simple(
            "/eye/lens_keepout",
            np.asarray(keepout.vertices, dtype=np.float32),
            np.asarray(keepout.faces, dtype=np.uint32),
            color=(70, 130, 255),
            opacity=0.3,
            side="back",
            cast_shadow=False,
            receive_shadow=False,
            position=lens_at,
            wxyz=quat_from_matrix(eye.R_world_anat),
        )
        scene.add_frame(LAYER_GROUPS["labels"], show_axes=False)
        self.labels = {
            label.name: scene.add_label(
                f"{LAYER_GROUPS['labels']}/{label.name}",
                label.text,
                position=label.position,
                anchor=label.anchor,
            )
            for label in eye_labels(eye, f)
        }
        self._add_vessel(scene, loop, pivot)

    def _add_vessel(self, scene: viser.SceneApi, loop: ServerLink, pivot: np.ndarray) -> None:
        """The task's vessel: its centreline on the retina, a hair above it (no z-fight),
        drawn as thick as it is."""
        eye, f = loop.eye, self.frame
        vessel = default_vessel(eye, loop.config.task.vessel_path)
        c = eye.center_eye
        lift = (eye.retina_radius - VESSEL_LIFT_M) / eye.retina_radius
        segments = []
        for branch in vessel.branches:
            pts = f.from_eye(c + (branch - c) * lift) - pivot
            segments.append(np.stack([pts[:-1], pts[1:]], axis=1))
        scene.add_frame(LAYER_GROUPS["vessel"], show_axes=False)
        self.vessel = scene.add_line_segments(
            f"{LAYER_GROUPS['vessel']}/centreline",
            points=np.concatenate(segments).astype(np.float32),
            colors=VESSEL_RGB,
            thickness=f.length(vessel.diameter_m),
            thickness_units="world",
        )

    @staticmethod
    def _add_arrow(scene: viser.SceneApi, name: str) -> viser.ArrowsHandle:
        return scene.add_arrows(
            name,
            np.zeros((1, 2, 3)),
            np.array([RGB["normal"]]),
            shaft_radius=0.05,
            head_radius=0.14,
            head_length=0.35,
            visible=False,
        )

    def _segments(self) -> np.ndarray:
        return np.stack([self._trail[:-1], self._trail[1:]], axis=1)

    def update(self, snap: UiView) -> None:
        """Assign this snapshot's poses and levels to the handles (call inside atomic())."""
        f = self.frame
        self._update_model(snap)

        tip = f.from_eye(snap.scene_p(snap.tip_p_eye))
        self.tip.position = tip
        self.tip_mark.position = tip
        self.tip.color = RGB[level_of(snap.tip_force_mN, self._safety.tip_force_mN)]
        if np.linalg.norm(tip - self._trail[-1]) > TRAIL_STEP_MM:
            self._trail = np.roll(self._trail, -1, axis=0)
            self._trail[-1] = tip
            self.trail.points = self._segments()

        self.requested.position = f.from_eye(snap.scene_p(snap.requested_p_eye))
        self.ghost.position = f.from_eye(snap.scene_p(snap.goal_p_eye))
        self.ghost.wxyz = quat_from_dir(snap.scene_dir(snap.goal_dir))
        self.eye_node.wxyz = quat_from_matrix(snap.eye_R)  # The globe where it is.

        port = f.from_world(
            snap.p_world_sclera if snap.p_world_sclera is not None else f.port_world
        )
        self._arrow(self.tip_arrow, tip, snap.f_world_tip, TIP_MM_PER_MN, snap.tip_force_mN, "tip")
        self._arrow(
            self.sclera_arrow,
            port,
            snap.f_world_sclera,
            SCLERA_MM_PER_MN,
            snap.sclera_force_mN,
            "sclera",
        )

    def _update_model(self, snap: UiView) -> None:
        moved = np.any(np.abs(snap.body_xpos - self._sent_xpos) > POSE_EPS, axis=1) | np.any(
            np.abs(snap.body_xquat - self._sent_xquat) > POSE_EPS, axis=1
        )
        if not moved.any():
            return
        self._sent_xpos, self._sent_xquat = snap.body_xpos, snap.body_xquat
        p, q = self._geom_poses(snap)
        geom_moved = moved[self._geom_body]
        for batch in self._batches:
            if geom_moved[batch.rows].any():
                batch.handle.batched_positions = p[batch.rows]
                batch.handle.batched_wxyzs = q[batch.rows]

    def _arrow(
        self,
        handle: viser.ArrowsHandle,
        start: np.ndarray,
        f_world_N: np.ndarray,
        mm_per_mN: float,
        magnitude_mN: float,
        which: str,
    ) -> None:
        vec = np.asarray(f_world_N, dtype=float) * 1e3 * mm_per_mN
        length = float(np.linalg.norm(vec))
        if not math.isfinite(length) or length < MIN_ARROW_MM:
            handle.visible = False
            return
        band = self._safety.tip_force_mN if which == "tip" else self._safety.sclera_force_mN
        handle.points = np.array([[start, start + vec]])
        handle.colors = np.array([RGB[level_of(magnitude_mN, band)]], dtype=np.uint8)
        handle.visible = True
