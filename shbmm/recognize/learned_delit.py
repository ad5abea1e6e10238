"""De-lit images compared by what a world set of other identities says matters [1]_.

- :class:`VertexWeights`: per-vertex weights, the between-identity over the within-identity
  variance of the vertex (Fisher's ratio) or the inverse within-identity variance; NaN-aware (a
  vertex counts in the images that saw it); the de-lit NN then compares by weighted correlation.
- :class:`DelitWCCN`: the de-lit image in the world's principal subspace, whitened by the
  world's within-identity covariance there (:class:`~shbmm.recognize.learned.WCCN`), compared
  by cosine. Unlike weights, which treat vertices one by one, it removes within-identity
  variation that is spread over many vertices at once (the smooth residue of lighting and
  pose that de-lighting leaves).

Conventions
-----------
- De-lit rows are standardised (mean 0, SD 1 over their finite vertices) before anything is
  learned or compared, since a de-lit image carries the fit's overall gain; correlation is blind
  to that gain too.
- :class:`DelitWCCN` keeps the vertices seen in at least ``min_seen`` of the world images; a
  kept vertex an image did not see counts as the standardised mean, 0.

References
----------
.. [1] L. Zhang, S. Wang, D. Samaras, "Face Synthesis and Recognition from a Single Image under
   Arbitrary Unknown Lighting using a Spherical Harmonic Basis Morphable Model", CVPR 2005.
.. [2] A. O. Hatch, S. Kajarekar, A. Stolcke, "Within-class covariance normalization for
   SVM-based speaker recognition", Interspeech 2006.
"""

from __future__ import annotations

import numpy as np
from sklearn.base import BaseEstimator, clone
from sklearn.utils.extmath import randomized_svd
from sklearn.utils.validation import check_is_fitted

from shbmm._util.validation import check_choice, check_float, check_int, fail
from shbmm.recognize.learned import SHRINKAGE_GRID, WCCN, check_xy

__all__ = ["DelitWCCN", "VertexWeights", "vertex_weights"]


def _standardise(x: np.ndarray) -> np.ndarray:
    """Rows to mean 0, SD 1 over their finite entries (float32; rows without spread: NaN)."""
    x = np.asarray(x, dtype=np.float32)
    seen = ~np.isnan(x)
    n = np.maximum(seen.sum(1, keepdims=True), 1)
    mean = np.where(seen, x, 0).sum(1, keepdims=True, dtype=np.float64) / n
    dev = np.where(seen, x - mean, 0)
    sd = np.sqrt((dev**2).sum(1, keepdims=True, dtype=np.float64) / n)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(seen & (sd > 0), dev / sd, np.nan).astype(np.float32)


def vertex_weights(X, y, *, kind: str = "fisher"):
    """Per-feature weights from labelled rows with missing values (de-lit vertices).

    Parameters
    ----------
    X : (m, n) array_like
        World de-lit images per model vertex, NaN where unseen; each row is standardised first.
    y : (m,) array_like
        Identities (at least 2).
    kind : {'fisher', 'inverse-within'}
        ``between / within`` or ``1 / within``: ``within`` is the pooled within-identity
        variance of the vertex, ``Σ_c Σ_i (x − μ_c)² / (N − C)`` over the images that saw it;
        ``between`` the variance of its identity means over the identities that saw it.

    Returns
    -------
    weights : (n,) ndarray
        Scaled to mean 1 over the weighted vertices; 0 where fewer than 2 identities saw the
        vertex or its within-identity variance is 0.
    between, within : (n,) ndarray
        NaN where undefined.
    """
    x, classes, inv = check_xy(X, y, nan=True)
    check_choice(None, "kind", kind, ["fisher", "inverse-within"])
    z = _standardise(x)
    seen = ~np.isnan(z)
    z0 = np.where(seen, z, 0).astype(np.float64)
    onehot = np.zeros((len(classes), len(z)))
    onehot[inv, np.arange(len(z))] = 1
    n_cv = onehot @ seen  # (C, n) images of identity c that saw vertex v
    s_cv = onehot @ z0
    ss_v = (z0**2).sum(0)
    with np.errstate(invalid="ignore", divide="ignore"):
        has = n_cv > 0
        mu = np.where(has, s_cv / np.maximum(n_cv, 1), 0.0)  # identity means, 0 where unseen
        n_v, c_v = n_cv.sum(0), has.sum(0)
        within = (ss_v - (n_cv * mu**2).sum(0)) / (n_v - c_v)
        grand = mu.sum(0) / np.maximum(c_v, 1)
        between = (np.where(has, mu - grand, 0) ** 2).sum(0) / (c_v - 1)
    ok = (c_v >= 2) & (n_v > c_v) & (within > 1e-12 * np.nanmax(np.abs(within), initial=0))
    within, between = np.where(c_v >= 2, within, np.nan), np.where(c_v >= 2, between, np.nan)
    w = np.zeros(z.shape[1])
    w[ok] = between[ok] / within[ok] if kind == "fisher" else 1 / within[ok]
    if not (w > 0).any():
        fail(None, "X", "no vertex seen by 2 identities with within-identity variance")
    return w / w[w > 0].mean(), between, within


class _AllowsNaN:
    """The tags of a learner of de-lit features, which have NaN where a vertex is unseen."""

    def __sklearn_tags__(self):
        tags = super().__sklearn_tags__()
        tags.input_tags.allow_nan = True
        return tags

    def _more_tags(self):  # scikit-learn < 1.6
        return {"allow_nan": True}


class VertexWeights(_AllowsNaN, BaseEstimator):
    """Per-vertex weights of de-lit images, learned on a world set (:func:`vertex_weights`).

    Parameters
    ----------
    kind : {'fisher', 'inverse-within'}, default='fisher'

    Attributes
    ----------
    weights_ : (n,) ndarray
    between_, within_ : (n,) ndarray
    n_features_in_ : int
    """

    def __init__(self, *, kind="fisher"):
        self.kind = kind

    def fit(self, X, y):
        """Learn the weights on world rows ``X`` (m, n), NaN where unseen, identities ``y``."""
        self.weights_, self.between_, self.within_ = vertex_weights(X, y, kind=self.kind)
        self.n_features_in_ = len(self.weights_)
        return self

    def transform(self, X):
        """The features unchanged (the weights act in the metric)."""
        check_is_fitted(self)
        return X


class DelitWCCN(_AllowsNaN, BaseEstimator):
    """De-lit images in a world subspace, whitened by the within-identity covariance there.

    Parameters
    ----------
    min_seen : float in (0, 1], default=0.8
        Share of world images a vertex must be seen in to be kept.
    n_components : int, default=400
        Principal components of the world's standardised de-lit images (at most the world's
        images less its identities).
    shrinkage, grid, n_folds
        Of the :class:`~shbmm.recognize.learned.WCCN` in the subspace ('auto': chosen on the
        world set by leaving identities out).

    Attributes
    ----------
    vertices_ : (n,) bool ndarray
        Kept vertices.
    centre_ : (v,) float32 ndarray
        Mean standardised world image on them.
    basis_ : (v, k) float32 ndarray
        Orthonormal principal directions (randomised SVD, 4 power iterations, seed 0).
    wccn_ : WCCN
        Fitted in the subspace; ``shrinkage_`` is its λ.
    """

    def __init__(
        self, *, min_seen=0.8, n_components=400, shrinkage="auto", grid=SHRINKAGE_GRID, n_folds=5
    ):
        self.min_seen = min_seen
        self.n_components = n_components
        self.shrinkage = shrinkage
        self.grid = grid
        self.n_folds = n_folds

    def fit(self, X, y):
        """Learn on world rows ``X`` (m, n), NaN where unseen, identities ``y`` (m,)."""
        x, classes, _ = check_xy(X, y, nan=True)
        y = np.asarray(y)
        share = check_float(None, "min_seen", self.min_seen, low=0, high=1, low_open=True)
        k = check_int(None, "n_components", self.n_components, low=1)
        z = _standardise(x)
        self.vertices_ = (~np.isnan(z)).mean(0) >= share
        if self.vertices_.sum() < 2:
            fail(None, "X", f"fewer than 2 vertices seen in {share:g} of the world images")
        a = np.nan_to_num(z[:, self.vertices_])
        self.centre_ = a.mean(0, dtype=np.float64).astype(np.float32)
        k = max(1, min(k, len(a) - len(classes), a.shape[1]))
        _, _, vt = randomized_svd(a - self.centre_, k, n_iter=4, random_state=0)  # float32
        self.basis_ = np.ascontiguousarray(vt.T)
        proj = ((a - self.centre_) @ self.basis_).astype(np.float64)
        self.wccn_ = clone(WCCN(shrinkage=self.shrinkage, grid=self.grid, n_folds=self.n_folds))
        self.wccn_.fit(proj, y)
        self.shrinkage_ = self.wccn_.shrinkage_
        self.n_features_in_ = x.shape[1]
        return self

    def transform(self, X):
        """(m, k) learned features of de-lit rows ``X`` (m, n)."""
        check_is_fitted(self)
        x = np.asarray(X)
        if x.ndim != 2 or x.shape[1] != self.n_features_in_:
            fail(None, "X", f"expected (m, {self.n_features_in_}) features, got shape {x.shape}")
        a = np.nan_to_num(_standardise(x)[:, self.vertices_])
        return self.wccn_.transform(((a - self.centre_) @ self.basis_).astype(np.float64))
