"""The MuJoCo model's geoms as instances of shared meshes, in scene units, for batched drawing.

A geom is a mesh in its own frame, a per-axis scale, and its pose in its body frame. Boxes,
cylinders, spheres and ellipsoids share one unit mesh per kind (the scale carries MuJoCo's
size: box half-extents, cylinder radius and half-length along z, radii), so every geom of a
kind is one instance of one batched handle. A capsule's caps must not stretch, so a capsule
either shares its own mesh with capsules of the same size (the snake's links) or is drawn as a
unit cylinder plus two unit spheres (``split_capsule``); meshes share only with the same mesh.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import mujoco
import numpy as np
import trimesh

from web_ui.frames import MM_PER_M


class UnsupportedGeom(ValueError):
    """A geom type the page cannot draw (planes, height fields, signed distance fields)."""


@dataclass(frozen=True)
class GeomShape:
    """One geom as an instance of a shared mesh.

    Attributes:
        geom_id: MuJoCo geom index.
        body_id: The body the geom is fixed to.
        shape_key: Geoms with equal keys share ``vertices`` and ``faces``.
        vertices: (V, 3) float32 of the shared mesh, scene units before ``scale``.
        faces: (F, 3) uint32.
        scale: (3,) per-axis scale of the shared mesh for this geom.
        pos: Geom position in its body frame, scene units.
        quat: Geom orientation in its body frame, wxyz.
        rgb: Colour, 0-255.
        opacity: None when opaque.
    """

    geom_id: int
    body_id: int
    shape_key: tuple
    vertices: np.ndarray
    faces: np.ndarray
    scale: np.ndarray
    pos: np.ndarray
    quat: np.ndarray
    rgb: tuple[int, int, int]
    opacity: float | None


def _unit_cylinder(sections: int = 32) -> trimesh.Trimesh:
    """Radius 1, z from -1 to 1, with the caps' vertices apart from the side's.

    The page computes vertex normals by averaging faces; shared rim vertices would tilt the
    side's normals toward the axis, which a long thin instance (the shaft) shows as streaks.
    """
    a = np.linspace(0.0, 2.0 * np.pi, sections, endpoint=False)
    ring = np.stack([np.cos(a), np.sin(a)], axis=1)
    k = np.arange(sections)
    nxt = (k + 1) % sections
    side = np.vstack([np.c_[ring, -np.ones(sections)], np.c_[ring, np.ones(sections)]])
    faces = [np.c_[k, nxt, sections + nxt], np.c_[k, sections + nxt, sections + k]]
    vertices = [side]
    for z in (-1.0, 1.0):
        base = sum(len(v) for v in vertices)
        vertices.append(np.vstack([[0.0, 0.0, z], np.c_[ring, np.full(sections, z)]]))
        tri = np.c_[np.zeros(sections, dtype=int), 1 + k, 1 + nxt] + base
        faces.append(tri if z > 0 else tri[:, [0, 2, 1]])
    return trimesh.Trimesh(np.vstack(vertices), np.vstack(faces), process=False)


def _unit(kind: int) -> trimesh.Trimesh:
    G = mujoco.mjtGeom
    if kind == G.mjGEOM_BOX:
        box = trimesh.creation.box(extents=(2.0, 2.0, 2.0))
        box.unmerge_vertices()  # Crisp faces: no normals averaged across the edges.
        return box
    if kind == G.mjGEOM_CYLINDER:
        return _unit_cylinder()
    if kind == G.mjGEOM_SPHERE:
        return trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    return trimesh.creation.icosphere(subdivisions=3, radius=1.0)  # Ellipsoid.


def _shape(
    model: mujoco.MjModel, g: int, scale: float
) -> tuple[tuple, trimesh.Trimesh, np.ndarray]:
    """(shape key, shared mesh, per-axis scale) of geom g."""
    G = mujoco.mjtGeom
    kind = int(model.geom_type[g])
    size = np.asarray(model.geom_size[g], dtype=float) * scale
    if kind in (G.mjGEOM_BOX, G.mjGEOM_ELLIPSOID):
        return (kind,), _unit(kind), size.copy()
    if kind == G.mjGEOM_CYLINDER:
        return (kind,), _unit(kind), np.array([size[0], size[0], size[1]])
    if kind == G.mjGEOM_SPHERE:
        return (kind,), _unit(kind), np.full(3, size[0])
    if kind == G.mjGEOM_CAPSULE:
        mesh = trimesh.creation.capsule(height=2.0 * size[1], radius=size[0], count=[16, 16])
        return (kind, round(size[0], 9), round(size[1], 9)), mesh, np.ones(3)
    if kind == G.mjGEOM_MESH:
        m = int(model.geom_dataid[g])
        v0, nv = int(model.mesh_vertadr[m]), int(model.mesh_vertnum[m])
        f0, nf = int(model.mesh_faceadr[m]), int(model.mesh_facenum[m])
        vertices = np.asarray(model.mesh_vert[v0 : v0 + nv], dtype=float) * scale
        faces = np.asarray(model.mesh_face[f0 : f0 + nf], dtype=np.int64)
        return (kind, m), trimesh.Trimesh(vertices, faces, process=False), np.ones(3)
    raise UnsupportedGeom(f"geom {g} has type {kind}, which the page does not draw")


def split_capsule(
    shape: GeomShape, model: mujoco.MjModel, scale: float = MM_PER_M
) -> list[GeomShape]:
    """A capsule geom as a unit-cylinder instance and two unit-sphere caps (same geom id)."""
    G = mujoco.mjtGeom
    if shape.shape_key[0] != G.mjGEOM_CAPSULE:
        return [shape]
    radius, half = (float(v) * scale for v in model.geom_size[shape.geom_id][:2])
    cylinder, sphere = int(G.mjGEOM_CYLINDER), int(G.mjGEOM_SPHERE)
    unit_cylinder, unit_sphere = _unit(cylinder), _unit(sphere)
    w, x, y, z = shape.quat
    # The capsule's axis (its local z) in the body frame, from the wxyz quaternion.
    axis = np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])
    parts = [
        dataclasses.replace(
            shape,
            shape_key=(cylinder,),
            vertices=np.asarray(unit_cylinder.vertices, dtype=np.float32),
            faces=np.asarray(unit_cylinder.faces, dtype=np.uint32),
            scale=np.array([radius, radius, half]),
        )
    ]
    for sign in (-1.0, 1.0):
        parts.append(
            dataclasses.replace(
                shape,
                shape_key=(sphere,),
                vertices=np.asarray(unit_sphere.vertices, dtype=np.float32),
                faces=np.asarray(unit_sphere.faces, dtype=np.uint32),
                scale=np.full(3, radius),
                pos=shape.pos + sign * half * axis,
            )
        )
    return parts


def geom_shape(model: mujoco.MjModel, g: int, scale: float = MM_PER_M) -> GeomShape:
    """Geom ``g`` in scene units (``scale`` units per metre)."""
    key, mesh, instance_scale = _shape(model, g, scale)
    rgba = np.asarray(model.geom_rgba[g], dtype=float)
    alpha = float(rgba[3])
    return GeomShape(
        geom_id=g,
        body_id=int(model.geom_bodyid[g]),
        shape_key=key,
        vertices=np.asarray(mesh.vertices, dtype=np.float32),
        faces=np.asarray(mesh.faces, dtype=np.uint32),
        scale=instance_scale,
        pos=np.asarray(model.geom_pos[g], dtype=float) * scale,
        quat=np.asarray(model.geom_quat[g], dtype=float),
        rgb=(int(rgba[0] * 255), int(rgba[1] * 255), int(rgba[2] * 255)),
        opacity=None if alpha >= 0.999 else alpha,
    )


def drawable_geoms(model: mujoco.MjModel, scale: float = MM_PER_M) -> list[GeomShape]:
    """Every geom the page can draw, skipping invisible (alpha 0) ones."""
    out = []
    for g in range(model.ngeom):
        if model.geom_rgba[g][3] <= 0.0:
            continue
        try:
            out.append(geom_shape(model, g, scale))
        except UnsupportedGeom:
            continue
    return out


def ellipsoid(semi_axes: tuple[float, float, float], subdivisions: int = 3) -> trimesh.Trimesh:
    """A triangulated ellipsoid centred at the origin."""
    mesh = trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0)
    mesh.apply_scale(np.asarray(semi_axes, dtype=float))
    return mesh


def spherical_zone(
    radius: float, cos_lo: float, cos_hi: float, rings: int = 48, segments: int = 96
) -> tuple[np.ndarray, np.ndarray]:
    """The part of a sphere (centre 0) whose polar cosine about +z is in [cos_lo, cos_hi].

    A latitude-longitude grid whose first and last rings lie exactly on the bounds, so a cut
    shell has a smooth circular edge (the phantom's STL caps drop whole triangles, which
    leaves a saw-tooth edge). Faces wind outward. Returns (vertices float32, faces uint32).
    """
    theta = np.linspace(math.acos(np.clip(cos_hi, -1, 1)), math.acos(np.clip(cos_lo, -1, 1)), rings)
    phi = np.linspace(0.0, 2.0 * math.pi, segments, endpoint=False)
    st, ct = np.sin(theta)[:, None], np.cos(theta)[:, None]
    v = np.stack(
        [
            st * np.cos(phi)[None, :],
            st * np.sin(phi)[None, :],
            np.broadcast_to(ct, (rings, segments)),
        ],
        axis=-1,
    ).reshape(-1, 3)
    i = np.arange(rings - 1)[:, None] * segments
    j = np.arange(segments)[None, :]
    a, b = i + j, i + (j + 1) % segments
    c, d = a + segments, b + segments
    faces = np.concatenate(
        [np.stack([a, c, b], -1).reshape(-1, 3), np.stack([b, c, d], -1).reshape(-1, 3)]
    )
    return (radius * v).astype(np.float32), faces.astype(np.uint32)
