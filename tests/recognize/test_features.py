"""Tests of shbmm.recognize: distances against scipy / hand references, recognizers on truth."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import sklearn
from scipy.spatial.distance import cdist
from sklearn.exceptions import NotFittedError
from sklearn.metrics.pairwise import additive_chi2_kernel, nan_euclidean_distances
from sklearn.utils.estimator_checks import parametrize_with_checks

from shbmm.recognize import (
    METRICS,
    NearestNeighborRecognizer,
    beta_alpha_features,
    beta_features,
    delit_features,
    make_recognizer,
    pairwise_distances,
    raw_pixel_features,
)

SUM_METRICS = ("euclidean", "mahalanobis", "cityblock", "chi2")


def _chi2(x, y, w):
    """Hand formula: Σ_k w_k (x_k − y_k)² / (x_k + y_k), terms with x_k + y_k = 0 dropped."""
    out = 0.0
    for xk, yk, wk in zip(x, y, w, strict=True):
        if xk + yk > 0:
            out += wk * (xk - yk) ** 2 / (xk + yk)
    return out


def _reference(x, y, metric, scale, w):
    """One pair by scipy (or the χ² formula), on complete vectors."""
    if metric == "chi2":
        return _chi2(x, y, w)
    if metric == "mahalanobis":
        x, y, metric = x / scale, y / scale, "euclidean"
    return cdist(x[None], y[None], metric, w=w)[0, 0]


@pytest.fixture
def data():
    rng = np.random.default_rng(0)
    return SimpleNamespace(
        x=rng.uniform(0.1, 2, (7, 12)),
        y=rng.uniform(0.1, 2, (9, 12)),
        scale=rng.uniform(0.5, 3, 12),
        w=rng.uniform(0.2, 2, 12),
    )


@pytest.mark.parametrize("weighted", [False, True])
@pytest.mark.parametrize("metric", ["euclidean", "cosine", "correlation", "cityblock"])
def test_matches_cdist(data, metric, weighted):
    w = data.w if weighted else None
    got = pairwise_distances(data.x, data.y, metric=metric, weights=w)
    np.testing.assert_allclose(got, cdist(data.x, data.y, metric, w=w), rtol=1e-10, atol=1e-12)


def test_mahalanobis_matches_cdist(data):
    got = pairwise_distances(data.x, data.y, metric="mahalanobis", scale=data.scale)
    vi = np.diag(1 / data.scale**2)
    np.testing.assert_allclose(got, cdist(data.x, data.y, "mahalanobis", VI=vi), rtol=1e-10)
    np.testing.assert_allclose(
        got, cdist(data.x, data.y, "seuclidean", V=data.scale**2), rtol=1e-10
    )


def test_chi2_matches_hand_formula_and_sklearn(data):
    x, y = data.x.copy(), data.y.copy()
    x[0, :3] = 0.0
    y[0, :2] = 0.0  # x + y = 0 on two dims: those terms are 0
    got = pairwise_distances(x, y, metric="chi2", weights=data.w)
    want = [[_chi2(a, b, data.w) for b in y] for a in x]
    np.testing.assert_allclose(got, want, rtol=1e-12)
    np.testing.assert_allclose(
        pairwise_distances(x, y, metric="chi2"), -additive_chi2_kernel(x, y), rtol=1e-12
    )


@pytest.mark.parametrize("weighted", [False, True])
@pytest.mark.parametrize("metric", METRICS)
def test_nan_pairs_use_shared_dims_only(data, metric, weighted):
    rng = np.random.default_rng(1)
    x, y = data.x.copy(), data.y.copy()
    x[rng.random(x.shape) < 0.3] = np.nan
    y[rng.random(y.shape) < 0.3] = np.nan
    x[0, :10] = np.nan  # a probe sharing at most 2 dims with anyone
    w = data.w if weighted else np.ones(12)
    scale = data.scale if metric == "mahalanobis" else None
    got = pairwise_distances(
        x, y, metric=metric, scale=scale, weights=w if weighted else None, min_overlap=4
    )
    for i, a in enumerate(x):
        for j, b in enumerate(y):
            shared = ~np.isnan(a) & ~np.isnan(b)
            if shared.sum() < 4:
                assert np.isnan(got[i, j])
                continue
            s = scale[shared] if scale is not None else None
            want = _reference(a[shared], b[shared], metric, s, w[shared])
            if metric in SUM_METRICS:  # per shared dimension, scaled back to all d
                factor = w.sum() / w[shared].sum()
                want *= np.sqrt(factor) if metric in ("euclidean", "mahalanobis") else factor
            np.testing.assert_allclose(got[i, j], want, rtol=1e-9, err_msg=f"pair {i, j}")
    assert np.isnan(got[0]).all()


def test_nan_euclidean_matches_sklearn(data):
    x = data.x.copy()
    x[np.random.default_rng(2).random(x.shape) < 0.4] = np.nan
    got = pairwise_distances(x, data.y, metric="euclidean")
    np.testing.assert_allclose(got, nan_euclidean_distances(x, data.y), rtol=1e-10)


def test_euclidean_is_comparable_across_overlaps():
    """Same per-dimension difference on few or many shared dims gives the same distance."""
    probe = np.zeros((1, 100))
    gallery = np.ones((2, 100))
    gallery[0, 10:] = np.nan  # shares 10 dims
    got = pairwise_distances(probe, gallery, metric="euclidean")
    np.testing.assert_allclose(got, [[10.0, 10.0]])


def test_kneighbors_sorts_nan_last():
    gallery = np.array([[1.0, np.nan, np.nan], [0.0, 2.0, 2.0], [np.nan, 1.0, 1.0]])
    rec = NearestNeighborRecognizer(metric="euclidean", min_overlap=2).fit(gallery, [0, 1, 2])
    dist, idx = rec.kneighbors([[0.0, 1.0, 1.0]], n_neighbors=3)
    assert idx.tolist() == [[2, 1, 0]]  # image 0 shares one dim only
    np.testing.assert_allclose(dist[0, :2], [0.0, np.sqrt(2.0)], atol=1e-7)
    assert np.isnan(dist[0, 2])


def _clusters(n_classes=6, per_class=3, d=20, noise=0.15, seed=0):
    """Random class centres (seed 0) and per-class noisy samples (noise drawn with ``seed``)."""
    centres = np.random.default_rng(0).normal(size=(n_classes, d))
    labels = np.repeat(np.arange(n_classes), per_class)
    noise = noise * np.random.default_rng(seed + 1).normal(size=(len(labels), d))
    return centres, labels, centres[labels] + noise


@pytest.mark.parametrize(
    "metric", ["cosine", "correlation", "euclidean", "cityblock", "mahalanobis"]
)
def test_predict_recovers_cluster_labels(metric):
    _, labels, gallery = _clusters()
    _, truth, probes = _clusters(per_class=4, seed=1)  # same centres, new noise
    rec = NearestNeighborRecognizer(metric=metric).fit(gallery, labels)
    assert (rec.predict(probes) == truth).all()
    assert rec.score(probes, truth) == 1.0


def test_subject_distance_is_min_over_its_images():
    gallery = np.array([[0.0, 0.0], [10.0, 0.0], [3.0, 0.0], [0.5, 4.0]])
    subjects = np.array(["b", "a", "a", "c"])
    rec = NearestNeighborRecognizer(metric="euclidean").fit(gallery, subjects)
    probes = np.array([[2.6, 0.0], [9.0, 0.0], [0.4, 0.3]])
    per_image = rec.decision_distances(probes)
    per_subject = rec.subject_distances(probes)
    assert rec.classes_.tolist() == ["a", "b", "c"]
    for c, subj in enumerate(rec.classes_):
        np.testing.assert_allclose(per_subject[:, c], per_image[:, subjects == subj].min(1))
    assert rec.predict(probes).tolist() == ["a", "a", "b"]


def test_score_counts_ties_and_incomparable_probes_as_misses():
    rec = NearestNeighborRecognizer(metric="euclidean", min_overlap=2)
    rec.fit([[0.0, 0.0], [2.0, 0.0]], ["a", "b"])
    probes = [[1.0, 0.0], [0.1, 0.0], [0.1, np.nan]]  # tie, hit, no distance
    assert rec.score(probes, ["a", "a", "a"]) == pytest.approx(1 / 3)
    with pytest.raises(ValueError, match=r"probes \[2\]"):
        rec.predict(probes)
    with pytest.raises(ValueError, match="not in the gallery"):
        rec.score(probes, ["a", "a", "z"])


def test_cosine_on_beta_is_invariant_to_positive_scale():
    rng = np.random.default_rng(3)
    sigma = np.linspace(3, 0.5, 8)
    gallery_fits = [SimpleNamespace(beta=rng.normal(size=8) * sigma) for _ in range(10)]
    probe_fits = [SimpleNamespace(beta=rng.normal(size=8) * sigma) for _ in range(6)]
    rec = make_recognizer("beta-nn").fit(beta_features(gallery_fits, sigma), np.arange(10))
    probes = beta_features(probe_fits, sigma)
    factors = np.array([0.01, 0.5, 1.0, 3.0, 70.0, 1e4])[:, None]
    np.testing.assert_allclose(
        rec.decision_distances(factors * probes), rec.decision_distances(probes), atol=1e-12
    )
    assert (rec.predict(factors * probes) == rec.predict(probes)).all()


def test_feature_builders():
    sb, ss = np.array([2.0, 1.0, 0.5]), np.array([4.0, 2.0])
    fits = [SimpleNamespace(beta=np.array([2.0, 1.0, 1.0]), alpha=np.array([4.0, -2.0]))] * 2
    np.testing.assert_allclose(beta_features(fits, sb), [[1, 1, 2]] * 2)
    np.testing.assert_allclose(beta_features(fits, None, whiten=False), [[2, 1, 1]] * 2)
    np.testing.assert_allclose(beta_features(fits, np.r_[sb, 9.0]), [[1, 1, 2]] * 2)
    ba = beta_alpha_features(fits, sb, ss, alpha_weight=0.5)
    np.testing.assert_allclose(ba, [[1, 1, 2, 0.5, -0.5]] * 2)
    delit = delit_features([[1.0, np.nan], [np.nan, 2.0]])
    assert delit.dtype == np.float32 and np.isnan(delit[[0, 1], [1, 0]]).all()
    raw = raw_pixel_features(np.arange(24).reshape(2, 3, 4))
    assert raw.dtype == np.float32 and raw.shape == (2, 12) and raw[1, 0] == 12
    with pytest.raises(ValueError, match="sigma"):
        beta_features(fits, [1.0, -1.0, 1.0])
    np.testing.assert_allclose(beta_features(np.array([[2.0, 1.0, 1.0]]), sb), [[1, 1, 2]])
    with pytest.raises(ValueError, match=r"^fits\[0\]: no attribute 'beta'"):
        beta_alpha_features([np.ones(3)], sb, ss)
    with pytest.raises(ValueError, match="lengths differ"):
        beta_features([SimpleNamespace(beta=np.ones(3)), SimpleNamespace(beta=np.ones(2))], sb)


def test_beta_features_read_real_fit_objects():
    from shbmm.fitting.fit import Fit

    n = 4
    fields = dict(
        ell=np.zeros(9),
        ell_model=np.zeros(9),
        scale=1.0,
        rotation=np.eye(3),
        t2d=np.zeros(2),
        visible=np.ones(n, bool),
        inliers=np.ones(n, bool),
        samples=np.zeros(n),
        rendered=np.zeros(n),
        residual_rms=0.0,
        residual_rms_all=0.0,
        used_share=1.0,
        iterations=1,
        converged=True,
        reason="",
        cond_ell=1.0,
        cond_beta=1.0,
    )
    fits = [Fit(alpha=np.array([1.0, 2.0]), beta=np.array([3.0, -6.0]), **fields)] * 3
    np.testing.assert_allclose(beta_features(fits, [3.0, 2.0]), [[1.0, -3.0]] * 3)
    np.testing.assert_allclose(
        beta_alpha_features(fits, [3.0, 2.0], [1.0, 4.0]), [[1.0, -3.0, 1.0, 0.5]] * 3
    )


def test_bad_input():
    x = np.ones((2, 3))
    with pytest.raises(ValueError, match=r"^metric: unknown value 'manhattan'; allowed: 'euclid"):
        pairwise_distances(x, x, metric="manhattan")
    with pytest.raises(ValueError, match=r"^metric: unknown value 'manhattan'"):
        NearestNeighborRecognizer(metric="manhattan").fit(x, [0, 1])
    with pytest.raises(ValueError, match="probes have 2 features but gallery has 3"):
        pairwise_distances(x[:, :2], x, metric="cosine")
    rec = NearestNeighborRecognizer().fit(x, [0, 1])
    with pytest.raises(ValueError, match="2 features"):
        rec.predict(x[:, :2])
    with pytest.raises(NotFittedError):
        NearestNeighborRecognizer().predict(x)
    neg = -x
    with pytest.raises(ValueError, match=r"gallery.*metric='chi2'"):
        pairwise_distances(x, neg, metric="chi2")
    with pytest.raises(ValueError, match=r"probes.*metric='chi2'"):
        pairwise_distances(neg, x, metric="chi2")
    with pytest.raises(ValueError, match="metric='chi2'"):
        NearestNeighborRecognizer(metric="chi2").fit(neg, [0, 1])
    with pytest.raises(ValueError, match="needs scale"):
        pairwise_distances(x, x, metric="mahalanobis")
    with pytest.raises(ValueError, match=r"^scale: only used by metric='mahalanobis'"):
        pairwise_distances(x, x, metric="cosine", scale=np.ones(3))
    with pytest.raises(ValueError, match=r"^scale: expected positive values"):
        pairwise_distances(x, x, metric="mahalanobis", scale=[1.0, 0.0, 1.0])
    with pytest.raises(ValueError, match=r"^weights: expected a finite \(3,\) array"):
        pairwise_distances(x, x, metric="cosine", weights=np.ones(2))
    with pytest.raises(ValueError, match=r"^min_overlap: expected an integer >= 1, got 0$"):
        pairwise_distances(x, x, metric="cosine", min_overlap=0)
    with pytest.raises(ValueError, match="inf"):
        pairwise_distances(x, np.full((1, 3), np.inf), metric="cosine")
    with pytest.raises(ValueError, match=r"^n_neighbors: expected an integer from 1 to 2, got 3$"):
        rec.kneighbors(x, n_neighbors=3)


def test_mahalanobis_default_scale_is_gallery_sd():
    _, labels, gallery = _clusters()
    rec = NearestNeighborRecognizer(metric="mahalanobis").fit(gallery, labels)
    np.testing.assert_allclose(rec.scale_, gallery.std(0))
    want = pairwise_distances(gallery[:2], gallery, metric="mahalanobis", scale=gallery.std(0))
    np.testing.assert_allclose(rec.decision_distances(gallery[:2]), want)


_SKLEARN = tuple(int(x) for x in sklearn.__version__.split(".")[:2])


def _expected_failures(est):
    if est.metric == "cosine":
        why = (
            "the check's integer data has an all-zero row, whose cosine distance to anything is "
            "undefined (NaN), so predict rightly raises for that probe"
        )
        return {"check_estimators_dtypes": why}
    return {}


# One instance per code path: cosine (the default; matrix products, shared with correlation),
# mahalanobis (gallery-derived scale_; the euclidean path) and chi2 (positive-only input; the
# broadcast path shared with cityblock). Correlation is left out: on the checks' two-feature data
# every Pearson correlation is ±1 or undefined, which tests nothing about the estimator.
if _SKLEARN >= (1, 6):  # expected_failed_checks is 1.6's; the package itself needs 1.3

    @parametrize_with_checks(
        [
            NearestNeighborRecognizer(),
            NearestNeighborRecognizer(metric="mahalanobis"),
            NearestNeighborRecognizer(metric="chi2"),
        ],
        expected_failed_checks=_expected_failures,
    )
    def test_sklearn_estimator_checks(estimator, check):
        check(estimator)

else:

    @pytest.mark.skip(reason="scikit-learn's estimator checks with expected failures need 1.6")
    def test_sklearn_estimator_checks():
        pass
