"""Metrics learned on a world set of other identities (Bob's ``train_world``), never on the test.

The paper's recognizers compare β whitened by the model's prior and de-lit images with every
vertex equal [1]_. Much of what is left of a face's variation across lightings and poses is the
same for every person, so it can be measured on *other* people and divided out:

- :class:`WCCN`: within-class covariance normalisation [2]_. β is whitened by the pooled
  within-identity covariance ``S_w`` of the world set, shrunk toward its mean eigenvalue,
  ``S = (1 - λ) S_w + λ (tr S_w / d) I``, then compared by cosine.
- :class:`LDAProjection`: Fisher's linear discriminants of β [3]_, the generalised eigenvectors
  of the between-identity scatter against the same shrunk ``S``, at most ``C - 1`` of them.
- the de-lit learners (per-vertex weights, de-lit WCCN) are in :mod:`shbmm.recognize.learned_delit`.
- :class:`WorldRecognizer`: a learner fitted on the world set, then a nearest-neighbour
  recognizer on its features (:class:`~shbmm.recognize.neighbors.NearestNeighborRecognizer`).

Conventions
-----------
- Learners follow scikit-learn: parameters in ``__init__``, ``fit(X_world, y_world)`` returns
  ``self``, learned state ends in ``_``. What they learn is a function of the world rows only.
- ``shrinkage='auto'`` chooses λ from :data:`SHRINKAGE_GRID` on the world set by leaving
  identities out (:func:`choose_shrinkage`): identities are dealt to ``n_folds`` folds in sorted
  order; for each fold the transform is learned on the others and scored on the held-out
  identities by the area under the ROC curve of cosine distances, same identity against
  different identities (:func:`identity_auc`); the λ of the best mean AUC wins (ties: the larger).

References
----------
.. [1] L. Zhang, S. Wang, D. Samaras, "Face Synthesis and Recognition from a Single Image under
   Arbitrary Unknown Lighting using a Spherical Harmonic Basis Morphable Model", CVPR 2005.
.. [2] A. O. Hatch, S. Kajarekar, A. Stolcke, "Within-class covariance normalization for
   SVM-based speaker recognition", Interspeech 2006.
.. [3] P. N. Belhumeur, J. P. Hespanha, D. J. Kriegman, "Eigenfaces vs. Fisherfaces:
   recognition using class specific linear projection", IEEE TPAMI 19(7), 1997.
   :doi:`10.1109/34.598228`
"""

from __future__ import annotations

import numpy as np
from sklearn.base import BaseEstimator, ClassifierMixin, TransformerMixin, clone
from sklearn.utils.multiclass import check_classification_targets
from sklearn.utils.validation import check_is_fitted

from shbmm._util.validation import check_choice, check_float, check_int, fail
from shbmm.recognize.features import pairwise_distances
from shbmm.recognize.neighbors import NearestNeighborRecognizer, validate_data

__all__ = [
    "LEARNERS",
    "SHRINKAGE_GRID",
    "WCCN",
    "LDAProjection",
    "WorldRecognizer",
    "choose_shrinkage",
    "identity_auc",
    "lda_transform",
    "make_learner",
    "wccn_transform",
    "within_class_scatter",
]

#: Shrinkage values ``'auto'`` chooses from (0: the plain within-identity covariance).
SHRINKAGE_GRID = (0.0, 0.01, 0.03, 0.1, 0.3, 1.0)
_EIG_FLOOR = 1e-10  # relative: eigenvalues of S below this times the largest are raised to it


def check_xy(X, y, *, nan: bool = False, min_classes: int = 2):
    """(m, d) float array and (m,) labels, at least ``min_classes`` identities."""
    x = np.asarray(X)
    x = x if x.dtype == np.float32 else np.asarray(X, dtype=np.float64)
    if x.ndim != 2 or not x.size:
        fail(None, "X", f"expected a non-empty 2-D (images, features) array, got shape {x.shape}")
    if np.isinf(x).any() or (not nan and np.isnan(x).any()):
        fail(None, "X", "contains ±inf" + ("" if nan else " or NaN"))
    y = np.asarray(y)
    if y.shape != (len(x),):
        fail(None, "y", f"expected {len(x)} labels (one per row of X), got shape {y.shape}")
    classes, inv = np.unique(y, return_inverse=True)
    if len(classes) < min_classes:
        fail(None, "y", f"expected at least {min_classes} identities, got {len(classes)}")
    return x, classes, inv


def within_class_scatter(X, y):
    """Grand mean and pooled within-class covariance of labelled rows.

    Parameters
    ----------
    X : (m, d) array_like
    y : (m,) array_like
        Identity of each row; at least 2 identities and more rows than identities.

    Returns
    -------
    mean : (d,) ndarray
        Mean of all rows.
    s_w : (d, d) ndarray
        ``Σ_i (x_i − μ_{y_i})(x_i − μ_{y_i})ᵀ / (m − C)``, C the number of identities.
    means : (C, d) ndarray
        Class means, classes sorted.
    """
    x, classes, inv = check_xy(X, y)
    if len(x) <= len(classes):
        fail(None, "X", f"expected more rows than identities ({len(classes)}), got {len(x)}")
    x = x.astype(np.float64)
    counts = np.bincount(inv, minlength=len(classes)).astype(float)
    onehot = np.zeros((len(classes), len(x)))
    onehot[inv, np.arange(len(x))] = 1
    means = onehot @ x / counts[:, None]
    r = x - means[inv]
    return x.mean(0), r.T @ r / (len(x) - len(classes)), means


def _transforms(kind: str, X, y, grid, n_components=None) -> list[tuple]:
    """``(mean, w)`` of :func:`wccn_transform` / :func:`lda_transform` for every λ of ``grid``
    from one eigen-decomposition of ``S_w``: ``S(λ) = (1 − λ) S_w + λ (tr S_w / d) I`` has
    the eigenvectors of ``S_w`` and the eigenvalues ``(1 − λ) e + λ mean(e)``."""
    mean, s_w, means = within_class_scatter(X, y)
    e, v = np.linalg.eigh(s_w)
    e = np.maximum(e, 0)
    if kind == "lda":
        _, _, inv = check_xy(X, y)
        counts = np.bincount(inv).astype(float)
        c = means - mean
        s_b = (c * (counts / counts.sum())[:, None]).T @ c
        most = min(len(means) - 1, len(mean))
        k = check_int(None, "n_components", n_components, low=1, high=most, none=True) or most
    out = []
    for lam in grid:
        ev = (1 - lam) * e + lam * e.mean()
        ev = np.maximum(ev, _EIG_FLOOR * max(ev.max(), np.finfo(float).tiny))
        half = v / np.sqrt(ev)  # S^{-1/2} = half @ vᵀ
        if kind == "wccn":
            out.append((mean, half @ v.T))
        else:  # S_b w = λ S w with wᵀ S w = I: eigenvectors of the whitened S_b
            _, u = np.linalg.eigh(half.T @ s_b @ half)
            out.append((mean, half @ u[:, ::-1][:, :k]))
    return out


def wccn_transform(X, y, *, shrinkage: float = 0.0):
    """Within-class covariance normalisation: ``x ↦ S^{-1/2} (x − mean)`` [2]_.

    Parameters
    ----------
    X : (m, d) array_like
        World features (e.g. whitened β).
    y : (m,) array_like
        World identities.
    shrinkage : float in [0, 1]
        λ of ``S = (1 − λ) S_w + λ (tr S_w / d) I``.

    Returns
    -------
    mean : (d,) ndarray
    w : (d, d) ndarray
        Symmetric ``S^{-1/2}`` (eigenvalues below 1e-10 of the largest raised to it), so
        ``w S w = I``; features are ``(x − mean) @ w``.
    """
    shrinkage = check_float(None, "shrinkage", shrinkage, low=0, high=1)
    return _transforms("wccn", X, y, [shrinkage])[0]


def lda_transform(X, y, *, shrinkage: float = 0.0, n_components: int | None = None):
    """Fisher's linear discriminants against the shrunk within-class covariance [3]_.

    Parameters
    ----------
    X : (m, d) array_like
    y : (m,) array_like
    shrinkage : float in [0, 1]
        As in :func:`wccn_transform`.
    n_components : int, optional
        At most ``min(C − 1, d)`` (the default).

    Returns
    -------
    mean : (d,) ndarray
    w : (d, k) ndarray
        Columns solve ``S_b w = λ S w`` by decreasing λ, scaled so that ``wᵀ S w = I``
        (``S_b``: scatter of the class means about the grand mean, weighted by class size over
        ``m``); features are ``(x − mean) @ w``.
    """
    shrinkage = check_float(None, "shrinkage", shrinkage, low=0, high=1)
    return _transforms("lda", X, y, [shrinkage], n_components)[0]


def identity_auc(X, y, *, metric: str = "cosine") -> float:
    """Area under the ROC curve of distances: different identities against the same identity.

    Parameters
    ----------
    X : (m, d) array_like
    y : (m,) array_like
        At least 2 identities, one with 2 or more rows.
    metric : str
        Of :func:`~shbmm.recognize.features.pairwise_distances`.

    Returns
    -------
    float
        P(d(different) > d(same)) + ½ P(equal) over all pairs of distinct rows; 1 is perfect.
        Pairs without a distance (zero vectors under cosine) count as ties.
    """
    x, _classes, inv = check_xy(X, y)
    dist = pairwise_distances(x, x, metric=metric)
    iu = np.triu_indices(len(x), 1)
    same = (inv[:, None] == inv[None, :])[iu]
    if not same.any():
        fail(None, "y", "expected an identity with at least 2 rows")
    d = np.nan_to_num(dist[iu], nan=np.nanmax(dist[iu]) if np.isfinite(dist[iu]).any() else 0)
    return _pairs_auc(d[same], d[~same])


def _pairs_auc(same: np.ndarray, diff: np.ndarray) -> float:
    """Mann-Whitney AUC of ``diff`` above ``same`` (ties count half), by one sort of the few
    same-identity distances and a binary search of the many others: the same rational number
    as ranking all pairs, in integer counts."""
    s = np.sort(same)
    n = len(s)
    lo = np.searchsorted(s, diff, "left")  # same-identity distances strictly below each
    at = s[np.minimum(lo, n - 1)] == diff
    ties = int((np.searchsorted(s, diff[at], "right") - lo[at]).sum()) if at.any() else 0
    return float((int(lo.sum()) + 0.5 * ties) / (n * len(diff)))


def choose_shrinkage(X, y, kind: str = "wccn", *, grid=SHRINKAGE_GRID, n_folds: int = 5):
    """λ of ``transform`` chosen on labelled rows by leaving identities out.

    Parameters
    ----------
    X : (m, d) array_like
    y : (m,) array_like
        At least 4 identities (2 to learn, 2 to score, per fold).
    kind : {'wccn', 'lda'}
        The transform: :func:`wccn_transform` or :func:`lda_transform`.
    grid : sequence of float
        Candidates in [0, 1].
    n_folds : int
        Folds of identities; at most ``C // 2`` are used.

    Returns
    -------
    shrinkage : float
        The candidate with the best mean :func:`identity_auc` over the folds (ties: larger λ).
    scores : (len(grid),) ndarray
        Mean held-out AUC of each candidate.
    """
    x, classes, inv = check_xy(X, y, min_classes=4)
    check_choice(None, "kind", kind, ["wccn", "lda"])
    y = np.asarray(y)
    grid = [check_float(None, f"grid[{i}]", g, low=0, high=1) for i, g in enumerate(grid)]
    if not grid:
        fail(None, "grid", "expected at least one shrinkage value")
    k = min(check_int(None, "n_folds", n_folds, low=2), len(classes) // 2)
    fold = inv % k  # identities in sorted order, dealt round-robin
    scores = np.zeros(len(grid))
    for f in range(k):
        held = fold == f
        for j, (mean, w) in enumerate(_transforms(kind, x[~held], y[~held], grid)):
            scores[j] += identity_auc((x[held] - mean) @ w, y[held]) / k
    best = np.flatnonzero(scores >= scores.max() - 1e-12)
    return float(max(grid[i] for i in best)), scores


class _Linear(TransformerMixin, BaseEstimator):
    """Shared fit/transform of :class:`WCCN` and :class:`LDAProjection`."""

    _kind = "wccn"

    def fit(self, X, y):
        """Learn the transform on world rows ``X`` (m, d) of identities ``y`` (m,)."""
        x, _, _ = check_xy(X, y)
        y = np.asarray(y)
        if isinstance(self.shrinkage, str):
            check_choice(None, "shrinkage", self.shrinkage, ["auto"])
            self.shrinkage_, self.scores_ = choose_shrinkage(
                x, y, self._kind, grid=self.grid, n_folds=self.n_folds
            )
        else:
            self.shrinkage_ = check_float(None, "shrinkage", self.shrinkage, low=0, high=1)
            self.scores_ = None
        self.mean_, self.components_ = _transforms(self._kind, x, y, [self.shrinkage_])[0]
        self.n_features_in_ = x.shape[1]
        return self

    def transform(self, X):
        """(m, k) learned features ``(X − mean_) @ components_``."""
        check_is_fitted(self)
        x = np.asarray(X, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != self.n_features_in_:
            fail(None, "X", f"expected (m, {self.n_features_in_}) features, got shape {x.shape}")
        return (x - self.mean_) @ self.components_


class WCCN(_Linear):
    """Within-class covariance normalisation of β, learned on a world set (:func:`wccn_transform`).

    Parameters
    ----------
    shrinkage : float in [0, 1] or 'auto', default='auto'
        'auto': chosen on the world set by :func:`choose_shrinkage`.
    grid : sequence of float, default=SHRINKAGE_GRID
    n_folds : int, default=5

    Attributes
    ----------
    mean_ : (d,) ndarray
    components_ : (d, d) ndarray
        ``S^{-1/2}``.
    shrinkage_ : float
    scores_ : (len(grid),) ndarray or None
        Held-out AUC per candidate ('auto' only).
    """

    def __init__(self, *, shrinkage="auto", grid=SHRINKAGE_GRID, n_folds=5):
        self.shrinkage = shrinkage
        self.grid = grid
        self.n_folds = n_folds


class LDAProjection(_Linear):
    """Fisher's linear discriminants of β, learned on a world set (:func:`lda_transform`).

    Parameters
    ----------
    shrinkage, grid, n_folds
        As :class:`WCCN`.

    Attributes
    ----------
    mean_ : (d,) ndarray
    components_ : (d, k) ndarray
        k = min(C − 1, d) discriminant directions.
    shrinkage_ : float
    scores_ : ndarray or None
    """

    _kind = "lda"

    def __init__(self, *, shrinkage="auto", grid=SHRINKAGE_GRID, n_folds=5):
        self.shrinkage = shrinkage
        self.grid = grid
        self.n_folds = n_folds


#: Learners by the name a preset's ``learn`` gives: ``module:class`` (the de-lit ones live in
#: :mod:`shbmm.recognize.learned_delit`).
LEARNERS = {
    "wccn": "learned:WCCN",
    "lda": "learned:LDAProjection",
    "vertex-weights": "learned_delit:VertexWeights",
    "delit-wccn": "learned_delit:DelitWCCN",
    "cv2-eigen": "opencv_face:Eigenfaces",
    "cv2-eigen-no3": "opencv_face:EigenfacesWithoutFirst3",
    "cv2-fisher": "opencv_face:Fisherfaces",
}


def make_learner(kind: str, **params):
    """An unfitted learner of :data:`LEARNERS` (``'wccn'``, ``'lda'``, ``'vertex-weights'``,
    ``'delit-wccn'``)."""
    import importlib

    module, _, cls = LEARNERS[check_choice(None, "learn", kind, list(LEARNERS))].partition(":")
    return getattr(importlib.import_module(f"shbmm.recognize.{module}"), cls)(**params)


class WorldRecognizer(ClassifierMixin, TransformerMixin, BaseEstimator):
    """A learner fitted on a world set, then nearest neighbour on its features.

    Parameters
    ----------
    learner : estimator
        Of :data:`LEARNERS` (unfitted; cloned).
    metric : str, default='cosine'
    min_overlap : int, default=1

    Attributes
    ----------
    learner_ : estimator
        Fitted by :meth:`learn` on the world set only.
    nn_ : NearestNeighborRecognizer
        Fitted by :meth:`fit` on the gallery's learned features.
    classes_ : ndarray

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> world = rng.normal(size=(40, 3)) + np.repeat(rng.normal(size=(8, 3)), 5, 0)
    >>> rec = WorldRecognizer(WCCN(shrinkage=0.1)).learn(world, np.repeat(np.arange(8), 5))
    >>> rec.fit([[1.0, 0, 0], [0, 1.0, 0]], ["a", "b"]).predict([[2.0, 0.1, 0]]).tolist()
    ['a']
    """

    def __init__(self, learner, *, metric="cosine", min_overlap=1):
        self.learner = learner
        self.metric = metric
        self.min_overlap = min_overlap

    def _allow_nan(self) -> bool:
        """Whether the learner takes NaN features (the de-lit ones: unseen vertices)."""
        tags = getattr(self.learner, "__sklearn_tags__", None)
        if tags is not None:
            return bool(tags().input_tags.allow_nan)
        return bool(getattr(self.learner, "_more_tags", dict)().get("allow_nan", False))

    def __sklearn_tags__(self):
        tags = super().__sklearn_tags__()
        tags.input_tags.allow_nan = self._allow_nan()
        return tags

    def _more_tags(self):  # scikit-learn < 1.6
        return {"allow_nan": self._allow_nan()}

    def learn(self, X_world, y_world):
        """Fit the learner on the world set ``X_world`` (m, d), identities ``y_world``."""
        self.learner_ = clone(self.learner).fit(X_world, y_world)
        self.world_ = True
        self._features_from(X_world)
        return self

    def _features_from(self, X) -> None:
        """``n_features_in_`` from feature rows (m, d); none from images (m, h, w), which a
        cv2 learner also takes flattened, so no count is checked for them."""
        if np.ndim(X) == 2:
            self.n_features_in_ = np.shape(X)[1]
        elif hasattr(self, "n_features_in_"):
            del self.n_features_in_

    def transform(self, X):
        """Learned features of rows ``X``."""
        if not hasattr(self, "learner_"):
            fail(None, "learner", "not learned yet: call learn(X_world, y_world) first")
        finite = "allow-nan" if self._allow_nan() else True
        X = validate_data(self, X, reset=False, ensure_all_finite=finite, allow_nd=True)
        return self.learner_.transform(X)

    def nn_params(self) -> dict:
        """Keywords of the nearest-neighbour recognizer on the learned features."""
        w = getattr(self.learner_, "weights_", None)
        return {"metric": self.metric, "min_overlap": self.min_overlap} | (
            {"weights": w} if w is not None else {}
        )

    def fit(self, X, y):
        """Store the gallery ``X`` (g, d) of subjects ``y`` in learned features; without a
        :meth:`learn` before, the learner is fitted on the gallery itself (what a plain
        scikit-learn Pipeline or ``check_estimator`` does: no world set there)."""
        if not getattr(self, "world_", False):
            finite = "allow-nan" if self._allow_nan() else True
            X, y = validate_data(
                self, X, y, ensure_min_samples=2, ensure_all_finite=finite, allow_nd=True
            )
            self._features_from(X)
            check_classification_targets(y)
            if len(np.unique(y)) < 2:
                fail(None, "y", "expected 2 classes or more to learn from (no world set given)")
            self.learner_ = clone(self.learner).fit(X, y)
        x = self.transform(X)
        self.nn_ = NearestNeighborRecognizer(**self.nn_params()).fit(x, y)
        self.classes_ = self.nn_.classes_
        return self

    def decision_distances(self, X):
        """(p, g) distances of probes ``X`` to the gallery images."""
        check_is_fitted(self, "nn_")
        return self.nn_.decision_distances(self.transform(X))

    def predict(self, X):
        """Subject of the nearest gallery image of each probe."""
        check_is_fitted(self, "nn_")
        return self.nn_.predict(self.transform(X))
