"""The nearest-neighbour recognizer (Sec. 4.2 of [1]_), NaN-aware: its named presets are in
:mod:`shbmm.recognize.presets`.

References
----------
.. [1] L. Zhang, S. Wang, D. Samaras, "Face Synthesis and Recognition from a Single Image under
   Arbitrary Unknown Lighting using a Spherical Harmonic Basis Morphable Model", CVPR 2005.
"""

from __future__ import annotations

import warnings

import numpy as np
from sklearn.base import BaseEstimator, ClassifierMixin
from sklearn.utils.multiclass import check_classification_targets
from sklearn.utils.validation import check_is_fitted, column_or_1d

from shbmm._util.validation import check_int, fail
from shbmm.recognize.features import pairwise_distances

try:
    from sklearn.utils.validation import validate_data
except ImportError:  # scikit-learn < 1.6

    def validate_data(estimator, *args, ensure_all_finite=True, **kwargs):
        return estimator._validate_data(*args, force_all_finite=ensure_all_finite, **kwargs)


__all__ = ["NearestNeighborRecognizer"]

_CHECK = dict(ensure_all_finite="allow-nan", dtype=[np.float64, np.float32])


def _gallery_sd(x: np.ndarray) -> np.ndarray:
    """(d,) per-feature SD over the rows' finite values; 1 where zero or undefined."""
    n = (~np.isnan(x)).sum(0)
    mean = np.nansum(x, 0) / np.maximum(n, 1)
    sd = np.sqrt(np.nansum((x - mean) ** 2, 0) / np.maximum(n, 1))
    return np.where(sd > 0, sd, 1.0)


class NearestNeighborRecognizer(ClassifierMixin, BaseEstimator):
    """Identify probes by their nearest gallery image under a NaN-aware metric (Sec. 4.2 of [1]_).

    A subject's distance to a probe is the smallest distance over that subject's gallery images;
    the probe is assigned the nearest subject.

    Parameters
    ----------
    metric : str, default='cosine'
        One of :data:`METRICS`; see :func:`pairwise_distances`.
    scale : (d,) array_like, optional
        Per-feature SDs for ``metric='mahalanobis'``. If None with that metric, the gallery's
        per-feature SD is used (1 where it is zero or undefined).
    weights : (d,) array_like, optional
        Per-feature weights, see :func:`pairwise_distances`.
    min_overlap : int, default=1
        Fewest shared finite features for a probe/gallery pair to be comparable.

    Attributes
    ----------
    gallery_ : (g, d) ndarray
        Gallery features (NaN where missing).
    labels_ : (g,) ndarray
        Subject of each gallery image.
    classes_ : (c,) ndarray
        Sorted distinct subjects.
    scale_ : (d,) ndarray or None
        Scale used by ``metric='mahalanobis'`` (None otherwise).
    n_features_in_ : int

    See Also
    --------
    sklearn.neighbors.KNeighborsClassifier : the same without NaN-aware metrics.

    Examples
    --------
    >>> rec = NearestNeighborRecognizer().fit([[1.0, 0.0], [0.0, 1.0]], ["a", "b"])
    >>> rec.predict([[2.0, 0.1], [np.nan, 3.0]]).tolist()
    ['a', 'b']
    """

    def __init__(self, *, metric="cosine", scale=None, weights=None, min_overlap=1):
        self.metric = metric
        self.scale = scale
        self.weights = weights
        self.min_overlap = min_overlap

    def __sklearn_tags__(self):
        tags = super().__sklearn_tags__()
        tags.input_tags.allow_nan = True
        tags.input_tags.positive_only = self.metric == "chi2"
        return tags

    def _more_tags(self):  # scikit-learn < 1.6
        return {"allow_nan": True, "requires_positive_X": self.metric == "chi2"}

    def fit(self, X, y):
        """Store the gallery.

        Parameters
        ----------
        X : (g, d) array_like
            Gallery features, NaN where missing.
        y : (g,) array_like
            Subject of each gallery image.

        Returns
        -------
        self : NearestNeighborRecognizer
        """
        X, y = validate_data(self, X, y, **_CHECK)
        with warnings.catch_warnings():
            # one gallery image per subject is the normal case in face identification, not a
            # sign of a regression target
            warnings.filterwarnings("ignore", message="The number of unique classes is greater")
            check_classification_targets(y)
        y = column_or_1d(y, warn=True)
        self.classes_, self._class_of = np.unique(y, return_inverse=True)
        self.labels_ = y
        self.gallery_ = X
        self.scale_ = None
        if self.metric == "mahalanobis":
            self.scale_ = _gallery_sd(X) if self.scale is None else np.asarray(self.scale, float)
        pairwise_distances(X[:0], X, **self._metric_params())  # validates metric & co. now
        return self

    def _metric_params(self) -> dict:
        scale = self.scale_ if self.metric == "mahalanobis" else self.scale
        return {
            "metric": self.metric,
            "scale": scale,
            "weights": self.weights,
            "min_overlap": self.min_overlap,
        }

    def decision_distances(self, X):
        """Distances of each probe to each gallery image.

        Parameters
        ----------
        X : (p, d) array_like
            Probe features, NaN where missing.

        Returns
        -------
        (p, g) ndarray
            NaN where a pair shares fewer than ``min_overlap`` features.
        """
        check_is_fitted(self)
        X = validate_data(self, X, reset=False, **_CHECK)
        return pairwise_distances(X, self.gallery_, **self._metric_params())

    def subject_distances(self, X):
        """Distance of each probe to each subject (min over the subject's gallery images).

        Parameters
        ----------
        X : (p, d) array_like

        Returns
        -------
        (p, c) ndarray
            Columns follow ``classes_``; NaN where no image of the subject is comparable.
        """
        dist = self.decision_distances(X)
        order = np.argsort(self._class_of, kind="stable")
        starts = np.searchsorted(self._class_of[order], np.arange(len(self.classes_)))
        best = np.minimum.reduceat(np.where(np.isnan(dist), np.inf, dist)[:, order], starts, axis=1)
        return np.where(np.isinf(best), np.nan, best)

    def kneighbors(self, X, n_neighbors=1):
        """Nearest gallery images of each probe, nearest first, NaN distances last.

        Parameters
        ----------
        X : (p, d) array_like
        n_neighbors : int, default=1
            At most the gallery size.

        Returns
        -------
        dist : (p, n_neighbors) ndarray
        idx : (p, n_neighbors) ndarray of int
            Rows of ``gallery_``; equal distances keep gallery order.
        """
        check_is_fitted(self)
        check_int(None, "n_neighbors", n_neighbors, low=1, high=len(self.gallery_))
        dist = self.decision_distances(X)
        idx = np.argsort(dist, axis=1, kind="stable")[:, :n_neighbors]  # numpy sorts NaN last
        return np.take_along_axis(dist, idx, axis=1), idx

    def predict(self, X):
        """Subject of the nearest gallery image.

        Parameters
        ----------
        X : (p, d) array_like

        Returns
        -------
        (p,) ndarray
            Labels from ``classes_``; equal distances go to the first subject in ``classes_``.

        Raises
        ------
        ValueError
            If a probe has no distance to any gallery image (overlaps below ``min_overlap``, or
            a zero / constant vector under cosine / correlation). :meth:`score` counts such a
            probe as a miss; :meth:`kneighbors` returns its NaN distances.
        """
        dist = self.subject_distances(X)
        lost = np.flatnonzero(np.isnan(dist).all(1))
        if lost.size:
            why = f"< min_overlap={self.min_overlap} shared features or zero norm/variance"
            fail(None, "X", f"probes {lost[:10].tolist()} have no distance to any image ({why})")
        return self.classes_[np.argmin(np.where(np.isnan(dist), np.inf, dist), axis=1)]

    def score(self, X, y, sample_weight=None):
        """Rank-1 accuracy; a tie with another subject, or no comparable image, is a miss.

        Parameters
        ----------
        X : (p, d) array_like
        y : (p,) array_like
            True subjects; each must be in ``classes_``.
        sample_weight : (p,) array_like, optional

        Returns
        -------
        float
        """
        dist = self.subject_distances(X)
        y = column_or_1d(y)
        known = np.isin(y, self.classes_)
        if not known.all():
            fail(None, "y", f"subjects not in the gallery: {np.unique(y[~known])[:10]}")
        col = np.searchsorted(self.classes_, y)
        rows = np.arange(len(y))
        true = dist[rows, col]
        other = np.where(np.isnan(dist), np.inf, dist)
        other[rows, col] = np.inf
        hit = np.isfinite(true) & (true < other.min(1, initial=np.inf))
        return float(np.average(hit, weights=sample_weight))
