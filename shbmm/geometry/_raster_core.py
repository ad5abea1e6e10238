"""Shared pieces of :mod:`shbmm.geometry.raster` and :mod:`shbmm.geometry.occlusion`: argument
checks, the tolerances of their conventions, and the vectorised pair enumeration.

The conventions themselves (coverage, z-buffer, occlusion, tolerances) are stated once, in the
docstring of :mod:`shbmm.geometry.raster`.
"""

import operator
from itertools import pairwise
from types import SimpleNamespace

import numpy as np

_BARY_TOL = 1e-9
_DEGENERATE_TOL = 1e-10
_EPS_REL = 1e-3
CHUNK = 1 << 19
CELL_FACTOR = 0.5


def check_xyz(a, name, *, finite=False, rows=None):
    a = np.asarray(a, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3 or (rows is not None and len(a) != rows):
        raise ValueError(f"{name}: expected shape ({rows or 'n'}, 3), got {a.shape}")
    if finite and not np.isfinite(a).all():
        raise ValueError(f"{name}: expected finite values")
    return a


def check_triangles(triangles, n, name="triangles"):
    t = np.asarray(triangles)
    if t.ndim != 2 or t.shape[1] != 3:
        raise ValueError(f"{name}: expected shape (t, 3), got {t.shape}")
    if t.size and not np.issubdtype(t.dtype, np.integer):
        raise ValueError(f"{name}: expected integer vertex indices, got dtype {t.dtype}")
    t = t.astype(np.int64, copy=False)
    if t.size and (t.min() < 0 or t.max() >= n):
        raise ValueError(f"{name}: expected vertex indices in [0, {n}), got [{t.min()}, {t.max()}]")
    return t


def check_shape(shape):
    try:
        h, w = (operator.index(s) for s in shape)
    except (TypeError, ValueError):
        h = w = 0
    if h <= 0 or w <= 0:
        raise ValueError(f"shape: expected a pair (H, W) of positive ints, got {shape!r}")
    return h, w


def check_directions(d, name):
    d = np.asarray(d, dtype=np.float64)
    if d.ndim not in (1, 2) or d.shape[-1] != 3:
        raise ValueError(f"{name}: expected shape (3,) or (k, 3), got {d.shape}")
    norm = np.linalg.norm(d, axis=-1, keepdims=True)
    if not (np.isfinite(norm).all() and (norm > 0).all()):
        raise ValueError(f"{name}: expected finite non-zero vectors, got {d}")
    return d / norm


def check_eps(eps, vertices):
    if eps is None:
        fin = vertices[np.isfinite(vertices[:, 0] + vertices[:, 1] + vertices[:, 2])]
        return _EPS_REL * float(np.linalg.norm(np.ptp(fin, axis=0))) if len(fin) else 0.0
    eps = float(eps)
    if not np.isfinite(eps) or eps < 0:
        raise ValueError(f"eps: expected a finite number >= 0, got {eps}")
    return eps


def chunks(counts):
    """Consecutive slices of items holding about ``CHUNK`` of ``counts`` each (or one item)."""
    cuts = np.flatnonzero(np.diff((np.cumsum(counts) - counts) // CHUNK)) + 1
    return list(pairwise([0, *cuts, counts.size])) if counts.size else []


def expand(counts):
    """For items with ``counts[i]`` members: the item of each member and its rank in the item."""
    item = np.repeat(np.arange(counts.size), counts)
    return item, np.arange(item.size) - np.repeat(np.cumsum(counts) - counts, counts)


def triangle_geometry(xyh, triangles, keep):
    """Per-triangle barycentric maps in the (x, y) plane of vertex rows ``xyh`` (3, n).

    ``b1 = m0·(x−x0) + m1·(y−y0)``, ``b2 = m2·(x−x0) + m3·(y−y0)``, ``b0 = 1 − b1 − b2``; ``lo``
    and ``hi`` are bounding boxes widened by the coverage tolerance. Only finite, non-degenerate
    triangles passing ``keep(xlo, xhi, ylo, yhi, hs)`` are kept; ``ids`` are their indices.
    """
    # one gather of all nine corner coordinates: (x, y, h) × (corner 0, 1, 2) × triangle
    xs, ys, hs = np.take(np.asarray(xyh), np.ascontiguousarray(triangles.T), axis=1)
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


def barycentric(g, t, px, py):
    """Barycentric weights (b0, b1, b2) and ``inside`` of points (px, py) in triangles ``t``."""
    du, dv = px - g.x0[t], py - g.y0[t]
    b1 = g.m[0][t] * du + g.m[1][t] * dv
    b2 = g.m[2][t] * du + g.m[3][t] * dv
    b0 = 1.0 - b1 - b2
    return b0, b1, b2, (b0 >= -_BARY_TOL) & (b1 >= -_BARY_TOL) & (b2 >= -_BARY_TOL)
