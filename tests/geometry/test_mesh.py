import numpy as np
import pytest

from shbmm.geometry.mesh import CANONICAL_LANDMARKS, face_mesh, vertex_normals


def test_grid_topology_is_consistent():
    m = face_mesh(41)
    rows, cols = m.shape
    assert m.n_vertices == rows * cols
    assert len(m.triangles) == 2 * (rows - 1) * (cols - 1)
    assert m.triangles.min() == 0 and m.triangles.max() == m.n_vertices - 1
    # every interior edge is shared by exactly two triangles (a manifold grid)
    e = np.sort(
        np.concatenate([m.triangles[:, [0, 1]], m.triangles[:, [1, 2]], m.triangles[:, [2, 0]]]),
        axis=1,
    )
    _, counts = np.unique(e, axis=0, return_counts=True)
    assert set(counts) <= {1, 2}


def test_landmarks_sit_at_their_canonical_positions():
    m = face_mesh()
    for name, (x, y) in CANONICAL_LANDMARKS.items():
        assert np.hypot(*(m.uv[m.landmarks[name]] - (x, y))) < 1.5 * m.spacing, name
    assert len(m.landmark_names) == len(m.landmark_vertices) == m.n_major + len(m.contour)
    # the contour runs from the right temple (x<0) over the chin to the left temple (x>0)
    cx = m.uv[m.contour, 0]
    assert cx[0] < -50 and cx[-1] > 50 and m.uv[m.contour, 1].min() < -70


def test_flat_grid_normals_point_out_of_the_face():
    m = face_mesh(21)
    flat = np.column_stack([m.uv, np.zeros(m.n_vertices)])
    n = vertex_normals(flat, m.triangles)
    assert np.allclose(n, [0, 0, 1])


def test_normals_of_a_sphere_are_radial():
    # a sphere sampled on a lat-long grid: vertex normals approach the radial direction
    th, ph = np.meshgrid(np.linspace(0.3, 2.8, 40), np.linspace(-1.5, 1.5, 40), indexing="ij")
    v = np.stack([np.sin(th) * np.sin(ph), np.cos(th), np.sin(th) * np.cos(ph)], -1).reshape(-1, 3)
    idx = np.arange(1600).reshape(40, 40)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]
    tris = np.concatenate(
        [np.stack([a, c, b], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)]
    )
    n = vertex_normals(v, tris)
    inner = (idx[1:-1, 1:-1]).ravel()
    cos = np.abs((n[inner] * v[inner]).sum(1))
    assert cos.min() > 0.999


def test_repeated_vertices_accumulate_every_triangle():
    # a fan of 6 triangles around vertex 0: fancy-index += would keep one contribution only
    ang = np.linspace(0, 2 * np.pi, 7)[:-1]
    v = np.vstack([[0, 0, 1.0], np.column_stack([np.cos(ang), np.sin(ang), np.zeros(6)])])
    tris = np.array([[0, 1 + i, 1 + (i + 1) % 6] for i in range(6)])
    assert np.allclose(vertex_normals(v, tris)[0], [0, 0, 1], atol=1e-12)


def test_bad_resolution():
    with pytest.raises(ValueError, match="resolution"):
        face_mesh(3)
    with pytest.raises(ValueError, match="vertices"):
        vertex_normals(np.zeros((4, 2)), np.array([[0, 1, 2]]))
