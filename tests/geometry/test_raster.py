"""Tests of shbmm.geometry.raster against brute-force references and analytic ground truth."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from shbmm.geometry import _raster_core
from shbmm.geometry.occlusion import cast_shadow, occluded, visible_vertices
from shbmm.geometry.raster import Raster, interpolate, rasterize

TOL = _raster_core._BARY_TOL
DEGENERATE = _raster_core._DEGENERATE_TOL


# ------------------------------------------------------------------------------------ references


def _area(a, b, c):
    return (b[0] - a[0]) * (c[1] - a[1]) - (c[0] - a[0]) * (b[1] - a[1])


def brute_rasterize(vertices, triangles, shape):
    """Loop over every pixel and triangle; signed-area barycentrics; also the runner-up depth."""
    h, w = shape
    tri = np.full((h, w), -1)
    bary = np.zeros((h, w, 3))
    depth = np.full((h, w), -np.inf)
    second = np.full((h, w), -np.inf)
    corners = [[tuple(vertices[i]) for i in t] for t in np.asarray(triangles).tolist()]
    for r in range(h):
        for c in range(w):
            for k, (a, b, d) in enumerate(corners):
                if not np.isfinite([a, b, d]).all():
                    continue
                area = _area(a, b, d)
                side = max(
                    max(a[0], b[0], d[0]) - min(a[0], b[0], d[0]),
                    max(a[1], b[1], d[1]) - min(a[1], b[1], d[1]),
                )
                if abs(area) <= DEGENERATE * side**2:
                    continue
                p = (c, r)
                wts = (_area(p, b, d) / area, _area(a, p, d) / area, _area(a, b, p) / area)
                if min(wts) < -TOL:
                    continue
                z = wts[0] * a[2] + wts[1] * b[2] + wts[2] * d[2]
                if z > depth[r, c]:
                    second[r, c] = depth[r, c]
                    depth[r, c], tri[r, c], bary[r, c] = z, k, wts
                elif z > second[r, c]:
                    second[r, c] = z
    return tri, bary, depth, second


def brute_occluded(points, vertices, triangles, direction, eps):
    """Möller–Trumbore, vectorised over (point, triangle) pairs."""
    d = np.asarray(direction, float) / np.linalg.norm(direction)
    v0, v1, v2 = (vertices[triangles[:, i]] for i in range(3))
    e1, e2 = v1 - v0, v2 - v0
    pvec = np.cross(d, e2)
    det = np.einsum("ij,ij->i", e1, pvec)
    good = np.abs(det) > 1e-12
    inv = np.where(good, 1 / np.where(good, det, 1), 0)
    tvec = points[:, None, :] - v0[None]
    u = np.einsum("ptj,tj->pt", tvec, pvec) * inv
    qvec = np.cross(tvec, e1[None])
    v = (qvec @ d) * inv
    t = np.einsum("ptj,tj->pt", qvec, e2) * inv
    hit = good & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > eps)
    return hit.any(axis=1)


# ---------------------------------------------------------------------------------------- meshes


def random_triangles(seed, shape=(20, 24), n=60):
    """Triangles of varied size, partly outside the image, with slivers and degenerate cases."""
    rng = np.random.default_rng(seed)
    h, w = shape
    centre = rng.uniform([-3, -3], [w + 2, h + 2], size=(n, 2))
    scale = np.exp(rng.uniform(np.log(0.4), np.log(12), size=n))
    xy = centre[:, None] + scale[:, None, None] * rng.normal(size=(n, 3, 2))
    sliver = rng.choice(n, 8, replace=False)
    a, b = xy[sliver, 0], xy[sliver, 1]
    perp = np.stack([-(b - a)[:, 1], (b - a)[:, 0]], 1)
    xy[sliver, 2] = a + 0.4 * (b - a) + 0.01 * perp
    xy[0] = [[2, 3], [12, 3], [12, 11]]  # integer corners: pixel centres on edges
    xy[1] = [[2, 3], [12, 11], [2, 11]]
    xy[2] = [[1, 1], [5, 5], [9, 9]]  # collinear
    z = rng.uniform(0, 10, size=(n, 3))
    z[1] = z[0][[0, 2, 2]]  # roughly coplanar neighbour
    vertices = np.concatenate([xy, z[..., None]], axis=2).reshape(-1, 3)
    vertices[3 * 5 + 1, 1] = np.nan
    triangles = np.arange(3 * n).reshape(n, 3)
    triangles[6] = [9, 9, 10]  # repeated vertex
    flip = rng.random(n) < 0.5
    triangles[flip] = triangles[flip][:, ::-1]
    return vertices, triangles


def grid(n, lo=-1.0, hi=1.0, height=None):
    """n × n height-field grid: (n², 3) vertices and (2(n−1)², 3) triangles."""
    s = np.linspace(lo, hi, n)
    x, y = np.meshgrid(s, s)
    z = np.zeros_like(x) if height is None else height(x, y)
    vertices = np.stack([x, y, z], -1).reshape(-1, 3)
    i = np.arange(n - 1)
    a = (i[:, None] * n + i[None, :]).ravel()
    triangles = np.concatenate(
        [np.stack([a, a + 1, a + n + 1], 1), np.stack([a, a + n + 1, a + n], 1)]
    )
    return vertices, triangles


def unit_vectors(rng, k):
    v = rng.normal(size=(k, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


# ------------------------------------------------------------------------------------- rasterize


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_rasterize_matches_brute_force(seed):
    vertices, triangles = random_triangles(seed)
    shape = (20, 24)
    r = rasterize(vertices, triangles, shape)
    tri, bary, depth, second = brute_rasterize(vertices, triangles, shape)
    assert r.tri.dtype == np.int32 and r.bary.dtype == np.float32 and r.depth.dtype == np.float32
    assert r.shape == shape and r.bary.shape == (*shape, 3)
    np.testing.assert_array_equal(r.mask, tri >= 0)
    assert r.mask.sum() > 100
    clear = (tri >= 0) & (depth > second + 1e-6)
    np.testing.assert_array_equal(r.tri[clear], tri[clear])
    same = r.tri == tri
    np.testing.assert_allclose(r.bary[same], bary[same], atol=1e-5)
    np.testing.assert_allclose(r.depth[r.mask], depth[r.mask], rtol=1e-6, atol=1e-5)
    assert np.all(r.depth[~r.mask] == -np.inf) and np.all(r.bary[~r.mask] == 0)
    # Interpolated depth is the winning triangle's barycentric combination of its vertex z.
    zc = vertices[:, 2][triangles[r.tri[r.mask]]]
    np.testing.assert_allclose(r.depth[r.mask], (r.bary[r.mask] * zc).sum(1), atol=1e-4)


def test_rasterize_skips_bad_triangles_and_accepts_both_windings():
    vertices, triangles = random_triangles(0)
    r = rasterize(vertices, triangles, (20, 24))
    for skipped in (2, 5, 6):  # collinear, NaN vertex, repeated vertex
        assert not np.any(r.tri == skipped)
    square = np.array([[2, 2, 1.0], [8, 2, 1.0], [8, 6, 1.0], [2, 6, 1.0]])
    cw = rasterize(square, [[0, 1, 2], [0, 2, 3]], (10, 10))
    ccw = rasterize(square, [[2, 1, 0], [3, 2, 0]], (10, 10))
    np.testing.assert_array_equal(cw.mask, ccw.mask)
    assert cw.mask.sum() == 7 * 5  # boundary pixel centres are covered
    # On the shared diagonal both triangles tie exactly: the lower index wins.
    assert cw.tri[2, 2] == 0 and cw.tri[6, 8] == 0 and cw.tri[6, 2] == 1


def test_rasterize_chunked_equals_unchunked(monkeypatch):
    vertices, triangles = random_triangles(5)
    big = np.array([[-30, -30, 0.5], [80, 5, 9], [5, 70, 3]])
    vertices = np.concatenate([vertices, big])
    triangles = np.concatenate(
        [triangles, [[len(vertices) - 3, len(vertices) - 2, len(vertices) - 1]]]
    )
    ref = rasterize(vertices, triangles, (20, 24))
    monkeypatch.setattr(_raster_core, "CHUNK", 7)
    small = rasterize(vertices, triangles, (20, 24))
    np.testing.assert_array_equal(small.tri, ref.tri)
    np.testing.assert_array_equal(small.bary, ref.bary)
    np.testing.assert_array_equal(small.depth, ref.depth)


@settings(max_examples=25, deadline=None, database=None)
@given(seed=st.integers(0, 2**32 - 1), data=st.data())
def test_rasterize_invariant_to_triangle_order(seed, data):
    rng = np.random.default_rng(seed)
    n = 30
    vertices = np.concatenate([rng.uniform(-2, 14, (n, 2)), rng.integers(0, 3, (n, 1))], 1)
    triangles = rng.integers(0, n, (40, 3))  # shared vertices, repeated depths: many exact ties
    perm = np.array(data.draw(st.permutations(range(len(triangles)))))
    old = rasterize(vertices, triangles, (12, 12))
    new = rasterize(vertices, triangles[perm], (12, 12))
    np.testing.assert_array_equal(new.mask, old.mask)
    np.testing.assert_array_equal(new.depth, old.depth)
    m = old.mask
    mapped = perm[new.tri[m]]
    differ = mapped != old.tri[m]
    # A different winner can only come from an exact tie, which goes to the lowest index.
    assert np.all(old.tri[m][differ] < mapped[differ])
    inverse = np.argsort(perm)
    assert np.all(new.tri[m][differ] < inverse[old.tri[m][differ]])
    np.testing.assert_array_equal(new.bary[m][~differ], old.bary[m][~differ])


# ------------------------------------------------------------------------------------ interpolate


def test_interpolate_reproduces_affine_attributes():
    rng = np.random.default_rng(7)
    vertices, triangles = grid(9, 1.5, 27.5, height=lambda x, y: 0.2 * x + np.sin(y))
    vertices += rng.uniform(-0.3, 0.3, vertices.shape)
    r = rasterize(vertices, triangles, (30, 32))
    coef = rng.normal(size=(4, 2))
    attr = vertices @ coef[:3] + coef[3]
    out = interpolate(r, attr, triangles, fill=np.nan)
    assert out.shape == (30, 32, 2) and out.dtype == np.float64
    rows, cols = np.nonzero(r.mask)
    pos = np.stack([cols, rows, r.depth[rows, cols]], 1)
    np.testing.assert_allclose(out[rows, cols], pos @ coef[:3] + coef[3], atol=1e-4)
    assert np.isnan(out[~r.mask]).all() and (~r.mask).any()
    single = interpolate(r, attr[:, 0].astype(np.float32), triangles)
    assert single.shape == (30, 32) and single.dtype == np.float32
    np.testing.assert_allclose(single[r.mask], out[r.mask, 0], atol=1e-4)
    assert np.all(single[~r.mask] == 0)


# -------------------------------------------------------------------------------------- occlusion


def bumpy_scene():
    vertices, triangles = grid(
        12, height=lambda x, y: 0.3 * np.sin(3 * x) * np.cos(2 * y) + 0.2 * x * y
    )
    floater = np.array([[-0.6, -0.5, 0.8], [0.7, -0.3, 0.6], [0.0, 0.8, 1.0]])
    n = len(vertices)
    return np.concatenate([vertices, floater]), np.concatenate([triangles, [[n, n + 1, n + 2]]])


@pytest.mark.parametrize("seed", [0, 1])
def test_occluded_matches_moller_trumbore(seed):
    vertices, triangles = bumpy_scene()
    rng = np.random.default_rng(seed)
    eps = 1e-3 * np.linalg.norm(vertices.max(0) - vertices.min(0))  # the documented default
    free = rng.uniform([-1.2, -1.2, -0.6], [1.2, 1.2, 1.2], size=(150, 3))
    on_mesh = vertices[rng.choice(len(vertices), 60, replace=False)]
    points = np.concatenate([free, on_mesh])
    n_hits = 0
    for d in unit_vectors(rng, 10):
        expected = brute_occluded(points, vertices, triangles, d, eps)
        np.testing.assert_array_equal(occluded(points, vertices, triangles, 3 * d), expected)
        n_hits += expected.sum()
    assert 0.1 * 10 * len(points) < n_hits < 0.9 * 10 * len(points)


def test_occluded_chunked_and_eps(monkeypatch):
    vertices, triangles = bumpy_scene()
    rng = np.random.default_rng(3)
    points = rng.uniform([-1, -1, -0.6], [1, 1, 0.2], size=(200, 3))
    d = np.array([0.3, -0.2, 1.0])
    ref = occluded(points, vertices, triangles, d)
    monkeypatch.setattr(_raster_core, "CHUNK", 5)
    np.testing.assert_array_equal(occluded(points, vertices, triangles, d), ref)
    # The floating triangle is ~0.8 above the surface: a huge eps ignores every hit.
    assert not occluded(points, vertices, triangles, d, eps=10.0).any()


# ------------------------------------------------------------------------------------ cast shadow


def test_cast_shadow_of_floating_square_matches_footprint():
    plane, plane_tri = grid(11, -5.0, 5.0)
    square = np.array([[-1, -1, 2.0], [1, -1, 2], [1, 1, 2], [-1, 1, 2]])
    n = len(plane)
    vertices = np.concatenate([plane, square])
    triangles = np.concatenate([plane_tri, [[n, n + 1, n + 2], [n, n + 2, n + 3]]])
    rng = np.random.default_rng(0)
    xy = rng.uniform(-4.5, 4.5, size=(3000, 2))
    points = np.concatenate([np.c_[xy, np.zeros(len(xy))], [[0.2, 0.3, 2.0], [-0.9, 0.9, 2.0]]])
    normals = np.tile([0.0, 0.0, 1.0], (len(points), 1))
    lights = np.array([[1.0, 0.0, 1.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0]])
    shadow = cast_shadow(points, normals, vertices, triangles, lights)
    assert shadow.shape == (len(points), 3)
    # Light at 45° toward +x: the square (height 2) shadows x ∈ [-3, -1], y ∈ [-1, 1].
    for i, (xlo, xhi) in enumerate([(-3, -1), (-1, 1)]):
        x, y = xy[:, 0], xy[:, 1]
        inner = (x > xlo + 0.02) & (x < xhi - 0.02) & (np.abs(y) < 0.98)
        outer = (x < xlo - 0.02) | (x > xhi + 0.02) | (np.abs(y) > 1.02)
        assert inner.sum() > 50
        assert shadow[: len(xy), i][inner].all()
        assert not shadow[: len(xy), i][outer].any()
    assert not shadow[len(xy) :].any()  # the square's top does not shadow itself
    assert not shadow[:, 2].any()  # light from below: facing away, not a cast shadow
    one = cast_shadow(points, normals, vertices, triangles, lights[0])
    np.testing.assert_array_equal(one[:, 0], shadow[:, 0])


# ----------------------------------------------------------------------------------- visibility


def test_visible_vertices_front_square_hides_back_plane():
    u, v = np.meshgrid(np.arange(30.0), np.arange(20.0))
    back = np.stack([u.ravel(), v.ravel(), np.zeros(u.size)], 1)
    i = np.arange(29)
    a = (np.arange(19)[:, None] * 30 + i[None, :]).ravel()
    back_tri = np.concatenate([np.stack([a, a + 1, a + 31], 1), np.stack([a, a + 31, a + 30], 1)])
    front = np.array([[9.5, 4.5, 5.0], [20.5, 4.5, 5], [20.5, 12.5, 5], [9.5, 12.5, 5]])
    outside = np.array([[-3.0, 5, 9], [-1, 8, 9], [-2, 3, 9]])
    vertices = np.concatenate([back, front, outside])
    n = len(back)
    triangles = np.concatenate(
        [back_tri, [[n, n + 1, n + 2], [n, n + 2, n + 3], [n + 4, n + 5, n + 6]]]
    )
    vis = visible_vertices(vertices, triangles, (20, 30))
    hidden = (back[:, 0] > 9.5) & (back[:, 0] < 20.5) & (back[:, 1] > 4.5) & (back[:, 1] < 12.5)
    assert hidden.sum() == 11 * 8
    np.testing.assert_array_equal(vis[:n], ~hidden)
    assert vis[n : n + 4].all() and not vis[n + 4 :].any()
    normals = np.tile([0.0, -1.0, 1.0], (len(vertices), 1))
    normals[::7, 2] = -1.0
    faced = visible_vertices(vertices, triangles, (20, 30), normals=normals)
    np.testing.assert_array_equal(faced, vis & (normals[:, 2] > 0))


# ------------------------------------------------------------------------------------ bad input


def test_bad_input_raises_value_error_naming_the_argument():
    verts = np.array([[0, 0, 0], [4, 0, 0], [0, 4, 0.0]])
    tris = np.array([[0, 1, 2]])
    r = rasterize(verts, tris, (5, 5))
    cases = [
        (lambda: rasterize(verts[:, :2], tris, (5, 5)), "vertices"),
        (lambda: rasterize(verts, [[0, 1, 3]], (5, 5)), "triangles"),
        (lambda: rasterize(verts, [[0, 1]], (5, 5)), "triangles"),
        (lambda: rasterize(verts, tris.astype(float), (5, 5)), "triangles"),
        (lambda: rasterize(verts, tris, (0, 5)), "shape"),
        (lambda: rasterize(verts, tris, (5,)), "shape"),
        (lambda: interpolate(r.tri, verts, tris), "raster"),
        (lambda: interpolate(r, verts[:2], tris), "attributes"),
        (lambda: interpolate(r, np.zeros((3, 2, 2)), tris), "attributes"),
        (lambda: occluded(verts, verts, tris, [0, 0, 0]), "direction"),
        (lambda: occluded(verts, verts, tris, [0, 1]), "direction"),
        (lambda: occluded([[np.nan, 0, 0]], verts, tris, [0, 0, 1]), "points"),
        (lambda: occluded(verts, verts, tris, [0, 0, 1], eps=-1), "eps"),
        (lambda: visible_vertices(verts, tris, (5, 5), normals=verts[:2]), "normals"),
        (lambda: visible_vertices(verts, tris, (-1, 5)), "shape"),
        (lambda: cast_shadow(verts, verts[:2], verts, tris, [0, 0, 1]), "normals"),
        (lambda: cast_shadow(verts, verts, verts, tris, [[0, 0, 1], [0, 0, 0]]), "light_dirs"),
        (lambda: cast_shadow(verts, verts, verts, tris, [[0, 1]]), "light_dirs"),
    ]
    for call, name in cases:
        with pytest.raises(ValueError, match=name):
            call()


def test_empty_inputs():
    verts = np.array([[0, 0, 0], [4, 0, 0], [0, 4, 0.0]])
    empty = np.zeros((0, 3), dtype=int)
    r = rasterize(verts, empty, (4, 6))
    assert isinstance(r, Raster) and not r.mask.any() and r.shape == (4, 6)
    assert occluded(np.zeros((0, 3)), verts, [[0, 1, 2]], [0, 0, 1]).shape == (0,)
    assert not occluded(verts, verts, empty, [0, 0, 1]).any()
