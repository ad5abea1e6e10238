"""Face features and the NaN-aware distances between them.

Conventions
-----------
- Features are rows: one ``(m, d)`` matrix per image set (probes ``(p, d)``, gallery ``(g, d)``),
  built by :func:`beta_features` and its siblings. NaN marks a missing feature (e.g. the de-lit
  value of a vertex not seen in that image); ``±inf`` is an error, not a missing value.
- :func:`pairwise_distances` compares each probe/gallery pair on the dimensions finite in both
  (its *overlap*). A pair sharing fewer than ``min_overlap`` dimensions (or zero total weight)
  has distance NaN, and NaN distances sort after every number.
- Sum-type metrics (euclidean, mahalanobis, cityblock, chi2) are normalised per shared dimension:
  the sum over the overlap is multiplied by ``W / W_shared`` (all over shared weight; ``d / n``
  unweighted), i.e. the mean (squared) difference per shared dimension scaled back to ``d`` dims,
  so pairs with different overlaps compare, and NaN-free inputs give the ``scipy cdist`` values
  (euclidean: scikit-learn's ``nan_euclidean_distances``). Cosine and correlation need no
  normalisation; correlation centres each pair on its own overlap.

References
----------
.. [1] L. Zhang, S. Wang, D. Samaras, "Face Synthesis and Recognition from a Single Image under
   Arbitrary Unknown Lighting using a Spherical Harmonic Basis Morphable Model", CVPR 2005.
.. [2] T. Ahonen, A. Hadid, M. Pietikäinen, "Face Description with Local Binary Patterns:
   Application to Face Recognition", IEEE TPAMI 28(12), 2006. :doi:`10.1109/TPAMI.2006.244`
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.distance import cdist
from sklearn.metrics.pairwise import additive_chi2_kernel

from shbmm._util.validation import check_choice, check_float, check_int, fail

__all__ = [
    "METRICS",
    "beta_alpha_features",
    "beta_features",
    "delit_features",
    "pairwise_distances",
    "raw_pixel_features",
]


def _stack(fits, attr: str, name: str, *, arrays: bool = False) -> np.ndarray:
    """(m, k) rows of ``fit.<attr>`` (or, if ``arrays``, of plain vectors), all of one length."""
    if arrays and isinstance(fits, np.ndarray) and fits.dtype != object:
        fits = np.atleast_2d(fits)
    rows = []
    for i, f in enumerate(fits):
        if not (hasattr(f, attr) or arrays):
            fail(None, f"{name}[{i}]", f"no attribute {attr!r} (expected a shbmm Fit)")
        rows.append(np.asarray(getattr(f, attr, f), dtype=np.float64).ravel())
    if not rows:
        fail(None, name, "expected at least one image, got none")
    k = {r.size for r in rows}
    if len(k) != 1:
        fail(None, name, f"{attr} lengths differ between images: {sorted(k)}")
    return np.asarray(rows, dtype=np.float64)


def _whiten(v: np.ndarray, sigma, name: str) -> np.ndarray:
    s = np.asarray(sigma, dtype=np.float64).ravel()
    k = v.shape[1]
    if s.size < k or not np.isfinite(s[:k]).all() or (s[:k] <= 0).any():
        fail(None, name, f"expected at least {k} finite positive SDs, got shape {s.shape}")
    return v / s[:k]


def beta_features(fits, sigma, *, whiten=True):
    """SHB parameters β of each fit, whitened by the model's σ_b (Sec. 4.2 of [1]_).

    Parameters
    ----------
    fits : sequence of Fit, or (m, kb) array_like
        :class:`shbmm.fitting.fit.Fit` results (their ``beta``), or the β themselves.
    sigma : (kb,) array_like or None
        ``SHBMM.shb_sigma``. Only the leading ``kb`` entries are used, so fits that used fewer
        components (``FitSettings.n_beta``) still whiten correctly. May be None if not whitened.
    whiten : bool, default=True
        Divide β by σ_b, so every component has unit prior variance.

    Returns
    -------
    (m, kb) ndarray of float64

    Notes
    -----
    β is not free of scale by itself: the bilinear model ``(b̄ + Bβ) ℓ`` confuses a brighter
    albedo with a dimmer light. The fit fixes that gauge (mean albedo held at the mean face's,
    ``g·β = 0``, :func:`shbmm.fitting.fit.gauge_vector`), and the default metric of ``beta-nn``,
    cosine on whitened β, is in addition invariant to any remaining overall positive scale of β.
    """
    beta = _stack(fits, "beta", "fits", arrays=True)
    if not whiten:
        return beta
    return _whiten(beta, sigma, "sigma")


def beta_alpha_features(fits, shb_sigma, shape_sigma, *, alpha_weight=1.0):
    """Whitened β and shape α of each fit, side by side.

    Parameters
    ----------
    fits : sequence of Fit
    shb_sigma : (kb,) array_like
        ``SHBMM.shb_sigma``.
    shape_sigma : (ks,) array_like
        ``SHBMM.shape_sigma``.
    alpha_weight : float, default=1.0
        Multiplies the whitened α (0 drops shape from cosine and euclidean distances).

    Returns
    -------
    (m, kb + ks) ndarray of float64
        ``[β / σ_b, alpha_weight · α / σ_s]``.
    """
    alpha_weight = check_float(None, "alpha_weight", alpha_weight, low=0)
    beta = _whiten(_stack(fits, "beta", "fits"), shb_sigma, "shb_sigma")
    alpha = _whiten(_stack(fits, "alpha", "fits"), shape_sigma, "shape_sigma")
    return np.hstack([beta, alpha_weight * alpha])


def delit_features(delit_per_vertex):
    """De-lit images per model vertex, as features (Sec. 4.2 of [1]_).

    Parameters
    ----------
    delit_per_vertex : (m, n) array_like or sequence of (n,) arrays
        :func:`shbmm.fitting.lighting.delight` per vertex, NaN where the vertex was not seen.

    Returns
    -------
    (m, n) ndarray of float32
        As given. Being indexed by model vertex, images in different poses compare on the
        vertices visible in both (NaN-aware metrics).
    """
    x = np.asarray(delit_per_vertex, dtype=np.float32)
    if x.ndim != 2:
        fail(None, "delit_per_vertex", f"expected (images, vertices), got shape {x.shape}")
    return x


def raw_pixel_features(images):
    """Images flattened to rows (the raw-pixel baseline).

    Parameters
    ----------
    images : (m, H, W) array_like or sequence of (H, W) arrays

    Returns
    -------
    (m, H*W) ndarray of float32
    """
    x = np.asarray(images, dtype=np.float32)
    if x.ndim != 3:
        fail(None, "images", f"expected (m, H, W) grey images of one size, got shape {x.shape}")
    return x.reshape(len(x), -1)


METRICS = ("euclidean", "cosine", "correlation", "cityblock", "mahalanobis", "chi2")


def _features(a, name: str) -> np.ndarray:
    """A 2-D float array: float32 stays float32 (large image features), else float64."""
    x = np.asarray(a)
    x = x if x.dtype == np.float32 else np.asarray(a, dtype=np.float64)
    if x.ndim != 2:
        fail(None, name, f"expected a 2-D (samples, features) array, got shape {x.shape}")
    if np.isinf(x).any():
        fail(None, name, "contains ±inf; only NaN marks a missing feature")
    return x


def _vector(a, d: int, name: str, *, positive: bool) -> np.ndarray:
    v = np.asarray(a, dtype=np.float64)
    if v.shape != (d,) or not np.isfinite(v).all():
        fail(None, name, f"expected a finite ({d},) array, got shape {v.shape}")
    if (v <= 0).any() if positive else ((v < 0).any() or not (v > 0).any()):
        need = "positive" if positive else "non-negative and not all zero"
        fail(None, name, f"expected {need} values")
    return v


def pairwise_distances(probes, gallery, *, metric, scale=None, weights=None, min_overlap=1):
    """Distances between every probe and every gallery row, comparing shared finite features.

    Parameters
    ----------
    probes : (p, d) array_like
        Probe features; NaN where missing.
    gallery : (g, d) array_like
        Gallery features; NaN where missing.
    metric : {'euclidean', 'cosine', 'correlation', 'cityblock', 'mahalanobis', 'chi2'}
        ``mahalanobis`` is the diagonal one: features divided by ``scale``, then euclidean.
        ``chi2`` is ``Σ (x - y)² / (x + y)`` over non-negative histograms [2]_ (a term with
        ``x + y = 0`` is 0).
    scale : (d,) array_like, optional
        Positive per-feature scale (e.g. PCA standard deviations); required by, and only
        accepted with, ``metric='mahalanobis'``.
    weights : (d,) array_like, optional
        Non-negative per-feature weights ``w``: weighted sums (``Σ w (x-y)²``, ``Σ w |x-y|``,
        ``Σ w x y``, …) as in ``cdist(..., w=w)``; the χ² region weights of [2]_.
    min_overlap : int
        Fewest shared finite features for a pair to get a distance.

    Returns
    -------
    (p, g) ndarray of float64
        NaN for pairs below ``min_overlap``, and for cosine / correlation where a vector has zero
        norm / variance on the overlap.

    Notes
    -----
    Vectorised with (masked) matrix products: with 0/1 masks ``M`` and zero-filled features
    ``X₀``, a pair's shared sums are entries of products such as ``(X₀² w) Mᵀ``; NaN-free inputs
    skip the masks. Euclidean is computed as ``‖x‖² + ‖y‖² − 2 x·y`` after centring on the
    gallery mean, so identical rows may be ~1e-8·scale apart rather than exactly 0. Cityblock and
    χ² have no product form: compiled kernels (``cdist``, ``additive_chi2_kernel``) for NaN-free
    inputs, else one call per row of the smaller side.

    Examples
    --------
    >>> pairwise_distances([[0.0, 3.0, np.nan]], [[4.0, 0.0, 1.0]], metric="euclidean")
    array([[6.12372436]])
    """
    x, y = _features(probes, "probes"), _features(gallery, "gallery")
    dt = np.float32 if x.dtype == y.dtype == np.float32 else np.float64
    x, y = x.astype(dt, copy=False), y.astype(dt, copy=False)
    d = x.shape[1]
    if y.shape[1] != d:
        fail(None, "gallery", f"probes have {d} features but gallery has {y.shape[1]}")
    check_choice(None, "metric", metric, METRICS)
    check_int(None, "min_overlap", min_overlap, low=1)
    w = np.ones(d, dt) if weights is None else _vector(weights, d, "weights", positive=False)
    w = w.astype(dt, copy=False)
    unweighted = weights is None
    if metric == "mahalanobis":
        if scale is None:
            fail(None, "scale", "metric='mahalanobis' needs scale, the (d,) per-feature SDs")
        s = _vector(scale, d, "scale", positive=True).astype(dt)
        x, y, metric = x / s, y / s, "euclidean"
    elif scale is not None:
        fail(None, "scale", f"only used by metric='mahalanobis', not metric={metric!r}")
    if metric == "chi2":
        for name, a in (("probes", x), ("gallery", y)):
            if (a < 0).any():
                raise ValueError(
                    f"Negative values in data passed to {name}: metric='chi2' "
                    "needs non-negative histograms"
                )

    if not (x.size and y.size):
        return np.full((len(x), len(y)), np.nan)
    mx, my = ~np.isnan(x), ~np.isnan(y)
    complete = bool(mx.all() and my.all())
    fx = None if mx.all() else mx.astype(dt)  # None: the all-ones mask
    fy = None if my.all() else my.astype(dt)

    def dot(a, b):  # Σ_k w_k a_ik b_jk, None standing for rows of ones
        if a is None or b is None:
            sums = w.sum() if a is b else (a @ w)[:, None] if b is None else b @ w
            return np.broadcast_to(sums, (len(x), len(y)))
        return (a if unweighted else a * w) @ b.T

    shared_w = dot(fx, fy)
    count = (
        d
        if complete
        else (fx if fx is not None else mx.astype(dt)) @ (fy if fy is not None else my.astype(dt)).T
    )
    with np.errstate(divide="ignore", invalid="ignore"):
        if metric == "euclidean":
            centre = np.where(my, y, 0).sum(0) / np.maximum(my.sum(0), 1)
            x0, y0 = np.where(mx, x - centre, 0.0), np.where(my, y - centre, 0.0)
            total = dot(x0**2, fy) + dot(fx, y0**2) - 2 * dot(x0, y0)
            dist = np.sqrt(np.maximum(total, 0) * (w.sum() / shared_w))
        elif metric in ("cityblock", "chi2"):
            dist = _blockwise(x, y, w, metric) * (w.sum() / shared_w)
        else:
            if metric == "correlation":  # a per-row shift leaves each pair's correlation as is
                x0, y0 = _centre_rows(x, mx, w, unweighted), _centre_rows(y, my, w, unweighted)
            else:
                x0, y0 = np.where(mx, x, 0.0), np.where(my, y, 0.0)
            sxy, sxx, syy = dot(x0, y0), dot(x0**2, fy), dot(fx, y0**2)
            if metric == "correlation":
                sx, sy = dot(x0, fy), dot(fx, y0)
                sxy, sxx, syy = (
                    sxy - sx * sy / shared_w,
                    sxx - sx**2 / shared_w,
                    syy - sy**2 / shared_w,
                )
            norm = np.sqrt(sxx * syy)
            dist = np.where(norm > 0, np.clip(1 - sxy / norm, 0, 2), np.nan)
    return np.where((count >= min_overlap) & (shared_w > 0), dist, np.nan).astype(np.float64)


def _centre_rows(a: np.ndarray, mask: np.ndarray, w: np.ndarray, unweighted: bool) -> np.ndarray:
    """Each row minus its weighted mean over its finite features, 0 where not finite.

    The shift only lessens cancellation (the pair sums centre each overlap exactly), so the
    mean is summed in the features' own precision.
    """
    filled = np.where(mask, a, a.dtype.type(0))
    if unweighted:
        mean = filled.sum(1) / np.maximum(mask.sum(1), 1)
    else:
        mean = filled @ w / np.maximum(mask @ w, np.finfo(a.dtype).tiny)
    np.subtract(filled, mean[:, None].astype(a.dtype), out=filled, where=mask)
    return filled


def _blockwise(x: np.ndarray, y: np.ndarray, w: np.ndarray, metric: str) -> np.ndarray:
    """Weighted cityblock / χ² sums over shared dimensions (no matrix-product form).

    NaN-free inputs go to compiled kernels in one call. Otherwise one row of the smaller side at a
    time: restricted to that row's finite dims, the other side's missing entries are set equal to
    the row's, so their terms vanish (a loop over rows, never over pairs).
    """

    def full(a, b, v):
        if metric == "cityblock":
            return cdist(a, b, "cityblock", w=v)
        return -additive_chi2_kernel(a * v, b * v)  # w (a-b)²/(a+b) = (wa-wb)²/(wa+wb)

    if not (np.isnan(x).any() or np.isnan(y).any()):
        return full(x, y, w)
    rows, other = (x, y) if len(x) <= len(y) else (y, x)
    miss = np.isnan(other)
    out = np.empty((len(rows), len(other)))
    for i, row in enumerate(rows):
        gap = np.isnan(row)
        row = np.where(gap, 0.0, row)  # 0 on both sides where the row is missing: term 0
        out[i] = full(np.where(miss | gap, row, other), row[None], w)[:, 0]
    return out if rows is x else out.T
