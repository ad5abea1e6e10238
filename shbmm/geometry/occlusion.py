"""Exact ray occlusion on a triangle mesh: which points a mesh hides along a direction.

:func:`occluded` tests many points along one direction; :func:`visible_vertices` is the test
toward the viewer (with the image bounds and the z-buffer's conventions), :func:`cast_shadow`
the test toward each directional light. Conventions (ray origin offset ``eps``, boundary
tolerance, edge-on triangles) are those stated in :mod:`shbmm.geometry.raster`.

References
----------
.. [1] Möller, T. & Trumbore, B. (1997). Fast, minimum storage ray-triangle intersection.
       Journal of Graphics Tools 2(1), 21–28. doi:10.1080/10867651.1997.10487468
"""

import numpy as np

from shbmm.geometry._raster_core import (
    CELL_FACTOR,
    barycentric,
    check_directions,
    check_eps,
    check_shape,
    check_triangles,
    check_xyz,
    chunks,
    expand,
    triangle_geometry,
)

__all__ = ["cast_shadow", "occluded", "visible_vertices"]


def _frame(d):
    """Orthonormal rows (e1, e2, d) for a unit vector d."""
    helper = np.zeros(3)
    helper[np.argmin(np.abs(d))] = 1.0
    e1 = np.cross(d, helper)
    e1 /= np.linalg.norm(e1)
    return np.stack([e1, np.cross(d, e1), d])


def occluded(points, vertices, triangles, direction, *, eps=None):
    """Exact test whether rays from points along a direction meet a triangle mesh.

    Parameters
    ----------
    points : (p, 3) array_like of float
        Ray origins, finite.
    vertices : (n, 3) array_like of float
        Mesh vertices in the same frame; triangles with a non-finite vertex are skipped.
    triangles : (t, 3) array_like of int
        Vertex indices.
    direction : (3,) array_like of float
        Ray direction (normalised here), e.g. from the surface toward a directional light.
    eps : float, optional
        Minimum distance along the ray (mesh length units) for a hit to count. Default 1e-3 ×
        the diagonal of the vertices' bounding box.

    Returns
    -------
    (p,) ndarray of bool
        True where ``points + t·d̂`` for some ``t > eps`` meets a triangle (boundary included).

    Notes
    -----
    Points and vertices are projected on the plane ⟂ d̂ (2D) and along d̂ (height). The points are
    binned in a uniform grid (cells ½ × the median triangle bounding box, CSR-style offsets); each
    row of cells under a triangle's bounding box is one contiguous run of candidate points, which
    get the exact 2D point-in-triangle test and the triangle's interpolated height. A hit needs
    ``height(triangle) − height(point) > eps``, which is the ray parameter t of [2]_.

    Points on the mesh (vertices, surface points under pixels) do not occlude themselves: their
    own and adjacent triangles meet the ray at t ≈ 0. A point a distance δ off its own triangle
    (e.g. float32 rounding of a rasterised depth) meets it at t ≈ δ / ``|n·d̂|``, so at grazing
    incidence (``|n·d̂|`` ≲ δ / eps) it may report self-occlusion. Rays from points on triangles
    facing away from d̂ enter the mesh and are occluded by its far side, as they physically are.
    """
    points = check_xyz(points, "points", finite=True)
    vertices = check_xyz(vertices, "vertices")
    triangles = check_triangles(triangles, len(vertices))
    d = check_directions(direction, "direction")
    if d.ndim != 1:
        raise ValueError(f"direction: expected shape (3,), got {d.shape}")
    return _occluded(points, vertices, triangles, d, check_eps(eps, vertices))


def _occluded(points, vertices, triangles, d, eps):
    """:func:`occluded` on validated float64 arrays and a unit direction."""
    out = np.zeros(len(points), dtype=bool)
    if not len(points) or not len(triangles):
        return out
    frame = _frame(d)
    rows = np.ascontiguousarray(points.T)  # (3, p): its row reductions faster than axis 0's
    centre = (rows.min(axis=1) + rows.max(axis=1)) / 2
    qx, qy, qh = frame @ (points - centre).T
    lo = np.array([qx.min(), qy.min()])
    extent = np.maximum(np.array([qx.max(), qy.max()]) - lo, 1e-12)

    def near_points(x0, x1, y0, y1, hs):  # can the triangle occlude any point at all?
        box = (x1 >= lo[0]) & (x0 <= lo[0] + extent[0]) & (y1 >= lo[1]) & (y0 <= lo[1] + extent[1])
        return box & (np.maximum.reduce(hs) > qh.min() + eps)

    with np.errstate(invalid="ignore", over="ignore"):
        g = triangle_geometry(frame @ (vertices - centre).T, triangles, near_points)
    if not g.ids.size:
        return out
    # Uniform grid of about half a triangle per cell and at most ~16 cells per point.
    cell = CELL_FACTOR * np.array([np.median(g.hi[0] - g.lo[0]), np.median(g.hi[1] - g.lo[1])])
    cell = np.maximum(cell, extent / 4096)
    cell *= max(1.0, float(np.sqrt(np.prod(extent / cell) / (16 * len(points)))))
    nx, ny = (extent / cell).astype(np.int64) + 1

    def cells(v, axis):
        n = (nx, ny)[axis]
        return np.clip(np.floor((v - lo[axis]) / cell[axis]), 0, n - 1).astype(np.int64)

    key = cells(qy, 1) * nx + cells(qx, 0)
    order = np.argsort(key, kind="stable")
    start = np.zeros(nx * ny + 1, dtype=np.int64)
    np.cumsum(np.bincount(key, minlength=nx * ny), out=start[1:])
    qx, qy, qh = qx[order], qy[order], qh[order]
    cx0, cx1, cy0 = cells(g.lo[0], 0), cells(g.hi[0], 0), cells(g.lo[1], 1)
    nrow = cells(g.hi[1], 1) - cy0 + 1
    hit = np.zeros(len(points), dtype=bool)
    for a, b in chunks(nrow):
        k, rank = expand(nrow[a:b])
        k += a
        row = (cy0[k] + rank) * nx
        first = start[row + cx0[k]]
        cnt = start[row + cx1[k] + 1] - first  # sorted points of this row of cells
        for c0, c1 in chunks(cnt):
            n = cnt[c0:c1]
            t = np.repeat(k[c0:c1], n)
            j = np.arange(t.size) + np.repeat(first[c0:c1] - (np.cumsum(n) - n), n)
            b0, b1, b2, inside = barycentric(g, t, qx[j], qy[j])
            above = b0 * g.h[0][t] + b1 * g.h[1][t] + b2 * g.h[2][t] - qh[j] > eps
            hit[j[inside & above]] = True
    out[order] = hit
    return out


def visible_vertices(vertices, triangles, shape, *, normals=None, eps=None):
    """Vertices that the orthographic viewer sees.

    Parameters
    ----------
    vertices : (n, 3) array_like of float
        Image coordinates (u, v, z), as for :func:`rasterize`.
    triangles : (t, 3) array_like of int
        Vertex indices.
    shape : tuple of int
        Image shape (H, W).
    normals : (n, 3) array_like of float, optional
        Vertex normals in the screen frame with z toward the viewer. Only ``normals[:, 2] > 0``
        (facing the viewer) is used, so the sign convention of the v component does not matter.
    eps : float, optional
        As for :func:`occluded`.

    Returns
    -------
    (n,) ndarray of bool
        True for finite vertices inside the image (−½ ≤ u < W−½, −½ ≤ v < H−½) whose ray toward
        +z meets no triangle and, when ``normals`` is given, that face the viewer.
    """
    vertices = check_xyz(vertices, "vertices")
    triangles = check_triangles(triangles, len(vertices))
    h, w = check_shape(shape)
    eps = check_eps(eps, vertices)
    u, v, z = vertices.T
    with np.errstate(invalid="ignore"):
        vis = (u >= -0.5) & (u < w - 0.5) & (v >= -0.5) & (v < h - 0.5) & np.isfinite(z)
    if normals is not None:
        vis &= check_xyz(normals, "normals", rows=len(vertices))[:, 2] > 0
    idx = np.flatnonzero(vis)
    vis[idx] = ~_occluded(vertices[idx], vertices, triangles, np.array([0.0, 0.0, 1.0]), eps)
    return vis


def cast_shadow(points, normals, vertices, triangles, light_dirs, *, eps=None):
    """Cast-shadow masks of surface points under directional lights.

    Parameters
    ----------
    points : (p, 3) array_like of float
        Surface points, finite.
    normals : (p, 3) array_like of float
        Their normals (need not be unit).
    vertices : (n, 3) array_like of float
        Mesh vertices, in any frame shared with ``points`` and ``light_dirs``.
    triangles : (t, 3) array_like of int
        Vertex indices.
    light_dirs : (k, 3) or (3,) array_like of float
        Directions from the surface toward each light (normalised here).
    eps : float, optional
        As for :func:`occluded`.

    Returns
    -------
    (p, k) ndarray of bool
        True where the point faces the light (``n·l > 0``) but its ray toward the light meets the
        mesh. Points facing away (attached shadow) are False.
    """
    points = check_xyz(points, "points", finite=True)
    normals = check_xyz(normals, "normals", rows=len(points))
    vertices = check_xyz(vertices, "vertices")
    triangles = check_triangles(triangles, len(vertices))
    lights = check_directions(light_dirs, "light_dirs").reshape(-1, 3)
    eps = check_eps(eps, vertices)
    out = np.zeros((len(points), len(lights)), dtype=bool)
    for i, light in enumerate(lights):
        facing = np.flatnonzero(normals @ light > 0)
        out[facing, i] = _occluded(points[facing], vertices, triangles, light, eps)
    return out
