"""Build the eye phantom's meshes with trimesh (anatomical frame, metres).

Run ``python assets/eye_meshes.py`` to rewrite ``assets/meshes/*.stl``; a test checks
that the committed files are what this script makes from the default EyeConfig.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import trimesh

from server.model.robot_config import EyeConfig

MESH_DIR = Path(__file__).resolve().parent / "meshes"


def _sphere(radius: float, subdivisions: int = 3) -> trimesh.Trimesh:
    return trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)


def _cut_cap(mesh: trimesh.Trimesh, direction: np.ndarray, cos_max: float) -> trimesh.Trimesh:
    """Drop the faces whose centres lie within the cone ``cos(angle) > cos_max``."""
    centres = mesh.triangles_center
    cosines = centres @ direction / np.linalg.norm(centres, axis=1)
    keep = cosines <= cos_max
    out = trimesh.Trimesh(mesh.vertices, mesh.faces[keep], process=False)
    out.remove_unreferenced_vertices()
    return out


def build_meshes(eye: EyeConfig) -> dict[str, trimesh.Trimesh]:
    """Globe wall (outer surface, cornea opening), retina, lens and the port ring."""
    axis = np.array([0.0, 0.0, 1.0])
    limbus_cos = float(np.sqrt(1.0 - (eye.limbus_radius_m / eye.outer_radius_m) ** 2))
    globe = _cut_cap(_sphere(eye.outer_radius_m, 4), axis, limbus_cos)
    cornea = _sphere(eye.outer_radius_m * 0.64, 3)
    cornea.apply_translation([0.0, 0.0, eye.outer_radius_m - eye.outer_radius_m * 0.64 + 0.0008])
    cornea = _cut_cap(cornea, -axis, -0.2)
    # The retina covers the back of the eye, up to the ora serrata (~60° from the back pole).
    retina = _cut_cap(_sphere(eye.retina_radius_m, 4), axis, 0.35)
    lens = _sphere(1.0, 3)
    lens.apply_scale(eye.lens_semi_axes_m)
    lens.apply_translation([0.0, 0.0, eye.lens_center_m])
    alpha = eye.port_polar_angle_rad
    ring = trimesh.creation.annulus(r_min=0.0006, r_max=0.0011, height=eye.wall_thickness_m)
    direction = np.array(
        [
            np.sin(alpha) * np.cos(eye.port_azimuth_rad),
            np.sin(alpha) * np.sin(eye.port_azimuth_rad),
            np.cos(alpha),
        ]
    )
    align = trimesh.geometry.align_vectors(axis, direction)
    ring.apply_transform(align)
    ring.apply_translation(direction * eye.port_radius_m)
    return {"globe": globe, "cornea": cornea, "retina": retina, "lens": lens, "port": ring}


def write_meshes(out_dir: Path, eye: EyeConfig | None = None) -> list[Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, mesh in build_meshes(eye or EyeConfig()).items():
        path = out_dir / f"eye_{name}.stl"
        mesh.export(path)
        paths.append(path)
    return paths


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", type=Path, default=MESH_DIR)
    for path in write_meshes(parser.parse_args().out):
        print(path)


if __name__ == "__main__":
    main()
