"""Vectorised geometry core: z-buffer rasterisation, interpolation and exact ray occlusion.

:func:`rasterize` gives per pixel the visible triangle, barycentric weights and depth
(:class:`Raster`); :func:`interpolate` maps per-vertex attributes through it;
:func:`shbmm.geometry.occlusion.occluded` is an exact ray–mesh test for many points along one
direction, used by ``visible_vertices`` (toward the viewer) and ``cast_shadow`` (toward each
directional light). The conventions of both modules are stated here.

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
- **Occlusion.** A point p is occluded toward a direction d when the ray ``p + t·d̂`` (``d̂ = d/|d|``)
  with ``t > eps`` meets a triangle, boundary included with the same tolerance. ``eps`` is in the
  mesh's length units; by default 1e-3 (``_EPS_REL``) × the diagonal of the bounding box of the
  finite vertices. Triangles seen edge-on from d̂ (degenerate in projection) are skipped.

No step loops per pixel, vertex or triangle: candidate (triangle, pixel) and (triangle, point)
pairs are enumerated with ``np.repeat``/``cumsum`` in chunks of about ``CHUNK`` pairs.

References
----------
.. [1] Pineda, J. (1988). A parallel algorithm for polygon rasterization. SIGGRAPH '88, 17–20.
       doi:10.1145/54852.378457
.. [2] Möller, T. & Trumbore, B. (1997). Fast, minimum storage ray-triangle intersection.
       Journal of Graphics Tools 2(1), 21–28. doi:10.1080/10867651.1997.10487468
"""

from dataclasses import dataclass

import numpy as np

from shbmm.geometry import _raster_core
from shbmm.geometry._raster_core import (
    barycentric,
    check_shape,
    check_triangles,
    check_xyz,
    chunks,
    expand,
    triangle_geometry,
)

__all__ = ["Raster", "interpolate", "rasterize"]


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
    The pixels of each triangle's clipped bounding box (in row bands of at most ``CHUNK``) are
    tested with edge functions [1]_ in float64; the z-buffer is resolved with ``np.maximum.at``
    and ``np.minimum.at``, chunk by chunk. Coverage and tie rules: see the module docstring.
    """
    vertices = check_xyz(vertices, "vertices")
    triangles = check_triangles(triangles, len(vertices))
    h, w = check_shape(shape)
    zbuf, tbuf, bbuf = np.full(h * w, -np.inf), np.full(h * w, -1), np.zeros((3, h * w))

    def on_image(x0, x1, y0, y1, _):
        return (x1 >= 0) & (x0 <= w - 1) & (y1 >= 0) & (y0 <= h - 1)

    g = triangle_geometry(vertices.T, triangles, on_image)
    c0 = np.clip(np.ceil(g.lo[0]), 0, w - 1).astype(np.int64)
    r0 = np.clip(np.ceil(g.lo[1]), 0, h - 1).astype(np.int64)
    ncol = np.clip(np.floor(g.hi[0]), 0, w - 1).astype(np.int64) - c0 + 1
    nrow = np.clip(np.floor(g.hi[1]), 0, h - 1).astype(np.int64) - r0 + 1
    nrow[ncol <= 0] = 0
    # Tasks: bands of rows of a triangle, at most CHUNK pixels (but at least one row) each.
    band = np.maximum(1, _raster_core.CHUNK // np.maximum(ncol, 1))
    t_task, rank = expand(np.where(nrow > 0, -(-nrow // band), 0))
    r0_task = r0[t_task] + rank * band[t_task]
    nr_task = np.minimum(band[t_task], r0[t_task] + nrow[t_task] - r0_task)
    nc_task = ncol[t_task]
    for a, b in chunks(nr_task * nc_task):
        task, i = expand(nr_task[a:b] * nc_task[a:b])
        task += a
        t, nc = t_task[task], nc_task[task]
        r = i // nc
        c = c0[t] + (i - r * nc)
        r += r0_task[task]
        b0, b1, b2, inside = barycentric(g, t, c, r)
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
        raise ValueError(f"raster: expected a Raster, got {type(raster).__name__}")
    attributes = np.asarray(attributes)
    if attributes.ndim not in (1, 2) or not np.issubdtype(attributes.dtype, np.number):
        raise ValueError(
            f"attributes must be numbers shaped (n,) or (n, c), got {attributes.shape}"
        )
    triangles = check_triangles(triangles, np.iinfo(np.int64).max)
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
