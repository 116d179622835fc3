"""The vessel-following task: a retinal vessel, its live score, and a guidance fixture.

A vessel is a centreline on the retina surface (one or more branches of points in the eye
frame) with a diameter, loaded from JSON (format in docs/paths.md). Points are projected
radially onto the retina sphere on load. The task follows Esfandiari et al. (2023, 2024):
the tool tip traces the vessel a little above the retina, scored by its lateral distance
from the centreline, its height above the retina and how much of the vessel it covered.

Every figure is in the eye frame, the globe's own (``server/model/eye.py``, ``EyeFrame``): the loop
scores the tip in the *true* eye frame, so a moving eye that the controller does not
follow shows as lateral error.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from server.model.eye import EyeGeometry
from server.protocol.files import FileRefused, read_json_file

DEFAULT_VESSEL = Path(__file__).resolve().parents[2] / "assets" / "vessel_default.json"
MAX_BRANCHES = 8
MAX_POINTS = 5000
"""Per branch."""
MAX_OFF_SURFACE_MM = 1.0
"""A point farther than this from the retina surface is refused, not projected."""
ON_VESSEL_M = 2e-3
"""The score counts ticks with the tip within this of the centreline (and low enough)."""
RESAMPLE_M = 2e-5
"""The centreline is resampled at 20 µm for distances and progress."""


@dataclass(frozen=True)
class VesselTaskConfig:
    vessel_path: str = ""
    """A vessel JSON file (docs/paths.md); empty: the shipped ``assets/vessel_default.json``."""
    active_height_mm: float = 1.0
    """The score counts ticks with the tip at most this high above the retina."""
    fixture_gain: float = 0.8
    """Fraction of the goal's lateral offset from the centreline the fixture removes."""
    fixture_capture_mm: float = 0.5
    """The fixture acts on goals within this of the centreline (at the goal's height)."""


class VesselError(ValueError):
    """A vessel file that does not fit the format (the message names the place)."""


@dataclass(frozen=True)
class Vessel:
    """A vessel on the retina: branches of centreline points (eye frame, m, on the sphere)."""

    name: str
    diameter_m: float
    branches: tuple[np.ndarray, ...]
    names: tuple[str, ...]

    @property
    def samples(self) -> np.ndarray:
        """Every branch resampled at ``RESAMPLE_M`` (eye frame, m), stacked."""
        return np.vstack([_resample(b, RESAMPLE_M) for b in self.branches])

    @property
    def length_m(self) -> float:
        return float(sum(np.linalg.norm(np.diff(b, axis=0), axis=1).sum() for b in self.branches))

    def to_json(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "diameter_mm": self.diameter_m * 1e3,
            "branches": [
                {"name": n, "points_eye_mm": (b * 1e3).round(6).tolist()}
                for n, b in zip(self.names, self.branches, strict=True)
            ],
        }


def _resample(points: np.ndarray, step: float) -> np.ndarray:
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    n = max(2, math.ceil(s[-1] / step) + 1)
    u = np.linspace(0.0, s[-1], n)
    return np.column_stack([np.interp(u, s, points[:, k]) for k in range(3)])


def _number(x: Any, where: str) -> float:
    if isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x):
        raise VesselError(f"{where} must be a finite number, got {x!r}"[:200])
    return float(x)


def parse_vessel(obj: Any, eye: EyeGeometry) -> Vessel:
    """A vessel from its JSON object; points projected onto the retina surface.

    Raises:
        VesselError: On any missing or unknown key, bad value, too many points or branches,
            or a point off the retina by more than ``MAX_OFF_SURFACE_MM``.
    """
    if not isinstance(obj, dict) or set(obj) - {"name", "diameter_mm", "branches"}:
        raise VesselError('a vessel is {"name", "diameter_mm", "branches": [...]}')
    name = obj.get("name", "vessel")
    if not isinstance(name, str) or len(name) > 200:
        raise VesselError("name must be a string of ≤ 200 characters")
    diameter = _number(obj.get("diameter_mm"), "diameter_mm")
    if not 0.01 <= diameter <= 1.0:
        raise VesselError(f"diameter_mm must be in [0.01, 1], got {diameter:g}")
    branches = obj.get("branches")
    if not isinstance(branches, list) or not 1 <= len(branches) <= MAX_BRANCHES:
        raise VesselError(f"branches must be a list of 1 to {MAX_BRANCHES} branches")
    c = eye.center_eye
    R = eye.retina_radius
    out, names = [], []
    for i, br in enumerate(branches):
        where = f"branches[{i}]"
        if not isinstance(br, dict) or set(br) - {"name", "points_eye_mm"}:
            raise VesselError(f'{where} must be {{"name", "points_eye_mm": [[x, y, z], ...]}}')
        pts = br.get("points_eye_mm")
        if not isinstance(pts, list) or not 2 <= len(pts) <= MAX_POINTS:
            raise VesselError(f"{where}.points_eye_mm must have 2 to {MAX_POINTS} points")
        arr = np.empty((len(pts), 3))
        for j, p in enumerate(pts):
            if not isinstance(p, list) or len(p) != 3:
                raise VesselError(f"{where}.points_eye_mm[{j}] must be [x, y, z]")
            arr[j] = [_number(v, f"{where}.points_eye_mm[{j}]") * 1e-3 for v in p]
        rel = arr - c
        r = np.linalg.norm(rel, axis=1)
        off = np.abs(r - R)
        if off.max() > MAX_OFF_SURFACE_MM * 1e-3:
            j = int(off.argmax())
            raise VesselError(
                f"{where}.points_eye_mm[{j}] is {off[j] * 1e3:.2f} mm off the retina surface"
            )
        arr = c + rel * (R / r)[:, None]
        if np.linalg.norm(np.diff(arr, axis=0), axis=1).min() < 1e-9:
            raise VesselError(f"{where} repeats a point")
        out.append(arr)
        label = br.get("name", f"branch {i}")
        names.append(label if isinstance(label, str) else f"branch {i}")
    return Vessel(name, diameter * 1e-3, tuple(out), tuple(names))


MAX_VESSEL_FILE_BYTES = 4 << 20
"""Vessel files larger than this are refused unread (8 branches of 5,000 points take about
1 MB)."""


def load_vessel(path: str | Path, eye: EyeGeometry) -> Vessel:
    """Read and check a vessel file (regular files only, at most ``MAX_VESSEL_FILE_BYTES``).

    Raises:
        VesselError: If the file is refused or the vessel is invalid (:func:`parse_vessel`).
    """
    try:
        obj = read_json_file(path, MAX_VESSEL_FILE_BYTES)
    except FileRefused as e:
        raise VesselError(str(e)[:300]) from None
    return parse_vessel(obj, eye)


def default_vessel(eye: EyeGeometry, path: str = "") -> Vessel:
    """The configured vessel (``VesselTaskConfig.vessel_path``), or the shipped one."""
    return load_vessel(path or DEFAULT_VESSEL, eye)


class VesselTask:
    """The live score of one run along a vessel, and the optional guidance fixture.

    Per tick (``update``): the tip (eye frame, the true one) is projected radially onto the
    retina; its lateral distance is the distance of that point from the centreline (the
    resampled polyline); its height is its distance above the retina. Ticks count toward the lateral
    and height figures while the tip is within ``active_height_m`` of the retina and
    ``ON_VESSEL_M`` of the centreline; a
    centreline sample is *covered* once the tip passes within one diameter of it, and
    ``progress`` is the covered fraction.
    """

    def __init__(self, vessel: Vessel, eye: EyeGeometry, config: VesselTaskConfig):
        self.vessel = vessel
        self._c = eye.center_eye
        self._R = eye.retina_radius
        self._samples = vessel.samples
        ends = np.cumsum([len(_resample(br, RESAMPLE_M)) for br in vessel.branches]) - 1
        self._joined = np.ones(len(self._samples), dtype=bool)
        self._joined[ends] = False  # No segment from one branch's end to the next's start.
        self.active_height_m = config.active_height_mm * 1e-3
        self.fixture = False
        self.fixture_gain = config.fixture_gain
        self.fixture_capture_m = config.fixture_capture_mm * 1e-3
        self.active = False
        self.reset(0.0)

    def reset(self, t: float) -> None:
        self.t0 = t
        self.t = t
        self.n = 0
        self.lateral_sum = 0.0
        self.lateral_max = 0.0
        self.height_sum = 0.0
        self.lateral_now = math.nan
        self.height_now = math.nan
        self.peak_tip_mN = 0.0
        self.peak_sclera_mN = 0.0
        self.alarms = 0
        self._latched: set[tuple[str, float]] = set()
        self._covered = np.zeros(len(self._samples), dtype=bool)

    def _nearest(
        self, p_surface: np.ndarray, d2: np.ndarray | None = None
    ) -> tuple[np.ndarray, float]:
        """The nearest point of the centreline (on the segments beside the nearest sample);
        ``d2``: the squared distances to the samples, if already known."""
        S = self._samples
        if d2 is None:
            d = S - p_surface
            d2 = np.asarray(np.einsum("ij,ij->i", d, d))
        i = int(np.argmin(d2))
        best, best_d2 = S[i], float(d2[i])
        for j in (i - 1, i):
            if 0 <= j < len(S) - 1 and self._joined[j]:
                a, ab = S[j], S[j + 1] - S[j]
                u = min(max(float((p_surface - a) @ ab) / float(ab @ ab), 0.0), 1.0)
                q = a + u * ab
                e = p_surface - q
                if float(e @ e) < best_d2:
                    best, best_d2 = q, float(e @ e)
        return best, math.sqrt(best_d2)

    def update(
        self,
        t: float,
        tip_p_eye: np.ndarray,
        *,
        tip_force_mN: float,
        sclera_force_mN: float,
        latched: tuple[tuple[str, float], ...] = (),
    ) -> None:
        """One tick: ``tip_p_eye`` in the true eye frame, forces from ground truth."""
        self.t = t
        rel = tip_p_eye - self._c
        r = math.sqrt(float(rel @ rel))
        height = self._R - r
        p_surface = self._c + rel * (self._R / r)
        d = self._samples - p_surface
        d2 = np.einsum("ij,ij->i", d, d)
        _, lateral = self._nearest(p_surface, d2)
        self.lateral_now, self.height_now = lateral, height
        self.peak_tip_mN = max(self.peak_tip_mN, tip_force_mN)
        self.peak_sclera_mN = max(self.peak_sclera_mN, sclera_force_mN)
        for key in latched:
            if key not in self._latched:
                self._latched.add(key)
                self.alarms += 1
        if height > self.active_height_m or lateral > ON_VESSEL_M:
            return
        self.n += 1
        self.lateral_sum += lateral
        self.lateral_max = max(self.lateral_max, lateral)
        self.height_sum += height
        self._covered |= d2 <= self.vessel.diameter_m**2

    def fixture_goal(self, p_eye: np.ndarray) -> np.ndarray:
        """The goal pulled toward the centreline at its own height (within the capture)."""
        rel = p_eye - self._c
        r = math.sqrt(float(rel @ rel))
        nearest, _ = self._nearest(self._c + rel * (self._R / r))
        q = self._c + (nearest - self._c) * (r / self._R)  # At the goal's height.
        d = q - p_eye
        if float(d @ d) > self.fixture_capture_m**2:
            return p_eye
        return p_eye + self.fixture_gain * d

    @property
    def progress(self) -> float:
        return float(self._covered.mean())

    def summary(self) -> dict[str, Any]:
        n = max(self.n, 1)
        return {
            "vessel": self.vessel.name,
            "fixture": self.fixture,
            "lateral_mean_mm": self.lateral_sum / n * 1e3,
            "lateral_max_mm": self.lateral_max * 1e3,
            "height_mean_mm": self.height_sum / n * 1e3,
            "progress": self.progress,
            "peak_tip_force_mN": self.peak_tip_mN,
            "peak_sclera_force_mN": self.peak_sclera_mN,
            "alarms": self.alarms,
            "duration_s": self.t - self.t0,
            "ticks_scored": self.n,
        }


__all__ = [
    "DEFAULT_VESSEL",
    "Vessel",
    "VesselError",
    "VesselTask",
    "VesselTaskConfig",
    "default_vessel",
    "load_vessel",
    "parse_vessel",
]
