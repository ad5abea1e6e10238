"""Local binary pattern histograms (Ahonen, Hadid & Pietikäinen [1]_), compared by χ².

Conventions
-----------
- Code of pixel ``c`` (:func:`lbp_codes`): ``Σ_p s(g_p − g_c) 2^p`` over ``P`` neighbours on a
  circle of radius ``R``, neighbour ``p`` at row offset ``−R sin(2πp/P)`` and column offset
  ``R cos(2πp/P)`` (offsets within 1e-9 of an integer are that integer), its value
  interpolated bilinearly; ``s(x) = 1`` for ``x >= 0``. Only pixels whose circle lies inside
  the image get a code: the code image is ``(H − 2⌈R⌉, W − 2⌈R⌉)``.
- Uniform patterns ``u2`` (:func:`uniform_labels`): a code with at most two 0/1 transitions
  around the circle gets its own label (in increasing code order), every other code one shared
  last label: ``P (P − 1) + 3`` labels, 59 for ``P = 8``.
- Histograms (:func:`lbp_histograms`): the code image is cut into a ``grid × grid`` of cells
  (row and column edges at ``floor(i · n / grid)``), each cell's label histogram is divided by
  its pixel count, and the cells are concatenated: ``grid² · n_labels`` features. Ahonen et al.
  compare them with the χ² distance (``metric='chi2'`` of
  :func:`~shbmm.recognize.features.pairwise_distances`).

References
----------
.. [1] T. Ahonen, A. Hadid, M. Pietikäinen, "Face Description with Local Binary Patterns:
   Application to Face Recognition", IEEE TPAMI 28(12), 2006. :doi:`10.1109/TPAMI.2006.244`
.. [2] T. Ojala, M. Pietikäinen, T. Mäenpää, "Multiresolution gray-scale and rotation invariant
   texture classification with local binary patterns", IEEE TPAMI 24(7), 2002.
   :doi:`10.1109/TPAMI.2002.1017623`
"""

from __future__ import annotations

import numpy as np

from shbmm._util.validation import check_float, check_int, fail

__all__ = ["LBP_GRID", "LBP_POINTS", "LBP_RADIUS", "lbp_codes", "lbp_histograms", "uniform_labels"]

#: Ahonen et al.'s settings (REFERENCE.md "Baseline settings"): LBP^{u2}_{8,2} in a 7 × 7 grid.
LBP_POINTS = 8
LBP_RADIUS = 2.0
LBP_GRID = 7


def _offsets(points: int, radius: float) -> np.ndarray:
    """(P, 2) row and column offsets of the neighbours."""
    a = 2 * np.pi * np.arange(points) / points
    off = np.stack([-radius * np.sin(a), radius * np.cos(a)], axis=1)
    near = np.abs(off - np.rint(off)) < 1e-9
    return np.where(near, np.rint(off), off)


def lbp_codes(image, *, points: int = LBP_POINTS, radius: float = LBP_RADIUS) -> np.ndarray:
    """LBP code of every pixel whose neighbour circle fits in the image (module Conventions).

    Parameters
    ----------
    image : (H, W) or (m, H, W) array_like
        Grey levels, finite.
    points : int, default=LBP_POINTS
        Neighbours P (1-16).
    radius : float, default=LBP_RADIUS
        Circle radius R (> 0).

    Returns
    -------
    (..., H − 2⌈R⌉, W − 2⌈R⌉) int64 ndarray
        Codes in ``[0, 2^P)``.
    """
    points = check_int(None, "points", points, low=1, high=16)
    radius = check_float(None, "radius", radius, low=0, low_open=True)
    x = np.asarray(image, dtype=np.float64)
    b = int(np.ceil(radius))
    if x.ndim not in (2, 3) or min(x.shape[-2:]) <= 2 * b:
        fail(
            None,
            "image",
            f"expected (H, W) or (m, H, W) larger than {2 * b} pixels, got shape {x.shape}",
        )
    if not np.isfinite(x).all():
        fail(None, "image", "contains NaN or ±inf")
    h, w = x.shape[-2] - 2 * b, x.shape[-1] - 2 * b
    centre = x[..., b : b + h, b : b + w]
    codes = np.zeros(centre.shape, np.int64)
    for p, (dy, dx) in enumerate(_offsets(points, radius)):  # one pass per neighbour
        y0, x0 = int(np.floor(dy)), int(np.floor(dx))
        fy, fx = dy - y0, dx - x0

        def at(oy, ox, _y0=y0, _x0=x0):
            return x[..., b + _y0 + oy : b + _y0 + oy + h, b + _x0 + ox : b + _x0 + ox + w]

        val = (1 - fy) * (1 - fx) * at(0, 0)
        if fx:
            val = val + (1 - fy) * fx * at(0, 1)
        if fy:
            val = val + fy * (1 - fx) * at(1, 0)
        if fx and fy:
            val = val + fy * fx * at(1, 1)
        codes |= (val >= centre).astype(np.int64) << p
    return codes


def uniform_labels(points: int = LBP_POINTS) -> tuple[np.ndarray, int]:
    """Lookup of each code's ``u2`` label (module Conventions).

    Parameters
    ----------
    points : int, default=LBP_POINTS

    Returns
    -------
    lut : (2^P,) int64 ndarray
        Label of each code.
    n_labels : int
        ``P (P − 1) + 3`` (59 for P = 8).
    """
    points = check_int(None, "points", points, low=1, high=16)
    code = np.arange(2**points)
    rotated = (code >> 1) | ((code & 1) << (points - 1))  # bit p+1 moved to p, bit 0 to P-1
    flips = code ^ rotated
    # circular 0/1 transitions: set bits of the XOR (np.bitwise_count is numpy 2's; by bit here)
    uniform = sum((flips >> b) & 1 for b in range(points)) <= 2
    lut = np.full(code.shape, int(uniform.sum()), np.int64)
    lut[uniform] = np.arange(int(uniform.sum()))
    return lut, int(uniform.sum()) + 1


def lbp_histograms(
    image, *, points: int = LBP_POINTS, radius: float = LBP_RADIUS, grid: int = LBP_GRID
) -> np.ndarray:
    """Concatenated per-cell ``u2`` LBP histograms of each image (Ahonen et al. [1]_).

    Parameters
    ----------
    image : (H, W) or (m, H, W) array_like
    points, radius
        As :func:`lbp_codes`.
    grid : int, default=LBP_GRID
        Cells per side (at most the code image's side).

    Returns
    -------
    (m, grid² · n_labels) float64 ndarray (``(grid² · n_labels,)`` for one image)
        Each cell's histogram sums to 1.
    """
    codes = lbp_codes(image, points=points, radius=radius)
    single = codes.ndim == 2
    codes = codes[None] if single else codes
    m, h, w = codes.shape
    grid = check_int(None, "grid", grid, low=1, high=min(h, w))
    lut, n = uniform_labels(points)
    cell = (np.arange(h) * grid // h)[:, None] * grid + (np.arange(w) * grid // w)[None, :]
    idx = (np.arange(m)[:, None, None] * grid**2 + cell) * n + lut[codes]
    hist = np.bincount(idx.ravel(), minlength=m * grid**2 * n).reshape(m, grid**2, n)
    sizes = np.bincount(cell.ravel(), minlength=grid**2)
    out = (hist / sizes[:, None]).reshape(m, -1)
    return out[0] if single else out
