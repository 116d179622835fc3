"""The committed assets are what the repo's scripts make."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import trimesh

from assets.eye_meshes import MESH_DIR, write_meshes
from server.model.mjcf import MJCF_PATH, build_mjcf, load_model


def test_mesh_script_reproduces_committed_meshes(tmp_path: Path):
    for path in write_meshes(tmp_path):
        committed = trimesh.load_mesh(MESH_DIR / path.name)
        fresh = trimesh.load_mesh(path)
        assert isinstance(committed, trimesh.Trimesh) and isinstance(fresh, trimesh.Trimesh)
        assert committed.faces.shape == fresh.faces.shape
        assert np.allclose(committed.vertices, fresh.vertices, atol=1e-9)


def test_committed_mjcf_is_the_generated_model():
    assert MJCF_PATH.read_text() == build_mjcf(meshdir="meshes")
    from_file = mujoco.MjModel.from_xml_path(str(MJCF_PATH))
    generated = load_model()
    assert from_file.nq == generated.nq == 31 + 3  # The robot, then the globe's hinges.
    assert from_file.neq == generated.neq == 24
    assert np.allclose(from_file.jnt_range, generated.jnt_range)
