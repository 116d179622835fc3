"""Pre-planned tip paths (the seed's generate_trajectory), in the eye frame.

A path is a list of points (position in m, unit pointing direction) that the control loop
queues: the head of the queue is the requested goal, and it is popped (at most one point
per tick) once the active goal has reached its shaped goal (the point after goal shaping's
clamps), so goal shaping and its speed cap set the pace and a clamped point never stops the
path. User paths come from JSON: ``{"points": [{"p_eye_mm": [x, y, z], "dir": [dx, dy, dz]}]}``.

A path file a client names (``trajectory/start {"path": "x.json"}``) is read only from the
configured path directories (``files.path_dirs``): the name is relative, without ``..``, and
the file it resolves to (symlinks included) must lie inside one of them and be a regular
file (``find_path_file``). Every way of not being available there (no such file, outside,
not regular, unreadable) gets the same refusal, so a client learns nothing about the host's
files.
"""

from __future__ import annotations

import math
import os
import stat
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from server.model.eye import EyeGeometry
from server.protocol.commands import PATH_NAMES, CommandError
from server.protocol.commands import points as points_schema
from server.protocol.files import FileRefused, read_json_file

__all__ = [
    "PATH_NAMES",
    "PathError",
    "PathPoint",
    "find_path_file",
    "load_path_file",
    "load_points",
    "make_path",
]

SPACING_M = 5e-5
"""Distance between generated points (0.05 mm)."""


class PathError(ValueError):
    """A path file or request that cannot be followed."""


@dataclass(frozen=True)
class PathPoint:
    p_eye: np.ndarray
    dir: np.ndarray


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _resample(points: np.ndarray) -> np.ndarray:
    """Points along the polyline at SPACING_M (arc length), ends included."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    n = max(2, math.ceil(s[-1] / SPACING_M) + 1)
    t = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(t, s, points[:, k]) for k in range(3)], axis=1)


def _toward_retina(eye: EyeGeometry, p: np.ndarray) -> np.ndarray:
    """Pointing direction along the retina's outward normal under p."""
    return _unit(p - eye.center_eye)


def line(eye: EyeGeometry) -> list[PathPoint]:
    """Straight 6 mm traversal across the vitreous, 2 mm below the centre, tool pointing down.

    It runs along y, clear of the lens (on the -x side with the default registration).
    """
    c = eye.center_eye
    a = c + np.array([0.5e-3, -3e-3, -2e-3])
    b = c + np.array([0.5e-3, 3e-3, -2e-3])
    pts = _resample(np.stack([a, b]))
    down = np.array([0.0, 0.0, -1.0])
    return [PathPoint(p, down) for p in pts]


def _on_sphere(eye: EyeGeometry, standoff_m: float, polar: np.ndarray, azimuth: np.ndarray):
    r = eye.retina_radius - standoff_m
    dirs = np.stack(
        [np.sin(polar) * np.cos(azimuth), np.sin(polar) * np.sin(azimuth), -np.cos(polar)],
        axis=1,
    )
    return eye.center_eye + r * dirs


def arc(eye: EyeGeometry, standoff_m: float = 0.0015) -> list[PathPoint]:
    """Curved traversal along the bottom of the eye at a fixed standoff from the retina."""
    length = (eye.retina_radius - standoff_m) * math.radians(40.0)
    n = math.ceil(length / SPACING_M) + 1
    polar = np.radians(np.linspace(-20.0, 20.0, n))
    # Along y (azimuth ±90°): the shaft stays clear of the lens on the -x side.
    pts = _on_sphere(eye, standoff_m, np.abs(polar), np.where(polar < 0, -math.pi / 2, math.pi / 2))
    return [PathPoint(p, _toward_retina(eye, p)) for p in pts]


def circle(
    eye: EyeGeometry, radius_m: float = 0.002, standoff_m: float = 0.0005
) -> list[PathPoint]:
    """A circle near the retina at the back of the eye (membrane-peeling practice)."""
    n = math.ceil(2 * math.pi * radius_m / SPACING_M) + 1
    phi = np.linspace(0.0, 2 * math.pi, n)
    polar = np.full(n, radius_m / (eye.retina_radius - standoff_m))
    pts = _on_sphere(eye, standoff_m, polar, phi)
    return [PathPoint(p, _toward_retina(eye, p)) for p in pts]


def spiral(
    eye: EyeGeometry, turns: float = 2.0, radius_m: float = 0.002, standoff_m: float = 0.0005
) -> list[PathPoint]:
    """An outward spiral near the retina, approaching it from 1.5 mm to ``standoff_m``."""
    dense = np.linspace(0.0, 1.0, 4000)
    phi = 2 * math.pi * turns * dense
    rho = radius_m * dense
    standoff = 0.0015 + (standoff_m - 0.0015) * dense
    r = eye.retina_radius - standoff
    polar = rho / r
    raw = eye.center_eye + r[:, None] * np.stack(
        [np.sin(polar) * np.cos(phi), np.sin(polar) * np.sin(phi), -np.cos(polar)], axis=1
    )
    pts = _resample(raw)
    return [PathPoint(p, _toward_retina(eye, p)) for p in pts]


MAX_PATH_FILE_BYTES = 8 << 20
"""Path files larger than this are refused unread (20,000 points take about 1.5 MB)."""


def read_path_json(path: str | Path) -> object:
    """A path file's JSON: regular files only, at most ``MAX_PATH_FILE_BYTES``, never blocking
    on a FIFO or a device, every failure a PathError."""
    try:
        return read_json_file(path, MAX_PATH_FILE_BYTES)
    except FileRefused as e:
        raise PathError(str(e)) from None


def find_path_file(name: str, dirs: tuple[str, ...] | list[str]) -> Path:
    """The regular file that path-file ``name`` names in the first of ``dirs`` that has it.

    Raises:
        PathError: If ``name`` is absolute or has ``..`` (or empty) parts, or no directory
            has it as a regular file inside it; the second message is the same whatever the
            reason (missing, outside through a symlink, a FIFO, unreadable).
    """
    parts = name.replace("\\", "/").split("/")
    if name.startswith("/") or any(p in ("", ".", "..") for p in parts):
        raise PathError(
            f"{name[:60]!r}: a path file is a relative name inside the path directories "
            "(no leading '/', no '..')"
        )
    for folder in dirs:
        base = os.path.realpath(folder)
        candidate = os.path.realpath(os.path.join(base, name))
        if os.path.commonpath([base, candidate]) != base:
            continue
        try:
            if stat.S_ISREG(os.stat(candidate).st_mode) and os.access(candidate, os.R_OK):
                return Path(candidate)
        except OSError:
            continue
    raise PathError(
        f"{name[:60]!r}: no such path file in the server's path directories (files.path_dirs)"
    )


def load_path_file(path: str | Path) -> tuple[tuple[tuple[float, ...], tuple[float, ...]], ...]:
    """A path file checked against the command schema: ((p_eye_mm, unit dir), ...)."""
    data = read_path_json(path)
    if not isinstance(data, dict) or "points" not in data:
        raise PathError(f'{path}: expected an object with a "points" array')
    try:
        return points_schema(data["points"], "points")
    except CommandError as e:
        raise PathError(f"{path}: {e}") from None


def from_json(path: str | Path) -> list[PathPoint]:
    """Read a user path; every bad entry is a PathError naming it."""
    return parse_points(read_path_json(path), str(path))


def load_points(path: str | Path) -> list[PathPoint]:
    """A user path checked as ``from_json`` does and against the trajectory command's schema
    (the loop's own check: ranges, the number of points, no unknown keys), so that a path
    the loop would refuse is refused before any run."""
    data = read_path_json(path)
    out = parse_points(data, str(path))
    assert isinstance(data, dict)
    try:
        points_schema(data["points"], "points")
    except CommandError as e:
        raise PathError(f"{path}: {e}") from None
    return out


def parse_points(data: object, where: str = "path") -> list[PathPoint]:
    if not isinstance(data, dict) or "points" not in data:
        raise PathError(f'{where}: expected an object with a "points" array')
    raw = data["points"]
    if not isinstance(raw, list) or not raw:
        raise PathError(f'{where}: "points" must be a non-empty array')
    out = []
    for i, item in enumerate(raw):
        if not isinstance(item, dict) or "p_eye_mm" not in item or "dir" not in item:
            raise PathError(f'{where}: point {i} needs "p_eye_mm" and "dir"')
        try:
            p = np.asarray(item["p_eye_mm"], dtype=float)
            d = np.asarray(item["dir"], dtype=float)
        except (TypeError, ValueError):
            raise PathError(f"{where}: point {i} has non-numeric values") from None
        if p.shape != (3,) or d.shape != (3,):
            raise PathError(f"{where}: point {i}: p_eye_mm and dir must have 3 entries")
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(d))):
            raise PathError(f"{where}: point {i} has NaN or infinite values")
        if np.linalg.norm(d) < 1e-9:
            raise PathError(f"{where}: point {i}: dir must be non-zero")
        out.append(PathPoint(p * 1e-3, _unit(d)))
    return out


def make_path(name: str, eye: EyeGeometry) -> list[PathPoint]:
    """A named path or a JSON file."""
    builders = {"line": line, "arc": arc, "circle": circle, "spiral": spiral}
    if name in builders:
        return builders[name](eye)
    if name.endswith(".json"):
        return from_json(name)
    raise PathError(f"unknown path {name!r}: use one of {', '.join(PATH_NAMES)} or a .json file")


def path_length_m(points: list[PathPoint]) -> float:
    p = np.stack([pt.p_eye for pt in points])
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


def to_json(points: list[PathPoint]) -> dict:
    return {
        "points": [
            {"p_eye_mm": (pt.p_eye * 1e3).round(6).tolist(), "dir": pt.dir.round(9).tolist()}
            for pt in points
        ]
    }
