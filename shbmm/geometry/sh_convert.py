"""Lighting coefficients in other tools' SH conventions: DECA, Deep Portrait Relighting and the
usual (l, m) order, each described as data in :data:`shbmm.geometry.sh.CONVENTIONS`.

:func:`conversion_matrix` is derived from that data by projecting each convention's basis onto
ours with an exact quadrature, never typed in.
"""

from __future__ import annotations

from functools import cache

import numpy as np

from shbmm.geometry.sh import (
    CONVENTIONS,
    as_vectors,
    eval_real_sh,
    n_terms,
    order_of,
    quadrature,
    sh_basis,
)

__all__ = ["convention_basis", "conversion_matrix", "convert_ell"]


def _convention(name, arg):
    if name not in CONVENTIONS:
        raise ValueError(f"{arg}: expected one of {sorted(CONVENTIONS)}, got {name!r}")
    return CONVENTIONS[name]


def convention_basis(normals, convention, *, order=2):
    """A convention's own shading basis (with its kernel factors) at normals given in our frame.

    Shading in that convention is ``convention_basis(normals, c) @ coeffs_c``.

    Parameters
    ----------
    normals : (n, 3) array_like
        Unit normals in our camera frame; converted to the convention's axes internally.
    convention : str
        A key of `CONVENTIONS`.
    order : {0, 1, 2}, optional

    Returns
    -------
    (n, 1|4|9) ndarray
    """
    conv = _convention(convention, "convention")
    return eval_real_sh(conv, as_vectors(normals, "normals"), n_terms(order))


@cache
def _to_bj(name):
    """G with ``convention_basis(n, name) == sh_basis(n) @ G.T``; G.T maps coefficients to ℓ."""
    pts, w = quadrature()
    return convention_basis(pts, name).T @ (w[:, None] * sh_basis(pts))


def conversion_matrix(src, dst):
    """Matrix M with ``ell_dst = M @ ell_src`` giving the same irradiance on the same normals.

    Parameters
    ----------
    src, dst : str
        Keys of `CONVENTIONS`: ``"bj"`` (ours), ``"standard"``, ``"deca"``, ``"dpr"``.

    Returns
    -------
    (9, 9) ndarray
        Block diagonal by band; its leading 1×1 or 4×4 block converts order-0/1 vectors.

    Notes
    -----
    Derived from the `SHConvention` data by projecting each convention's basis onto ours with an
    exact quadrature, never typed in. What was read from other tools' code:

    - **deca** — yfeng95/DECA, ``decalib/utils/renderer.py``: ``add_SHlight`` uses
      ``[1, x, y, z, xy, xz, yz, x²−y², 3z²−1]`` times ``constant_factor`` =
      ``[1/√(4π), (2π/3)√(3/4π) ×3, (π/4)·3√(5/12π) ×3, (π/4)(3/2)√(5/12π), (π/4)(1/2)√(5/4π)]``.
      Band 0 lacks the factor π, so DECA's coefficients equal radiance in bands 1–2 and ``ℓ_0``
      (not ``L_0``) in band 0. Normals are FLAME world-space normals (global head rotation
      included); the orthographic camera adds only scale and translation, and the rasterizer's
      sign flips make world +x image right, +y up, +z toward the camera: our frame. Coefficients
      there are (9, 3) per RGB: transpose to put the 9 terms last.
    - **dpr** — zhhoper/DPR, ``utils/utils_SH.py`` ``SH_basis``: order
      ``[1, y, z, x, xy, yz, 3z²−1, xz, x²−y²]``, real orthonormal constants without a
      Condon–Shortley sign, times ``att = π·[1, 2/3, 1/4]``: coefficients are radiance. The frame
      comes from ``testNetwork_demo_512.py``, which shades a sphere with x to the image right,
      z up and y = −√(1−x²−z²) facing the viewer: ``n_dpr = (x, −z, y)`` in our axes. That the
      network's training data used this frame is not confirmed.
    - **standard** — same functions and frame as ours in (l, m) order, radiance coefficients.
    """
    g_src = _to_bj(_convention(src, "src").name)
    g_dst = _to_bj(_convention(dst, "dst").name)
    M = np.linalg.solve(g_dst.T, g_src.T)
    M[np.abs(M) < 1e-13 * np.abs(M).max()] = 0.0
    return M


def convert_ell(ell, src, dst):
    """Convert lighting coefficients between conventions (see `conversion_matrix`).

    Parameters
    ----------
    ell : (..., 1|4|9) array_like
        Coefficients in convention ``src``, terms on the last axis.
    src, dst : str
        Keys of `CONVENTIONS`.

    Returns
    -------
    (..., 1|4|9) ndarray
    """
    ell, order = order_of(ell, "ell")
    m = n_terms(order)
    return ell @ conversion_matrix(src, dst)[:m, :m].T
