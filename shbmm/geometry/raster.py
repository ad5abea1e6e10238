"""Vectorised geometry core: z-buffer rasterisation, interpolation and exact ray occlusion.

:func:`rasterize` gives per pixel the visible triangle, barycentric weights and depth
(:class:`Raster`); :func:`interpolate` maps per-vertex attributes through it; :func:`occluded`
is an exact ray–mesh test for many points along one direction, used by :func:`visible_vertices`
(toward the viewer) and :func:`cast_shadow` (toward each directional light).

Conventions
-----------
- **Image coordinates** (u, v): u right, v down, origin at the centre of the top-left pixel, so
  pixel (row r, column c) has its centre at (u=c, v=r) and covers [c−½, c+½) × [r−½, r+½).
- **Depth** z: larger z is nearer the viewer (the camera looks along −z). Projection is
  orthographic, so depth is interpolated linearly in screen space.
- **Coverage.** A pixel is covered by a triangle when its centre is inside or on the boundary: all
  three barycentric weights are ≥ −1e-9 (``_BARY_TOL``). Both windings are accepted (no culling).
  Triangles with a non-finite vertex are skipped, and so are degenerate ones: twice the area
  ≤ 1e-10 (``_DEGENERATE_TOL``) × the square of the longer side of the bounding box (so zero area).
- **Z-buffer.** The largest z wins; exact ties go to the lowest triangle index.
- **Occlusion.** A point p is occluded toward a direction d when the ray ``p + t·d̂`` (d̂ = d/|d|)
  with ``t > eps`` meets a triangle, boundary included with the same tolerance. ``eps`` is in the
  mesh's length units; by default 1e-3 (``_EPS_REL``) × the diagonal of the bounding box of the
  finite vertices. Triangles seen edge-on from d̂ (degenerate in projection) are skipped.

No step loops per pixel, vertex or triangle: candidate (triangle, pixel) and (triangle, point)
pairs are enumerated with ``np.repeat``/``cumsum`` in chunks of about ``_CHUNK`` pairs.

References
----------
.. [1] Pineda, J. (1988). A parallel algorithm for polygon rasterization. SIGGRAPH '88, 17–20.
       doi:10.1145/54852.378457
.. [2] Möller, T. & Trumbore, B. (1997). Fast, minimum storage ray-triangle intersection.
       Journal of Graphics Tools 2(1), 21–28. doi:10.1080/10867651.1997.10487468
"""

import operator
from dataclasses import dataclass
from itertools import pairwise
from types import SimpleNamespace

import numpy as np

__all__ = ["Raster", "cast_shadow", "interpolate", "occluded", "rasterize", "visible_vertices"]

_BARY_TOL = 1e-9
_DEGENERATE_TOL = 1e-10
_EPS_REL = 1e-3
_CHUNK = 1 << 19
_CELL_FACTOR = 0.5


@dataclass(frozen=True, eq=False)
class Raster:
    """Result of :func:`rasterize`.

    Attributes
    ----------
    tri : (H, W) ndarray of int32
        Index of the visible triangle, −1 where no triangle covers the pixel centre.
    bary : (H, W, 3) ndarray of float32
        Barycentric weights of the visible triangle's vertices 0, 1, 2 (sum 1, each ≥ −1e-9),
        0 where empty.
    depth : (H, W) ndarray of float32
        Interpolated depth z (larger is nearer), −inf where empty.
    """

    tri: np.ndarray
    bary: np.ndarray
    depth: np.ndarray

    @property
    def mask(self):
        """(H, W) ndarray of bool: pixels covered by a triangle."""
        return self.tri >= 0

    @property
    def shape(self):
        """tuple of int: image shape (H, W)."""
        return self.tri.shape


def _check_xyz(a, name, *, finite=False, rows=None):
    a = np.asarray(a, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3 or (rows is not None and len(a) != rows):
        raise ValueError(f"{name} must have shape ({rows or 'n'}, 3), got {a.shape}")
    if finite and not np.isfinite(a).all():
        raise ValueError(f"{name} must be finite")
    return a


def _check_triangles(triangles, n, name="triangles"):
    t = np.asarray(triangles)
    if t.ndim != 2 or t.shape[1] != 3:
        raise ValueError(f"{name} must have shape (t, 3), got {t.shape}")
    if t.size and not np.issubdtype(t.dtype, np.integer):
        raise ValueError(f"{name} must hold integer vertex indices, got dtype {t.dtype}")
    t = t.astype(np.int64, copy=False)
    if t.size and (t.min() < 0 or t.max() >= n):
        raise ValueError(f"{name} must index vertices in [0, {n}), got [{t.min()}, {t.max()}]")
    return t


def _check_shape(shape):
    try:
        h, w = (operator.index(s) for s in shape)
    except (TypeError, ValueError):
        h = w = 0
    if h <= 0 or w <= 0:
        raise ValueError(f"shape must be a pair (H, W) of positive ints, got {shape!r}")
    return h, w


def _check_directions(d, name):
    d = np.asarray(d, dtype=np.float64)
    if d.ndim not in (1, 2) or d.shape[-1] != 3:
        raise ValueError(f"{name} must have shape (3,) or (k, 3), got {d.shape}")
    norm = np.linalg.norm(d, axis=-1, keepdims=True)
    if not (np.isfinite(norm).all() and (norm > 0).all()):
        raise ValueError(f"{name} must be finite non-zero vectors, got {d}")
    return d / norm


def _check_eps(eps, vertices):
    if eps is None:
        fin = vertices[np.isfinite(vertices[:, 0] + vertices[:, 1] + vertices[:, 2])]
        return _EPS_REL * float(np.linalg.norm(np.ptp(fin, axis=0))) if len(fin) else 0.0
    eps = float(eps)
    if not np.isfinite(eps) or eps < 0:
        raise ValueError(f"eps must be a finite number >= 0, got {eps}")
    return eps


def _chunks(counts):
    """Consecutive slices of items holding about ``_CHUNK`` of ``counts`` each (or one item)."""
    cuts = np.flatnonzero(np.diff((np.cumsum(counts) - counts) // _CHUNK)) + 1
    return list(pairwise([0, *cuts, counts.size])) if counts.size else []


def _expand(counts):
    """For items with ``counts[i]`` members: the item of each member and its rank in the item."""
    item = np.repeat(np.arange(counts.size), counts)
    return item, np.arange(item.size) - np.repeat(np.cumsum(counts) - counts, counts)


def _geometry(x, y, h, triangles, keep):
    """Per-triangle barycentric maps in the (x, y) plane of vertex columns (x, y, h).

    ``b1 = m0·(x−x0) + m1·(y−y0)``, ``b2 = m2·(x−x0) + m3·(y−y0)``, ``b0 = 1 − b1 − b2``; ``lo``
    and ``hi`` are bounding boxes widened by the coverage tolerance. Only finite, non-degenerate
    triangles passing ``keep(xlo, xhi, ylo, yhi, hs)`` are kept; ``ids`` are their indices.
    """
    xs, ys, hs = (tuple(c[k] for k in triangles.T) for c in (x, y, h))
    with np.errstate(invalid="ignore", over="ignore"):
        xlo, xhi = np.minimum.reduce(xs), np.maximum.reduce(xs)
        ylo, yhi = np.minimum.reduce(ys), np.maximum.reduce(ys)
        side = np.maximum(xhi - xlo, yhi - ylo)
        ax, ay, bx, by = xs[1] - xs[0], ys[1] - ys[0], xs[2] - xs[0], ys[2] - ys[0]
        area2 = ax * by - ay * bx
        ok = np.isfinite(xlo + xhi + ylo + yhi + hs[0] + hs[1] + hs[2])
        ok &= np.abs(area2) > _DEGENERATE_TOL * side**2
        margin = 2 * _BARY_TOL * side + 1e-12
        xlo, xhi, ylo, yhi = xlo - margin, xhi + margin, ylo - margin, yhi + margin
        ids = np.flatnonzero(ok & keep(xlo, xhi, ylo, yhi, hs))
    a2 = area2[ids]
    return SimpleNamespace(
        ids=ids,
        x0=xs[0][ids],
        y0=ys[0][ids],
        m=(by[ids] / a2, -bx[ids] / a2, -ay[ids] / a2, ax[ids] / a2),
        h=tuple(c[ids] for c in hs),
        lo=(xlo[ids], ylo[ids]),
        hi=(xhi[ids], yhi[ids]),
    )


def _bary(g, t, px, py):
    """Barycentric weights (b0, b1, b2) and ``inside`` of points (px, py) in triangles ``t``."""
    du, dv = px - g.x0[t], py - g.y0[t]
    b1 = g.m[0][t] * du + g.m[1][t] * dv
    b2 = g.m[2][t] * du + g.m[3][t] * dv
    b0 = 1.0 - b1 - b2
    return b0, b1, b2, (b0 >= -_BARY_TOL) & (b1 >= -_BARY_TOL) & (b2 >= -_BARY_TOL)


def rasterize(vertices, triangles, shape):
    """Z-buffer rasterise a triangle mesh given in image coordinates.

    Parameters
    ----------
    vertices : (n, 3) array_like of float
        Columns (u, v, z): image coordinates in pixels and depth (larger z is nearer).
    triangles : (t, 3) array_like of int
        Vertex indices of each triangle, either winding.
    shape : tuple of int
        Image shape (H, W).

    Returns
    -------
    Raster
        Per pixel winning triangle, barycentric weights and depth.

    Notes
    -----
    The pixels of each triangle's clipped bounding box (in row bands of at most ``_CHUNK``) are
    tested with edge functions [1]_ in float64; the z-buffer is resolved with ``np.maximum.at``
    and ``np.minimum.at``, chunk by chunk. Coverage and tie rules: see the module docstring.
    """
    vertices = _check_xyz(vertices, "vertices")
    triangles = _check_triangles(triangles, len(vertices))
    h, w = _check_shape(shape)
    zbuf, tbuf, bbuf = np.full(h * w, -np.inf), np.full(h * w, -1), np.zeros((3, h * w))

    def on_image(x0, x1, y0, y1, _):
        return (x1 >= 0) & (x0 <= w - 1) & (y1 >= 0) & (y0 <= h - 1)

    g = _geometry(*vertices.T, triangles, on_image)
    c0 = np.clip(np.ceil(g.lo[0]), 0, w - 1).astype(np.int64)
    r0 = np.clip(np.ceil(g.lo[1]), 0, h - 1).astype(np.int64)
    ncol = np.clip(np.floor(g.hi[0]), 0, w - 1).astype(np.int64) - c0 + 1
    nrow = np.clip(np.floor(g.hi[1]), 0, h - 1).astype(np.int64) - r0 + 1
    nrow[ncol <= 0] = 0
    # Tasks: bands of rows of a triangle, at most _CHUNK pixels (but at least one row) each.
    band = np.maximum(1, _CHUNK // np.maximum(ncol, 1))
    t_task, rank = _expand(np.where(nrow > 0, -(-nrow // band), 0))
    r0_task = r0[t_task] + rank * band[t_task]
    nr_task = np.minimum(band[t_task], r0[t_task] + nrow[t_task] - r0_task)
    nc_task = ncol[t_task]
    for a, b in _chunks(nr_task * nc_task):
        task, i = _expand(nr_task[a:b] * nc_task[a:b])
        task += a
        t, nc = t_task[task], nc_task[task]
        r = i // nc
        c = c0[t] + (i - r * nc)
        r += r0_task[task]
        b0, b1, b2, inside = _bary(g, t, c, r)
        keep = np.flatnonzero(inside)
        t, b0, b1, b2, pix = t[keep], b0[keep], b1[keep], b2[keep], r[keep] * w + c[keep]
        z = b0 * g.h[0][t] + b1 * g.h[1][t] + b2 * g.h[2][t]
        # Winner inside this chunk: the largest z, then the lowest triangle index.
        zmax = np.full(h * w, -np.inf)
        np.maximum.at(zmax, pix, z)
        top = np.flatnonzero(z == zmax[pix])
        tmin = np.full(h * w, np.iinfo(np.int64).max)
        np.minimum.at(tmin, pix[top], t[top])
        win = top[t[top] == tmin[pix[top]]]
        # Chunks come in increasing triangle order, so on exact ties earlier chunks stay.
        win = win[z[win] > zbuf[pix[win]]]
        p = pix[win]
        zbuf[p], tbuf[p] = z[win], g.ids[t[win]]
        bbuf[0, p], bbuf[1, p], bbuf[2, p] = b0[win], b1[win], b2[win]
    return Raster(
        tri=tbuf.astype(np.int32).reshape(h, w),
        bary=bbuf.T.astype(np.float32).reshape(h, w, 3),
        depth=zbuf.astype(np.float32).reshape(h, w),
    )


def interpolate(raster, attributes, triangles, *, fill=0.0):
    """Interpolate per-vertex attributes over a raster with its barycentric weights.

    Parameters
    ----------
    raster : Raster
        Output of :func:`rasterize` for ``triangles``.
    attributes : (n,) or (n, c) array_like of numbers
        Per-vertex values.
    triangles : (t, 3) array_like of int
        The triangles that were rasterised.
    fill : float, optional
        Value of the pixels that no triangle covers.

    Returns
    -------
    (H, W) or (H, W, c) ndarray
        Interpolated values, in the attributes' float dtype (at least float32).
    """
    if not isinstance(raster, Raster):
        raise ValueError(f"raster must be a Raster, got {type(raster).__name__}")
    attributes = np.asarray(attributes)
    if attributes.ndim not in (1, 2) or not np.issubdtype(attributes.dtype, np.number):
        raise ValueError(
            f"attributes must be numbers shaped (n,) or (n, c), got {attributes.shape}"
        )
    triangles = _check_triangles(triangles, np.iinfo(np.int64).max)
    if triangles.size and triangles.max() >= len(attributes):
        raise ValueError(f"attributes has {len(attributes)} rows, triangles use {triangles.max()}")
    mask = raster.mask
    tri = raster.tri[mask]
    if tri.size and tri.max() >= len(triangles):
        raise ValueError(f"triangles has {len(triangles)} rows but raster refers to {tri.max()}")
    dtype = np.result_type(attributes.dtype, np.float32)
    out = np.full(raster.shape + attributes.shape[1:], fill, dtype=dtype)
    corners = triangles[tri].T
    bary = raster.bary[mask].T.astype(dtype).reshape(3, -1, *([1] * (attributes.ndim - 1)))
    out[mask] = sum(bary[k] * attributes[corners[k]] for k in range(3))
    return out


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
    (e.g. float32 rounding of a rasterised depth) meets it at t ≈ δ / |n·d̂|, so at grazing
    incidence (|n·d̂| ≲ δ / eps) it may report self-occlusion. Rays from points on triangles
    facing away from d̂ enter the mesh and are occluded by its far side, as they physically are.
    """
    points = _check_xyz(points, "points", finite=True)
    vertices = _check_xyz(vertices, "vertices")
    triangles = _check_triangles(triangles, len(vertices))
    d = _check_directions(direction, "direction")
    if d.ndim != 1:
        raise ValueError(f"direction must have shape (3,), got {d.shape}")
    return _occluded(points, vertices, triangles, d, _check_eps(eps, vertices))


def _occluded(points, vertices, triangles, d, eps):
    """:func:`occluded` on validated float64 arrays and a unit direction."""
    out = np.zeros(len(points), dtype=bool)
    if not len(points) or not len(triangles):
        return out
    frame = _frame(d)
    centre = (points.min(axis=0) + points.max(axis=0)) / 2
    qx, qy, qh = frame @ (points - centre).T
    lo = np.array([qx.min(), qy.min()])
    extent = np.maximum(np.array([qx.max(), qy.max()]) - lo, 1e-12)

    def near_points(x0, x1, y0, y1, hs):  # can the triangle occlude any point at all?
        box = (x1 >= lo[0]) & (x0 <= lo[0] + extent[0]) & (y1 >= lo[1]) & (y0 <= lo[1] + extent[1])
        return box & (np.maximum.reduce(hs) > qh.min() + eps)

    with np.errstate(invalid="ignore", over="ignore"):
        g = _geometry(*(frame @ (vertices - centre).T), triangles, near_points)
    if not g.ids.size:
        return out
    # Uniform grid of about half a triangle per cell and at most ~16 cells per point.
    cell = _CELL_FACTOR * np.array([np.median(g.hi[0] - g.lo[0]), np.median(g.hi[1] - g.lo[1])])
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
    for a, b in _chunks(nrow):
        k, rank = _expand(nrow[a:b])
        k += a
        row = (cy0[k] + rank) * nx
        first = start[row + cx0[k]]
        cnt = start[row + cx1[k] + 1] - first  # sorted points of this row of cells
        for c0, c1 in _chunks(cnt):
            n = cnt[c0:c1]
            t = np.repeat(k[c0:c1], n)
            j = np.arange(t.size) + np.repeat(first[c0:c1] - (np.cumsum(n) - n), n)
            b0, b1, b2, inside = _bary(g, t, qx[j], qy[j])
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
    vertices = _check_xyz(vertices, "vertices")
    triangles = _check_triangles(triangles, len(vertices))
    h, w = _check_shape(shape)
    eps = _check_eps(eps, vertices)
    u, v, z = vertices.T
    with np.errstate(invalid="ignore"):
        vis = (u >= -0.5) & (u < w - 0.5) & (v >= -0.5) & (v < h - 0.5) & np.isfinite(z)
    if normals is not None:
        vis &= _check_xyz(normals, "normals", rows=len(vertices))[:, 2] > 0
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
    points = _check_xyz(points, "points", finite=True)
    normals = _check_xyz(normals, "normals", rows=len(points))
    vertices = _check_xyz(vertices, "vertices")
    triangles = _check_triangles(triangles, len(vertices))
    lights = _check_directions(light_dirs, "light_dirs").reshape(-1, 3)
    eps = _check_eps(eps, vertices)
    out = np.zeros((len(points), len(lights)), dtype=bool)
    for i, light in enumerate(lights):
        facing = np.flatnonzero(normals @ light > 0)
        out[facing, i] = _occluded(points[facing], vertices, triangles, light, eps)
    return out
