"""Vectorised geometry core: z-buffer rasterisation, attribute interpolation and exact ray occlusion.

Conventions
-----------
- **Image coordinates** (u, v): u to the right, v down, origin at the centre of the top-left pixel, so
  pixel (row r, column c) has its centre at (u=c, v=r) and covers [c-½, c+½) × [r-½, r+½).
- **Depth** z: larger z is nearer the viewer (the camera looks along −z). Projection is orthographic,
  so depth is interpolated linearly in screen space.
- **Coverage.** A pixel is covered by a triangle when its centre lies inside or on the boundary: all
  three barycentric weights are ≥ −``_BARY_TOL`` (1e-9). Both windings are accepted (no culling).
  Triangles with a non-finite vertex, or degenerate ones (twice the area ≤ ``_DEGENERATE_TOL`` (1e-10)
  times the square of the longest side of their bounding box, which includes zero area), are skipped.
- **Z-buffer.** The largest z wins; exact ties go to the lowest triangle index.
- **Occlusion.** A point is occluded toward a unit direction d when the ray ``p + t·d`` with ``t > eps``
  meets a triangle (boundary included, same tolerance). ``eps`` is in the mesh's length units; its
  default is ``1e-3`` times the diagonal of the bounding box of the finite vertices. Triangles seen
  edge-on from d (zero projected area) are skipped.

Functions
---------
- :func:`rasterize` — per pixel triangle id, barycentric weights and depth (:class:`Raster`).
- :func:`interpolate` — per-vertex attributes to an image.
- :func:`occluded` — exact ray–mesh occlusion test for many points along one direction.
- :func:`visible_vertices` — vertices inside the image, unoccluded toward the viewer (and facing it).
- :func:`cast_shadow` — cast-shadow masks of many points under many directional lights.

No step loops per pixel, vertex or triangle; work is split into a few chunks of at most about
``_CHUNK`` candidate (triangle, pixel) or (triangle, point) pairs to bound memory.

References
----------
.. [1] Pineda, J. (1988). A parallel algorithm for polygon rasterization. SIGGRAPH '88, 17–20.
       doi:10.1145/54852.378457
.. [2] Möller, T. & Trumbore, B. (1997). Fast, minimum storage ray-triangle intersection. Journal of
       Graphics Tools 2(1), 21–28. doi:10.1080/10867651.1997.10487468
"""

from dataclasses import dataclass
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
        Barycentric weights of the visible triangle's vertices 0, 1, 2 (sum 1, each ≥ −1e-9); 0 where
        empty.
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


# ----------------------------------------------------------------------------------------- checks


def _check_xyz(a, name, *, finite):
    a = np.asarray(a, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"{name} must have shape (n, 3), got {a.shape}")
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
        raise ValueError(f"{name} must index vertices in [0, {n}), got range [{t.min()}, {t.max()}]")
    return t


def _check_shape(shape):
    try:
        h, w = (int(s) for s in shape)
    except (TypeError, ValueError):
        raise ValueError(f"shape must be a pair (H, W) of positive ints, got {shape!r}") from None
    if h <= 0 or w <= 0:
        raise ValueError(f"shape must be a pair (H, W) of positive ints, got {shape!r}")
    return h, w


def _check_direction(direction, name):
    d = np.asarray(direction, dtype=np.float64)
    if d.shape != (3,):
        raise ValueError(f"{name} must have shape (3,), got {d.shape}")
    norm = np.linalg.norm(d)
    if not np.isfinite(norm) or norm == 0:
        raise ValueError(f"{name} must be a finite non-zero vector, got {d}")
    return d / norm


def _check_eps(eps, vertices):
    if eps is None:
        fin = vertices[np.isfinite(vertices[:, 0] + vertices[:, 1] + vertices[:, 2])]
        return _EPS_REL * float(np.linalg.norm(np.ptp(fin, axis=0))) if len(fin) else 0.0
    eps = float(eps)
    if not np.isfinite(eps) or eps < 0:
        raise ValueError(f"eps must be a finite number >= 0, got {eps}")
    return eps


# ---------------------------------------------------------------------------------------- helpers


def _chunks(counts):
    """Split items into consecutive slices holding about ``_CHUNK`` of ``counts`` each."""
    if counts.size == 0:
        return []
    budget = _CHUNK
    excl = np.cumsum(counts) - counts
    cuts = np.flatnonzero(np.diff(excl // budget)) + 1
    bounds = np.concatenate([[0], cuts, [counts.size]])
    return list(zip(bounds[:-1], bounds[1:], strict=True))


def _expand(counts):
    """For items with ``counts[i]`` members: item of each member and its rank within the item."""
    item = np.repeat(np.arange(counts.size), counts)
    rank = np.arange(item.size) - np.repeat(np.cumsum(counts) - counts, counts)
    return item, rank


def _geometry(x, y, h, triangles, keep=None):
    """Per-triangle 2D barycentric maps of vertex columns (x, y, h), as (t,) arrays.

    ``b1 = m0·(x−x0) + m1·(y−y0)``, ``b2 = m2·(x−x0) + m3·(y−y0)``, ``b0 = 1 − b1 − b2``; ``ok``
    marks finite, non-degenerate triangles; ``lo``/``hi`` are bounding boxes widened by the
    coverage tolerance.  Only triangles with ``keep`` (and ``ok``) are returned, indexed by ``ids``.
    """
    i0, i1, i2 = triangles.T
    xs, ys, hs = (x[i0], x[i1], x[i2]), (y[i0], y[i1], y[i2]), (h[i0], h[i1], h[i2])
    with np.errstate(invalid="ignore", over="ignore"):
        xmin = np.minimum(np.minimum(xs[0], xs[1]), xs[2])
        xmax = np.maximum(np.maximum(xs[0], xs[1]), xs[2])
        ymin = np.minimum(np.minimum(ys[0], ys[1]), ys[2])
        ymax = np.maximum(np.maximum(ys[0], ys[1]), ys[2])
        side = np.maximum(xmax - xmin, ymax - ymin)
        ax, ay = xs[1] - xs[0], ys[1] - ys[0]
        bx, by = xs[2] - xs[0], ys[2] - ys[0]
        area2 = ax * by - ay * bx
        ok = np.isfinite(xmin + xmax + ymin + ymax + hs[0] + hs[1] + hs[2])
        ok &= np.abs(area2) > _DEGENERATE_TOL * side**2
        margin = 2 * _BARY_TOL * side + 1e-12
    if keep is not None:
        ok &= keep(xmin - margin, xmax + margin, ymin - margin, ymax + margin, hs)
    ids = np.flatnonzero(ok)
    a2 = area2[ids]
    g = SimpleNamespace(ids=ids, x0=xs[0][ids], y0=ys[0][ids], side=side[ids])
    g.m = (by[ids] / a2, -bx[ids] / a2, -ay[ids] / a2, ax[ids] / a2)
    g.h = tuple(c[ids] for c in hs)
    g.lo = ((xmin - margin)[ids], (ymin - margin)[ids])
    g.hi = ((xmax + margin)[ids], (ymax + margin)[ids])
    return g


def _bary(g, t, px, py):
    """Barycentric weights (b0, b1, b2) of points (px, py) in triangles ``t`` of geometry ``g``."""
    du, dv = px - g.x0[t], py - g.y0[t]
    m0, m1, m2, m3 = g.m
    b1 = m0[t] * du + m1[t] * dv
    b2 = m2[t] * du + m3[t] * dv
    return 1.0 - b1 - b2, b1, b2


def _lerp(g, t, b0, b1, b2):
    """Height (third vertex column) of triangles ``t`` at barycentric weights (b0, b1, b2)."""
    return b0 * g.h[0][t] + b1 * g.h[1][t] + b2 * g.h[2][t]


# -------------------------------------------------------------------------------------- rasterize


def rasterize(vertices, triangles, shape):
    """Z-buffer rasterise a triangle mesh given in image coordinates.

    Parameters
    ----------
    vertices : (n, 3) array_like of float
        Columns (u, v, z): image coordinates in pixels and depth (larger z is nearer).
        Triangles with a non-finite vertex are skipped.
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
    Each triangle's clipped integer bounding box (split into row bands of at most ``_CHUNK`` pixels)
    gives candidate (triangle, pixel) pairs, which are enumerated with ``np.repeat``, tested with
    edge functions [1]_ in float64 and resolved with ``np.maximum.at`` / ``np.minimum.at`` one
    chunk of triangles at a time.  See the module docstring for the coverage and tie rules.
    """
    vertices = _check_xyz(vertices, "vertices", finite=False)
    triangles = _check_triangles(triangles, len(vertices))
    h, w = _check_shape(shape)
    zbuf = np.full(h * w, -np.inf)
    tbuf = np.full(h * w, -1, dtype=np.int64)
    bbuf = np.zeros((3, h * w))

    def on_image(x0, x1, y0, y1, _):
        return (x1 >= 0) & (x0 <= w - 1) & (y1 >= 0) & (y0 <= h - 1)

    g = _geometry(*vertices.T, triangles, on_image)
    c0 = np.clip(np.ceil(g.lo[0]), 0, w - 1).astype(np.int64)
    r0 = np.clip(np.ceil(g.lo[1]), 0, h - 1).astype(np.int64)
    ncol = np.clip(np.floor(g.hi[0]), 0, w - 1).astype(np.int64) - c0 + 1
    nrow = np.clip(np.floor(g.hi[1]), 0, h - 1).astype(np.int64) - r0 + 1
    nrow[ncol <= 0] = 0
    # Row bands: a big triangle becomes several tasks of at most _CHUNK pixels (>= one row).
    band = np.maximum(1, _CHUNK // np.maximum(ncol, 1))
    ntask = np.where(nrow > 0, -(-nrow // band), 0)
    t_task, rank = _expand(ntask)
    r0_task = r0[t_task] + rank * band[t_task]
    nr_task = np.minimum(band[t_task], r0[t_task] + nrow[t_task] - r0_task)
    nc_task = ncol[t_task]
    for a, b in _chunks(nr_task * nc_task):
        task, i = _expand(nr_task[a:b] * nc_task[a:b])
        task += a
        t = t_task[task]
        nc = nc_task[task]
        r = i // nc
        c = c0[t] + (i - r * nc)
        r += r0_task[task]
        b0, b1, b2 = _bary(g, t, c, r)
        keep = np.flatnonzero((b0 >= -_BARY_TOL) & (b1 >= -_BARY_TOL) & (b2 >= -_BARY_TOL))
        t, b0, b1, b2 = t[keep], b0[keep], b1[keep], b2[keep]
        pix = r[keep] * w + c[keep]
        z = _lerp(g, t, b0, b1, b2)
        # Winner inside this chunk: max z, then lowest triangle id.
        zmax = np.full(h * w, -np.inf)
        np.maximum.at(zmax, pix, z)
        top = np.flatnonzero(z == zmax[pix])
        tmin = np.full(h * w, np.iinfo(np.int64).max)
        np.minimum.at(tmin, pix[top], t[top])
        win = top[t[top] == tmin[pix[top]]]
        # Chunks come in increasing triangle order, so earlier chunks keep exact ties.
        win = win[z[win] > zbuf[pix[win]]]
        p = pix[win]
        zbuf[p] = z[win]
        tbuf[p] = g.ids[t[win]]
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
    attributes : (n,) or (n, c) array_like
        Per-vertex values.
    triangles : (t, 3) array_like of int
        The triangles that were rasterised.
    fill : float, optional
        Value of pixels that no triangle covers.

    Returns
    -------
    (H, W) or (H, W, c) ndarray
        Interpolated values, of the attributes' float dtype (at least float32).
    """
    if not isinstance(raster, Raster):
        raise ValueError(f"raster must be a Raster, got {type(raster).__name__}")
    attributes = np.asarray(attributes)
    if attributes.ndim not in (1, 2):
        raise ValueError(f"attributes must have shape (n,) or (n, c), got {attributes.shape}")
    triangles = _check_triangles(triangles, np.iinfo(np.int64).max)
    if triangles.size and triangles.max() >= len(attributes):
        raise ValueError(
            f"attributes has {len(attributes)} rows but triangles refer to vertex {triangles.max()}"
        )
    mask = raster.mask
    tri = raster.tri[mask]
    if tri.size and tri.max() >= len(triangles):
        raise ValueError(f"triangles has {len(triangles)} rows but raster refers to {tri.max()}")
    dtype = np.result_type(attributes.dtype, np.float32)
    out = np.full(raster.shape + attributes.shape[1:], fill, dtype=dtype)
    vals = attributes[triangles[tri]].astype(dtype, copy=False)
    bary = raster.bary[mask].astype(dtype, copy=False)
    out[mask] = np.einsum("mk,mk...->m...", bary, vals)
    return out


# -------------------------------------------------------------------------------------- occlusion


def _frame(d):
    """Orthonormal rows (e1, e2, d) for a unit vector d."""
    helper = np.zeros(3)
    helper[np.argmin(np.abs(d))] = 1.0
    e1 = np.cross(d, helper)
    e1 /= np.linalg.norm(e1)
    return np.stack([e1, np.cross(d, e1), d])


def occluded(points, vertices, triangles, direction, *, eps=None):
    """Exact test whether rays from points along a direction hit a triangle mesh.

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
        Minimum distance along the ray (mesh length units) for a hit to count. Default ``1e-3``
        times the diagonal of the vertices' bounding box.

    Returns
    -------
    (p,) ndarray of bool
        True where ``points + t·d̂`` for some ``t > eps`` meets a triangle (boundary included).

    Notes
    -----
    Points and vertices are projected on the plane ⟂ d̂ (2D) and along d̂ (height). The points are
    binned in a uniform grid (cell ≈ 0.75 × median triangle extent, stored CSR-style); each
    triangle's bounding box of cells, row by row, gives contiguous runs of candidate points, which get
    the exact 2D point-in-triangle test and the triangle's interpolated height. A hit needs
    ``height(triangle) − height(point) > eps``; this is the ray parameter ``t`` of [2]_.

    Points on the mesh (vertices, or surface points under pixels) do not shadow themselves: their own
    and adjacent triangles meet the ray at ``t ≈ 0 ≤ eps``. A point that lies a distance δ off its
    own triangle (e.g. float32 rounding of a rasterised depth) would meet it at ``t ≈ δ / |n·d̂|``,
    so at grazing incidence (``|n·d̂| ≲ δ / eps``) such points can report self-occlusion; near the
    light's silhouette of a surface, rays from points on triangles facing away from d̂ genuinely
    enter the mesh and are reported occluded.
    """
    points = _check_xyz(points, "points", finite=True)
    vertices = _check_xyz(vertices, "vertices", finite=False)
    triangles = _check_triangles(triangles, len(vertices))
    d = _check_direction(direction, "direction")
    eps = _check_eps(eps, vertices)
    out = np.zeros(len(points), dtype=bool)
    if not len(points) or not len(triangles):
        return out
    frame = _frame(d)
    centre = (points.min(axis=0) + points.max(axis=0)) / 2
    qx, qy, qh = frame @ (points - centre).T
    lo_q = np.array([qx.min(), qy.min()])
    hi_q = np.array([qx.max(), qy.max()])
    hmin = qh.min()

    def near_points(x0, x1, y0, y1, hs):
        top = np.maximum(np.maximum(hs[0], hs[1]), hs[2])
        box = (x1 >= lo_q[0]) & (x0 <= hi_q[0]) & (y1 >= lo_q[1]) & (y0 <= hi_q[1])
        return box & (top > hmin + eps)

    with np.errstate(invalid="ignore", over="ignore"):
        g = _geometry(*(frame @ (vertices - centre).T), triangles, near_points)
    if not g.ids.size:
        return out
    # Points binned in a uniform grid, sorted by cell (CSR offsets ``start``): the candidates of a
    # triangle in one row of cells of its bounding box are one contiguous run.
    extent = np.maximum(hi_q - lo_q, 1e-12)
    cell = _CELL_FACTOR * np.array([np.median(g.hi[0] - g.lo[0]), np.median(g.hi[1] - g.lo[1])])
    cell = np.maximum(cell, extent / 4096)
    cell *= max(1.0, float(np.sqrt(np.prod(extent / cell) / (16 * len(points)))))
    nx, ny = (extent / cell).astype(np.int64) + 1

    def cells(v, lo, n, size):
        return np.clip(np.floor((v - lo) * (1 / size)), 0, n - 1).astype(np.int64)

    key = cells(qy, lo_q[1], ny, cell[1]) * nx + cells(qx, lo_q[0], nx, cell[0])
    order = np.argsort(key, kind="stable")
    start = np.zeros(nx * ny + 1, dtype=np.int64)
    np.cumsum(np.bincount(key, minlength=nx * ny), out=start[1:])
    qx, qy, qh = qx[order], qy[order], qh[order]
    cx0, cx1 = cells(g.lo[0], lo_q[0], nx, cell[0]), cells(g.hi[0], lo_q[0], nx, cell[0])
    cy0, cy1 = cells(g.lo[1], lo_q[1], ny, cell[1]), cells(g.hi[1], lo_q[1], ny, cell[1])
    hit = np.zeros(len(points), dtype=bool)
    nrow = cy1 - cy0 + 1
    for a, b in _chunks(nrow):
        k, rank = _expand(nrow[a:b])
        k += a
        row = (cy0[k] + rank) * nx
        first = start[row + cx0[k]]
        cnt = start[row + cx1[k] + 1] - first
        for c0, c1 in _chunks(cnt):
            n = cnt[c0:c1]
            t = np.repeat(k[c0:c1], n)
            j = np.arange(t.size) + np.repeat(first[c0:c1] - (np.cumsum(n) - n), n)
            b0, b1, b2 = _bary(g, t, qx[j], qy[j])
            above = _lerp(g, t, b0, b1, b2) - qh[j] > eps
            inside = (b0 >= -_BARY_TOL) & (b1 >= -_BARY_TOL) & (b2 >= -_BARY_TOL)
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
        Vertex normals in the screen-aligned frame with z toward the viewer; only ``normals[:, 2] > 0``
        (facing the viewer) is used, so the sign of the v component does not matter.
    eps : float, optional
        Passed to :func:`occluded`; the default is relative to the mesh size.

    Returns
    -------
    (n,) ndarray of bool
        True for finite vertices inside the image area (−½ ≤ u < W−½, −½ ≤ v < H−½), whose ray
        toward +z meets no triangle, and which face the viewer when ``normals`` is given.
    """
    vertices = _check_xyz(vertices, "vertices", finite=False)
    triangles = _check_triangles(triangles, len(vertices))
    h, w = _check_shape(shape)
    eps = _check_eps(eps, vertices)
    u, v = vertices[:, 0], vertices[:, 1]
    with np.errstate(invalid="ignore"):
        vis = (u >= -0.5) & (u < w - 0.5) & (v >= -0.5) & (v < h - 0.5)
    vis &= np.isfinite(vertices).all(axis=1)
    if normals is not None:
        normals = _check_xyz(normals, "normals", finite=False)
        if len(normals) != len(vertices):
            raise ValueError(f"normals must have {len(vertices)} rows, got {len(normals)}")
        vis &= normals[:, 2] > 0
    idx = np.flatnonzero(vis)
    vis[idx] = ~occluded(vertices[idx], vertices, triangles, (0.0, 0.0, 1.0), eps=eps)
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
        Mesh vertices; any frame shared with ``points`` and ``light_dirs``.
    triangles : (t, 3) array_like of int
        Vertex indices.
    light_dirs : (k, 3) or (3,) array_like of float
        Directions from the surface toward each light (normalised here).
    eps : float, optional
        Passed to :func:`occluded`; the default is relative to the mesh size.

    Returns
    -------
    (p, k) ndarray of bool
        True where the point faces the light (``n·l > 0``) but the ray toward it meets the mesh.
        Points facing away (attached shadow) are False.
    """
    points = _check_xyz(points, "points", finite=True)
    normals = _check_xyz(normals, "normals", finite=False)
    if len(normals) != len(points):
        raise ValueError(f"normals must have {len(points)} rows, got {len(normals)}")
    vertices = _check_xyz(vertices, "vertices", finite=False)
    triangles = _check_triangles(triangles, len(vertices))
    lights = np.asarray(light_dirs, dtype=np.float64)
    lights = lights[None] if lights.ndim == 1 else lights
    if lights.ndim != 2 or lights.shape[1] != 3:
        raise ValueError(f"light_dirs must have shape (k, 3), got {np.shape(light_dirs)}")
    norms = np.linalg.norm(lights, axis=1)
    if not (np.isfinite(norms).all() and (norms > 0).all()):
        raise ValueError("light_dirs must be finite non-zero vectors")
    lights = lights / norms[:, None]
    eps = _check_eps(eps, vertices)
    out = np.zeros((len(points), len(lights)), dtype=bool)
    for i, light in enumerate(lights):
        facing = np.flatnonzero(normals @ light > 0)
        out[facing, i] = occluded(points[facing], vertices, triangles, light, eps=eps)
    return out
