"""Triangle meshes of the MuJoCo model's geoms, in scene units, for drawing.

Each geom becomes a mesh in its own frame plus its pose in its body frame, so the page can
send a mesh once and afterwards move only its body. Primitives follow MuJoCo's size
conventions (box half-extents; cylinder and capsule radius and half-length along z).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
import trimesh

from web_ui.frames import MM_PER_M


class UnsupportedGeom(ValueError):
    """A geom type the page cannot draw (planes, height fields, signed distance fields)."""


@dataclass(frozen=True)
class GeomMesh:
    """One geom, ready for ``scene.add_mesh_simple``.

    Attributes:
        geom_id: MuJoCo geom index.
        body_id: The body the geom is fixed to.
        vertices: (V, 3) float32, the geom's own frame, scene units.
        faces: (F, 3) uint32.
        pos: Geom position in its body frame, scene units.
        quat: Geom orientation in its body frame, wxyz.
        rgb: Colour, 0-255.
        opacity: None when opaque.
        shape_key: Equal for geoms with identical meshes (batchable).
    """

    geom_id: int
    body_id: int
    vertices: np.ndarray
    faces: np.ndarray
    pos: np.ndarray
    quat: np.ndarray
    rgb: tuple[int, int, int]
    opacity: float | None
    shape_key: tuple


def _primitive(model: mujoco.MjModel, g: int, scale: float) -> trimesh.Trimesh:
    kind = int(model.geom_type[g])
    size = np.asarray(model.geom_size[g], dtype=float) * scale
    G = mujoco.mjtGeom
    if kind == G.mjGEOM_BOX:
        return trimesh.creation.box(extents=2.0 * size)
    if kind == G.mjGEOM_CYLINDER:
        return trimesh.creation.cylinder(radius=size[0], height=2.0 * size[1], sections=24)
    if kind == G.mjGEOM_CAPSULE:
        return trimesh.creation.capsule(height=2.0 * size[1], radius=size[0], count=[16, 16])
    if kind == G.mjGEOM_SPHERE:
        return trimesh.creation.icosphere(subdivisions=2, radius=size[0])
    if kind == G.mjGEOM_ELLIPSOID:
        mesh = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
        mesh.apply_scale(size)
        return mesh
    if kind == G.mjGEOM_MESH:
        m = int(model.geom_dataid[g])
        v0, nv = int(model.mesh_vertadr[m]), int(model.mesh_vertnum[m])
        f0, nf = int(model.mesh_faceadr[m]), int(model.mesh_facenum[m])
        vertices = np.asarray(model.mesh_vert[v0 : v0 + nv], dtype=float) * scale
        faces = np.asarray(model.mesh_face[f0 : f0 + nf], dtype=np.int64)
        return trimesh.Trimesh(vertices, faces, process=False)
    raise UnsupportedGeom(f"geom {g} has type {kind}, which the page does not draw")


def geom_mesh(model: mujoco.MjModel, g: int, scale: float = MM_PER_M) -> GeomMesh:
    """The mesh of geom ``g`` in scene units (``scale`` units per metre)."""
    mesh = _primitive(model, g, scale)
    rgba = np.asarray(model.geom_rgba[g], dtype=float)
    alpha = float(rgba[3])
    kind = int(model.geom_type[g])
    data = int(model.geom_dataid[g]) if kind == mujoco.mjtGeom.mjGEOM_MESH else -1
    return GeomMesh(
        geom_id=g,
        body_id=int(model.geom_bodyid[g]),
        vertices=np.asarray(mesh.vertices, dtype=np.float32),
        faces=np.asarray(mesh.faces, dtype=np.uint32),
        pos=np.asarray(model.geom_pos[g], dtype=float) * scale,
        quat=np.asarray(model.geom_quat[g], dtype=float),
        rgb=(int(rgba[0] * 255), int(rgba[1] * 255), int(rgba[2] * 255)),
        opacity=None if alpha >= 0.999 else alpha,
        shape_key=(kind, data, *np.round(model.geom_size[g], 9)),
    )


def drawable_geoms(model: mujoco.MjModel, scale: float = MM_PER_M) -> list[GeomMesh]:
    """Every geom of the model the page can draw, skipping invisible (alpha 0) ones."""
    out = []
    for g in range(model.ngeom):
        if model.geom_rgba[g][3] <= 0.0:
            continue
        try:
            out.append(geom_mesh(model, g, scale))
        except UnsupportedGeom:
            continue
    return out


def ellipsoid(semi_axes: tuple[float, float, float], subdivisions: int = 3) -> trimesh.Trimesh:
    """A triangulated ellipsoid centred at the origin."""
    mesh = trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0)
    mesh.apply_scale(np.asarray(semi_axes, dtype=float))
    return mesh
