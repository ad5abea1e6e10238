"""The harmonic-subspace recognizer: distance of a probe to the span of a gallery face's nine
harmonic images (Basri & Jacobs [1]_; Lee, Ho & Kriegman [2]_), from the SHBMM gallery fit.

Conventions
-----------
- A gallery face's **harmonic images** at the model vertices are its fitted SH basis
  ``b(β) = b̄ + B β`` reshaped ``(n, T)`` (:meth:`shbmm.model.SHBMM.shb`; canonical SH order of
  :mod:`shbmm.geometry.sh`). Under a head rotation ``R`` the camera-frame harmonic images are
  ``b(β) D(R)ᵀ`` (:func:`shbmm.geometry.sh.sh_rotation`), whose span is that of ``b(β)``: the
  subspace needs no pose, only the vertices the probe saw.
- A **probe** is its per-vertex image samples ``y`` (:attr:`Features.samples
  <shbmm.pipeline.featuretable.Features>`), NaN where the fit did not sample a vertex;
  :func:`probe_samples` also sets NaN the samples its last solve left out (cast shadows,
  highlights, saturation: ``Features.inliers``).
- The **distance** is the relative residual ``min_c ‖y − b c‖ / ‖y‖`` over the probe's finite
  samples: 0 inside the span, 1 for a probe orthogonal to it, independent of the light's
  strength. It is NaN for a probe with fewer than ``min_overlap`` samples or no signal.
- Computed by normal equations in float64, the 9 × 9 Gram matrices of all gallery faces over a
  probe's vertices for a chunk of probes in one matrix product (``mask @ outer products``), and
  their pseudo-inverse by a batched eigen-decomposition (eigenvalues below ``rcond`` times the
  largest dropped), so a probe seeing too few vertices gives a finite, not a failing, answer.

References
----------
.. [1] R. Basri, D. W. Jacobs, "Lambertian reflectance and linear subspaces", IEEE TPAMI 25(2),
   2003. :doi:`10.1109/TPAMI.2003.1177153`
.. [2] K.-C. Lee, J. Ho, D. J. Kriegman, "Acquiring linear subspaces for face recognition under
   variable lighting", IEEE TPAMI 27(5), 2005. :doi:`10.1109/TPAMI.2005.92`
"""

from __future__ import annotations

import numpy as np

from shbmm._util.validation import check_float, check_int, fail
from shbmm.recognize.neighbors import NearestNeighborRecognizer

__all__ = [
    "HarmonicSubspaceRecognizer",
    "harmonic_distances",
    "harmonic_images",
    "probe_samples",
]

#: Probes and gallery faces per block of the Gram product (bounds its temporaries: the outer
#: products are n × 45 × GALLERY_BLOCK float64, the masks PROBE_BLOCK × n).
PROBE_BLOCK = 256
GALLERY_BLOCK = 8


def harmonic_images(beta, mean_shb, shb_basis) -> np.ndarray:
    """Harmonic images ``b(β) = b̄ + B β`` of each gallery face at the model vertices.

    Parameters
    ----------
    beta : (g, k) array_like
        Fitted SHB parameters (``k <= kb``: the leading components).
    mean_shb : (n, T) array_like
        ``SHBMM.mean_shb``.
    shb_basis : (T n, kb) array_like
        ``SHBMM.shb_basis``.

    Returns
    -------
    (g, n, T) float64 ndarray
    """
    beta = np.atleast_2d(np.asarray(beta, dtype=np.float64))
    mean = np.asarray(mean_shb, dtype=np.float64)
    basis = np.asarray(shb_basis)
    if mean.ndim != 2 or basis.ndim != 2 or basis.shape[0] != mean.size:
        fail(
            None,
            "shb_basis",
            f"expected (n, T) mean and (T n, kb) basis, got {mean.shape}, {basis.shape}",
        )
    if beta.ndim != 2 or beta.shape[1] > basis.shape[1]:
        fail(None, "beta", f"expected (g, k) with k <= {basis.shape[1]}, got {beta.shape}")
    if not np.isfinite(beta).all():
        fail(None, "beta", "must be finite")
    k = beta.shape[1]
    dtype = basis.dtype if basis.dtype in (np.float32, np.float64) else np.float64
    # in the basis' own precision (a float32 model is not copied to float64 per enrolment)
    out = (basis[:, :k] @ beta.T.astype(dtype)).T  # (g, T n), one BLAS call
    return out.reshape(len(beta), *mean.shape) + mean


def probe_samples(samples, inliers=None) -> np.ndarray:
    """A probe's per-vertex samples as float64, NaN where not sampled (or not an inlier).

    Parameters
    ----------
    samples : (p, n) array_like
        ``Features.samples`` rows.
    inliers : (p, n) array_like of bool, optional
        ``Features.inliers`` rows: samples outside them become NaN. None keeps every sample.

    Returns
    -------
    (p, n) float64 ndarray
    """
    y = np.array(samples, dtype=np.float64, ndmin=2)
    if inliers is not None:
        keep = np.asarray(inliers, dtype=bool)
        if keep.shape != y.shape:
            fail(None, "inliers", f"expected the shape of samples {y.shape}, got {keep.shape}")
        y[~keep] = np.nan
    return y


def _pinv_energy(gram: np.ndarray, h: np.ndarray, rcond: float) -> np.ndarray:
    """``hᵀ G⁺ h`` for stacks of symmetric ``G`` (..., T, T) and ``h`` (..., T)."""
    w, v = np.linalg.eigh(gram)
    keep = w > rcond * np.maximum(w[..., -1:], 0.0)
    proj = np.einsum("...ij,...i->...j", v, h)
    return np.where(keep, proj**2 / np.where(keep, w, 1.0), 0.0).sum(-1)


def harmonic_distances(y, images, *, min_overlap: int = 10, rcond: float = 1e-10) -> np.ndarray:
    """Relative residual of each probe against the span of each gallery face's harmonic images.

    Parameters
    ----------
    y : (p, n) array_like
        Probe samples at the model vertices, NaN where missing (:func:`probe_samples`).
    images : (g, n, T) array_like
        Harmonic images of the gallery (:func:`harmonic_images`), finite.
    min_overlap : int, default=10
        Fewest finite probe samples for a distance (fewer: NaN).
    rcond : float, default=1e-10
        Gram eigenvalues below ``rcond`` times the largest are dropped (pseudo-inverse).

    Returns
    -------
    (p, g) float64 ndarray
        ``min_c ‖y_v − b_v c‖ / ‖y_v‖`` over the probe's finite vertices ``v``, in [0, 1];
        NaN where the probe has fewer than ``min_overlap`` samples or ``‖y_v‖ = 0``.
    """
    y = np.asarray(y)
    y = y[None] if y.ndim == 1 else y
    b = np.asarray(images, dtype=np.float64)
    if b.ndim != 3 or y.ndim != 2 or b.shape[1] != y.shape[1]:
        fail(
            None,
            "images",
            f"expected (g, n, T) images over the n = {y.shape[-1]} vertices of y, got {b.shape}",
        )
    if not np.isfinite(b).all():
        fail(None, "images", "must be finite")
    if np.isinf(y).any():
        fail(None, "y", "infinite sample (NaN marks a missing one)")
    min_overlap = check_int(None, "min_overlap", min_overlap, low=1)
    rcond = check_float(None, "rcond", rcond, low=0.0)
    used = np.isfinite(y).any(0)  # vertices no probe saw add nothing: left out of every product
    b = b[:, used]
    g, n, t = b.shape
    iu, ju = np.triu_indices(t)
    out = np.full((len(y), g), np.nan)
    for g0 in range(0, g, GALLERY_BLOCK):
        blk = b[g0 : g0 + GALLERY_BLOCK]  # (gb, n, T)
        gb = len(blk)
        outer = (blk[:, :, iu] * blk[:, :, ju]).transpose(1, 0, 2).reshape(n, -1)  # (n, gb*K)
        flat = blk.transpose(1, 0, 2).reshape(n, -1)  # (n, gb*T)
        for p0 in range(0, len(y), PROBE_BLOCK):
            sl = slice(p0, p0 + PROBE_BLOCK)
            yb = np.asarray(y[sl][:, used], dtype=np.float64)
            seen = np.isfinite(yb)
            y0 = np.where(seen, yb, 0.0)
            norm2 = (y0**2).sum(1)
            upper = (seen.astype(np.float64) @ outer).reshape(-1, gb, len(iu))  # G_ij, i <= j
            gram = np.empty((*upper.shape[:2], t, t))
            gram[..., iu, ju] = upper
            gram[..., ju, iu] = upper
            h = (y0 @ flat).reshape(-1, gb, t)
            energy = _pinv_energy(gram, h, rcond)
            with np.errstate(invalid="ignore", divide="ignore"):
                rel = np.sqrt(np.clip(1.0 - energy / norm2[:, None], 0.0, 1.0))
            bad = (seen.sum(1) < min_overlap) | ~(norm2 > 0)
            rel[bad] = np.nan
            out[sl, g0 : g0 + gb] = rel
    return out


class HarmonicSubspaceRecognizer(NearestNeighborRecognizer):
    """Identify probes by the nearest harmonic subspace of a gallery face ([1]_, [2]_).

    The gallery is enrolled from its fitted SHB parameters β (its harmonic images
    :func:`harmonic_images`); probes are per-vertex samples (:func:`probe_samples`), compared
    by :func:`harmonic_distances`. Subject distances, prediction, ranks and scores are those of
    :class:`~shbmm.recognize.neighbors.NearestNeighborRecognizer`.

    Parameters
    ----------
    mean_shb : (n, T) array_like
        ``SHBMM.mean_shb``.
    shb_basis : (T n, kb) array_like
        ``SHBMM.shb_basis``.
    min_overlap : int, default=10
        Fewest probe samples for a distance.
    rcond : float, default=1e-10
        See :func:`harmonic_distances`.

    Attributes
    ----------
    gallery_ : (g, k) ndarray
        Gallery β.
    images_ : (g, n, T) ndarray
        Gallery harmonic images.
    labels_, classes_ : ndarray
        As :class:`~shbmm.recognize.neighbors.NearestNeighborRecognizer`.

    Examples
    --------
    >>> b = np.random.default_rng(0).normal(size=(40, 9 * 2))  # 2 "faces" of 40 vertices
    >>> rec = HarmonicSubspaceRecognizer(mean_shb=np.zeros((40, 9)), shb_basis=np.eye(360, 2))
    >>> rec = rec.fit([[1.0, 0.0], [0.0, 1.0]], ["a", "b"])
    >>> rec.images_.shape
    (2, 40, 9)
    """

    def __init__(self, *, mean_shb=None, shb_basis=None, min_overlap=10, rcond=1e-10):
        self.mean_shb = mean_shb
        self.shb_basis = shb_basis
        self.min_overlap = min_overlap
        self.rcond = rcond

    @property
    def metric(self) -> str:
        """The distance: the relative residual of :func:`harmonic_distances`."""
        return "residual"

    def fit(self, X, y):
        """Enrol the gallery: its harmonic images from its β.

        Parameters
        ----------
        X : (g, k) array_like
            Gallery β.
        y : (g,) array_like
            Subject of each gallery image.

        Returns
        -------
        self : HarmonicSubspaceRecognizer
        """
        if self.mean_shb is None or self.shb_basis is None:
            fail(None, "mean_shb", "the model's mean_shb and shb_basis are required")
        y = np.asarray(y).ravel()
        X = np.atleast_2d(np.asarray(X, dtype=np.float64))
        if len(X) != len(y) or not len(y):
            fail(None, "y", f"expected one subject per gallery row ({len(X)}), got {len(y)}")
        self.images_ = harmonic_images(X, self.mean_shb, self.shb_basis)
        self.classes_, self._class_of = np.unique(y, return_inverse=True)
        self.labels_, self.gallery_ = y, X
        self.n_features_in_ = X.shape[1]
        return self

    def decision_distances(self, X):
        """Relative residual of each probe against each gallery face's harmonic subspace.

        Parameters
        ----------
        X : (p, n) array_like
            Probe samples, NaN where missing.

        Returns
        -------
        (p, g) ndarray
        """
        from sklearn.utils.validation import check_is_fitted

        check_is_fitted(self, "images_")
        return harmonic_distances(X, self.images_, min_overlap=self.min_overlap, rcond=self.rcond)
