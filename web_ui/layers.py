"""Each browser's scene layers: the gizmo, the labels, the path preview, the trail and the
vessel, each shown or hidden by a checkbox in a "Scene" fold of that browser's panel.

A layer is a group node (``scene.LAYER_GROUPS``). viser keeps one variant of a node name per
scope (the shared scene, and each browser's own) and draws a browser's own real node in
place of the shared one: each browser gets its own frame for every group, at the group's
pose (the identity under its parent), and hiding it hides the group's children for that
browser alone, whoever added them (the shared trail, labels and vessel, or that browser's
gizmo and preview). Nothing here runs per frame.
"""

from __future__ import annotations

import viser

from web_ui.scene import LAYER_GROUPS, LayerName

LAYER_LABELS: dict[LayerName, str] = {
    "gizmo": "Gizmo",
    "labels": "Labels",
    "preview": "Path preview",
    "trail": "Trail",
    "vessel": "Vessel",
}
LAYER_HINTS: dict[LayerName, str] = {
    "gizmo": "the goal gizmo you drag (operator only)",
    "labels": "sclerotomy, lens keep-out",
    "preview": "the chosen or running path, in orange",
    "trail": "the tip's last 4.5 mm",
    "vessel": "the vessel task's centreline on the retina",
}


class SceneLayers:
    """The "Scene" fold of one browser: a checkbox per layer, all on at first."""

    def __init__(self, client: viser.ClientHandle):
        self.groups: dict[LayerName, viser.FrameHandle] = {}
        self.boxes: dict[LayerName, viser.GuiCheckboxHandle] = {}
        for name, group in LAYER_GROUPS.items():
            # Supersedes the anchor viser made for this browser's gizmo or preview, if any.
            self.groups[name] = client.scene.add_frame(group, show_axes=False)
        with client.gui.add_folder("Scene", expand_by_default=False):
            for name in LAYER_GROUPS:
                box = client.gui.add_checkbox(LAYER_LABELS[name], True, hint=LAYER_HINTS[name])
                box.on_update(lambda _, name=name: self.show(name, self.boxes[name].value))
                self.boxes[name] = box

    def show(self, name: LayerName, on: bool) -> None:
        """Show or hide one layer in this browser."""
        self.groups[name].visible = on
        if self.boxes[name].value != on:
            self.boxes[name].value = on
