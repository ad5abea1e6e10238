"""The nearest-neighbour recognizer (Sec. 4.2 of [1]_) and its named presets.

Presets
-------
A preset (:data:`RECOGNIZERS`) names a feature kind (its builder in
:mod:`shbmm.recognize.features`) and a default metric. A recognizer in results is named
``"<preset>/<metric>"``, e.g. ``"beta-nn/cosine"`` (:func:`recognizer_name`).

=====================  ==============  ============  ===========================================
name                   features        metric        what
=====================  ==============  ============  ===========================================
``beta-nn``            ``beta``        cosine        SHB parameters β, whitened (Sec. 4.2 of [1]_)
``delit-nn``           ``delit``       correlation   de-lit image per model vertex (Eq. 9 of
                                                     [1]_), probes of the gallery's pose only
``delit-nn-any-pose``  ``delit``       correlation   the same across poses, on the vertices seen
                                                     in both images
``beta-alpha-nn``      ``beta_alpha``  cosine        β and shape α, whitened
``raw-pixels``         ``raw``         correlation   input pixels (baseline)
``beta-wccn-nn``       ``beta``        cosine        β whitened by the world set's
                                                     within-identity covariance (learned)
``beta-lda-nn``        ``beta``        cosine        β in the world set's Fisher discriminants
                                                     (learned)
``delit-weighted-nn``  ``delit``       correlation   de-lit NN, per-vertex weights learned on
                                                     the world set, same pose (learned)
``delit-wccn-nn``      ``delit``       cosine        de-lit image in the world set's subspace,
                                                     WCCN-whitened, same pose (learned)
``crop-pixels``        ``crop``        correlation   pixels of the aligned crop (2-D baseline)
``histeq-pixels``      ``histeq``      correlation   histogram-equalised crop (2-D baseline)
``tan-triggs-nn``      ``tan_triggs``  correlation   Tan-Triggs-normalised crop (2-D baseline)
``sqi-nn``             ``sqi``         correlation   self-quotient image of the crop (2-D)
``lbp-chi2``           ``lbp``         chi2          u2 LBP histograms, Ahonen et al. (2-D)
``lbph``               ``lbph``        chi2          cv2.face LBPH histograms (2-D)
``eigenfaces``         ``crop``        euclidean     cv2.face Eigenfaces trained on the gallery
``eigenfaces-no3``     ``crop``        euclidean     the same without the first 3 components
``fisherfaces``        ``crop``        euclidean     cv2.face Fisherfaces trained on the world
                                                     set (learned)
=====================  ==============  ============  ===========================================

The 2-D baselines (:mod:`shbmm.recognize.baselines`) see similarity-aligned crops; the
Eigenfaces presets (``gallery_learn``) learn their subspace on each split's gallery, as Lee et
al. 2005 (Table 2) did.

The learned presets (``learn`` set) are fitted on a protocol's ``[world]`` identities only
(:mod:`shbmm.recognize.learned`); ``unlearned`` names the paper's preset they build on.

References
----------
.. [1] L. Zhang, S. Wang, D. Samaras, "Face Synthesis and Recognition from a Single Image under
   Arbitrary Unknown Lighting using a Spherical Harmonic Basis Morphable Model", CVPR 2005.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np
from sklearn.base import BaseEstimator, ClassifierMixin
from sklearn.utils.multiclass import check_classification_targets
from sklearn.utils.validation import check_is_fitted, column_or_1d

from shbmm._util.validation import check_choice, check_int, check_str, fail
from shbmm.recognize.features import METRICS, pairwise_distances

try:
    from sklearn.utils.validation import validate_data
except ImportError:  # scikit-learn < 1.6

    def validate_data(estimator, *args, ensure_all_finite=True, **kwargs):
        return estimator._validate_data(*args, force_all_finite=ensure_all_finite, **kwargs)


__all__ = [
    "RECOGNIZERS",
    "NearestNeighborRecognizer",
    "RecognizerSpec",
    "make_recognizer",
    "recognizer_name",
]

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
        return {"metric": self.metric, "scale": scale, "weights": self.weights,
                "min_overlap": self.min_overlap}  # fmt: skip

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


@dataclass(frozen=True)
class RecognizerSpec:
    """A named recognizer preset.

    Attributes
    ----------
    features : {'beta', 'delit', 'beta_alpha', 'raw'} or a kind of ``baselines.CROP_KINDS``
        Feature kind; built by :func:`~shbmm.recognize.features.beta_features`,
        ``delit_features``, ``beta_alpha_features``, ``raw_pixel_features`` of that module, or
        :func:`~shbmm.recognize.baselines.baseline_features`.
    metric : str
        Default metric (one of :data:`~shbmm.recognize.features.METRICS`).
    description : str
    same_pose : bool
        Compare a gallery only with probes of its own pose (the paper's de-lit NN); False
        compares across poses.
    learn : str or None
        A learner of :data:`shbmm.recognize.learned.LEARNERS`, fitted on a world set (with
        ``same_pose``, on the world images of the gallery's pose); None for the paper's.
    unlearned : str or None
        The preset this one learns on top of: with its default metric, the McNemar reference;
        its published numbers are the paper column.
    gallery_learn : str or None
        A learner of :data:`shbmm.recognize.learned.LEARNERS` fitted on each split's gallery
        (no world set), e.g. Eigenfaces; None for the others.
    """

    features: str
    metric: str
    description: str = ""
    same_pose: bool = False
    learn: str | None = None
    unlearned: str | None = None
    gallery_learn: str | None = None

    @property
    def whitened(self) -> bool:
        """Whether the features are already divided by their PCA SDs (β, α), so that
        ``metric='mahalanobis'`` is Euclidean on them (``scale`` of ones)."""
        return self.features in ("beta", "beta_alpha")


RECOGNIZERS = MappingProxyType({
    "beta-nn": RecognizerSpec("beta", "cosine", "nearest neighbour on whitened SHB parameters β"),
    "delit-nn": RecognizerSpec(
        "delit", "correlation", "nearest neighbour on de-lit vertices, same pose", same_pose=True
    ),
    "delit-nn-any-pose": RecognizerSpec(
        "delit", "correlation", "de-lit NN across poses, on the vertices seen in both images"
    ),
    "beta-alpha-nn": RecognizerSpec("beta_alpha", "cosine", "nearest neighbour on whitened β, α"),
    "raw-pixels": RecognizerSpec("raw", "correlation", "nearest neighbour on raw pixels"),
    "beta-wccn-nn": RecognizerSpec("beta", "cosine", "β whitened by the within-identity "
                                   "covariance of a world set (WCCN)", learn="wccn",
                                   unlearned="beta-nn"),
    "beta-lda-nn": RecognizerSpec("beta", "cosine", "β in the Fisher discriminants of a world "
                                  "set (LDA)", learn="lda", unlearned="beta-nn"),
    "delit-weighted-nn": RecognizerSpec("delit", "correlation", "de-lit NN, per-vertex weights "
                                        "from a world set, same pose", same_pose=True,
                                        learn="vertex-weights", unlearned="delit-nn"),
    "delit-wccn-nn": RecognizerSpec("delit", "cosine", "de-lit image in a world set's principal "
                                    "subspace, whitened by its within-identity covariance, same "
                                    "pose", same_pose=True, learn="delit-wccn",
                                    unlearned="delit-nn"),
    "crop-pixels": RecognizerSpec("crop", "correlation", "nearest neighbour on the pixels of "
                                  "the similarity-aligned crop"),
    "histeq-pixels": RecognizerSpec("histeq", "correlation", "histogram-equalised aligned crop"),
    "tan-triggs-nn": RecognizerSpec("tan_triggs", "correlation", "Tan-Triggs-normalised crop"),
    "sqi-nn": RecognizerSpec("sqi", "correlation", "multi-scale self-quotient image of the crop"),
    "lbp-chi2": RecognizerSpec("lbp", "chi2", "u2 LBP histograms of the crop (Ahonen et al.)"),
    "lbph": RecognizerSpec("lbph", "chi2", "cv2.face LBPH histograms of the crop"),
    "eigenfaces": RecognizerSpec("crop", "euclidean", "cv2.face Eigenfaces of the crop, "
                                 "trained on the gallery", gallery_learn="cv2-eigen"),
    "eigenfaces-no3": RecognizerSpec("crop", "euclidean", "Eigenfaces without the first 3 "
                                     "components", gallery_learn="cv2-eigen-no3"),
    "fisherfaces": RecognizerSpec("crop", "euclidean", "cv2.face Fisherfaces of the crop, "
                                  "trained on a world set", learn="cv2-fisher"),
})  # fmt: skip
"""Presets by name: :class:`RecognizerSpec` (feature kind, default metric, same pose only)."""


def _split(name, metric):
    check_str(None, "name", name, what="a recognizer name")
    base, _, suffix = name.partition("/")
    if base not in RECOGNIZERS:
        fail(None, "name", f"unknown recognizer {name!r}", sorted(RECOGNIZERS))
    if suffix and metric is not None and suffix != metric:
        fail(None, "metric", f"recognizer {name!r} names metric {suffix!r} but metric={metric!r}")
    metric = metric or suffix or RECOGNIZERS[base].metric
    return base, check_choice(None, "metric", metric, METRICS)


def recognizer_name(name, metric=None):
    """Name of a preset in results, ``"<preset>/<metric>"``.

    Parameters
    ----------
    name : str
        A key of :data:`RECOGNIZERS`, optionally already with ``/<metric>``.
    metric : str, optional
        Defaults to the preset's.

    Returns
    -------
    str

    Examples
    --------
    >>> recognizer_name("beta-nn")
    'beta-nn/cosine'
    """
    return "/".join(_split(name, metric))


def make_recognizer(name, metric=None, **params):
    """A :class:`NearestNeighborRecognizer` for a preset (a learned preset: a
    :class:`~shbmm.recognize.learned.WorldRecognizer`, to ``learn`` on a world set first).

    Parameters
    ----------
    name : str
        A key of :data:`RECOGNIZERS`, or ``"<preset>/<metric>"``.
    metric : str, optional
        Overrides the preset's default metric.
    **params
        Other :class:`NearestNeighborRecognizer` parameters (``scale``, ``weights``,
        ``min_overlap``).

    Returns
    -------
    NearestNeighborRecognizer
        Unfitted. Build its features with the builder of ``RECOGNIZERS[name].features``.

    Examples
    --------
    >>> make_recognizer("delit-nn", min_overlap=50)
    NearestNeighborRecognizer(metric='correlation', min_overlap=50)
    """
    base, metric = _split(name, metric)
    learn = RECOGNIZERS[base].learn or RECOGNIZERS[base].gallery_learn
    if learn is not None:
        from shbmm.recognize.learned import WorldRecognizer, make_learner

        return WorldRecognizer(make_learner(learn), metric=metric, **params)
    return NearestNeighborRecognizer(metric=metric, **params)
