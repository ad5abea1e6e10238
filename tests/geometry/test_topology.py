"""Models with a mesh of their own: built, saved, loaded and checked."""

import dataclasses

import numpy as np
import pytest

from shbmm.data.ibug import landmark_model
from shbmm.geometry.topology import free_mesh, mesh_arrays, mesh_from_arrays
from shbmm.model import load_model


def test_free_mesh_keeps_triangles_and_landmarks():
    v = np.array([[0, 0, 1], [1, 0, 1], [0, 1, 1.0]])
    m = free_mesh(v, [[0, 1, 2]], {"a": 2})
    assert m.n_vertices == 3 and m.landmark_names == ["a"] and list(m.landmark_vertices) == [2]
    for bad, msg in (([[0, 1, 3]], "vertex indices in"), ([[0.0, 1, 2]], "integers")):
        with pytest.raises(ValueError, match=msg):
            free_mesh(v, bad)
    with pytest.raises(ValueError, match="out of range"):
        free_mesh(v, [[0, 1, 2]], {"a": 5})


def test_a_model_with_its_own_topology_saves_and_loads(small_model, tmp_path):
    m = landmark_model(small_model, "ibug68")
    back = load_model(m.save(tmp_path / "m.npz"))
    assert back.hash == m.hash and back.mesh.landmark_names == m.mesh.landmark_names
    assert np.array_equal(back.mesh.landmark_vertices, m.mesh.landmark_vertices)
    assert np.array_equal(back.mesh.triangles, m.mesh.triangles)
    assert load_model(small_model.save(tmp_path / "plain.npz")).topology is None


def test_a_damaged_stored_mesh_is_refused(small_model):
    arrays = mesh_arrays(landmark_model(small_model).mesh)
    n = small_model.n_vertices
    assert mesh_from_arrays("m.npz", {}, n) is None
    bad = dict(arrays, mesh_landmarks=arrays["mesh_landmarks"] + n)
    with pytest.raises(ValueError, match=r"m\.npz: mesh_landmarks: expected vertex indices"):
        mesh_from_arrays("m.npz", bad, n)
    with pytest.raises(ValueError, match="mesh_uv: expected"):
        mesh_from_arrays("m.npz", dict(arrays, mesh_uv=arrays["mesh_uv"][:-1]), n)
    with pytest.raises(ValueError, match="lacks key"):
        mesh_from_arrays("m.npz", {"mesh_triangles": arrays["mesh_triangles"]}, n)
    with pytest.raises(ValueError, match="mesh_info"):
        mesh_from_arrays("m.npz", dict(arrays, mesh_info=np.array("[")), n)
    assert dataclasses.replace(small_model).topology is None
