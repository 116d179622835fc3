"""Camera presets: the eye close up, the surgeon's microscope view, the tip close-up, a side
view, an overview of the whole robot, and follow-the-tip.

Poses are in scene units (eye frame, mm). The microscope looks down the optical axis through
the cornea, as the surgeon does; the side view looks along -y, so the optical axis, the lens
and the shaft entering the port are in profile (the robot stands behind the eye, hidden by
its opaque far wall); the overview frames every body of the robot with the eye. The tip
close-up is not a fixed pose: it sits ``TIP_CLOSEUP_MM`` from the tip, beside the tool, and
follows the tip (``tip_closeup_offset``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from server.model.eye import EyeGeometry
from web_ui.frames import SceneFrame

PresetName = Literal["eye", "microscope", "tip", "side", "overview"]

FOLLOW_OFFSET_MM = np.array([7.0, 5.0, 3.5])
"""Where the follow camera sits relative to the tip when it starts following."""


@dataclass(frozen=True)
class CameraPose:
    position: np.ndarray
    look_at: np.ndarray
    up: np.ndarray


TIP_CLOSEUP_MM = 4.0
"""How far the tip close-up's camera is from the tip."""
TIP_CLOSEUP_TILT_DEG = 20.0
"""The close-up's camera sits a little further along the tool than the tip, so it looks
slightly back up the snake and the shaft: the tip, the wrist and the shaft above it in view."""
SIDE = np.array([1.0, 0.75, 0.0])
"""The side the eye preset looks from (+x, +y): the close-up is taken from the same side."""


def tip_closeup_offset(tool_dir: np.ndarray) -> np.ndarray:
    """The close-up camera's position relative to the tip (scene mm), for a tool pointing
    along ``tool_dir`` (scene frame): ``TIP_CLOSEUP_MM`` away, across the tool from the
    eye preset's side, tilted ``TIP_CLOSEUP_TILT_DEG`` toward where the tool points."""
    d = np.asarray(tool_dir, dtype=float)
    n = float(np.linalg.norm(d))
    d = d / n if np.isfinite(n) and n > 1e-9 else np.array([0.0, 0.0, -1.0])
    side = SIDE - (SIDE @ d) * d
    if float(np.linalg.norm(side)) < 1e-6:  # The tool lies along SIDE: any perpendicular.
        side = np.cross(d, [0.0, 0.0, 1.0]) if abs(d[2]) < 0.9 else np.cross(d, [1.0, 0.0, 0.0])
    side = side / np.linalg.norm(side)
    tilt = np.radians(TIP_CLOSEUP_TILT_DEG)
    return TIP_CLOSEUP_MM * (np.cos(tilt) * side + np.sin(tilt) * d)


def tip_closeup(tip: np.ndarray, tool_dir: np.ndarray) -> CameraPose:
    """The close-up's pose for a tip at ``tip`` (scene mm)."""
    tip = np.asarray(tip, dtype=float)
    return CameraPose(tip + tip_closeup_offset(tool_dir), tip, np.array([0.0, 0.0, 1.0]))


OVERVIEW_FOV_DEG = 50.0
"""viser's default vertical field of view: what the overview's distance is computed for."""


def camera_presets(
    eye: EyeGeometry, frame: SceneFrame, robot_points: np.ndarray | None = None
) -> dict[PresetName, CameraPose]:
    """The presets; ``robot_points`` (N, 3, scene units) are what the overview must show."""
    center = frame.from_world(eye.center_world)
    port = frame.from_world(eye.port_world)
    optical_axis = eye.R_world_anat[:, 2]
    radius = frame.length(eye.config.outer_radius_m)
    z_up = np.array([0.0, 0.0, 1.0])
    toward_port = center + 0.35 * (port - center)
    points = np.vstack([center[None, :], *(() if robot_points is None else (robot_points,))])
    lo, hi = points.min(axis=0), points.max(axis=0)
    middle = 0.5 * (lo + hi)
    half = 0.5 * float(np.linalg.norm(hi - lo)) + 2.0 * radius
    distance = half / np.tan(np.radians(OVERVIEW_FOV_DEG / 2)) * 1.1
    wide_dir = np.array([1.0, 0.9, 0.55]) / np.linalg.norm([1.0, 0.9, 0.55])
    return {
        "eye": CameraPose(toward_port + radius * np.array([2.0, 1.5, 0.9]), toward_port, z_up),
        "overview": CameraPose(middle + distance * wide_dir, middle, z_up),
        "microscope": CameraPose(
            toward_port + 2.6 * radius * optical_axis, toward_port, np.array([0.0, 1.0, 0.0])
        ),
        "side": CameraPose(toward_port + np.array([0.0, 3.0 * radius, 0.0]), toward_port, z_up),
    }
