"""Learned metrics against closed forms and brute force; their bad-input errors."""

import numpy as np
import pytest
from sklearn.discriminant_analysis import LinearDiscriminantAnalysis

from shbmm.recognize import make_recognizer
from shbmm.recognize.learned import (
    WCCN,
    LDAProjection,
    WorldRecognizer,
    choose_shrinkage,
    identity_auc,
    lda_transform,
    wccn_transform,
    within_class_scatter,
)
from shbmm.recognize.learned_delit import VertexWeights


def _exact_gaussian(cov, means, n):
    """Rows whose within-class scatter is exactly ``cov``: per class, n whitened draws (mean 0,
    identity scatter over the class) coloured by cov^½, around the class mean."""
    rng = np.random.default_rng(1)
    d = len(cov)
    e, v = np.linalg.eigh(cov)
    root = (v * np.sqrt(e)) @ v.T
    rows, labels = [], []
    for c, mu in enumerate(means):
        z = rng.normal(size=(n, d))
        z -= z.mean(0)
        e_z, v_z = np.linalg.eigh(z.T @ z / 1.0)
        z = z @ (v_z / np.sqrt(e_z)) @ v_z.T  # Σ zᵀz = I over the class
        rows.append(mu + z @ root)
        labels += [c] * n
    x = np.vstack(rows)
    scale = np.sqrt((len(x) - len(means)) / len(means))  # the pooled scatter divides by m − C
    return np.vstack(
        [means[c] + (r - means[c]) * scale for c, r in zip(labels, x, strict=True)]
    ), np.array(labels)


def test_wccn_is_the_inverse_square_root_of_the_within_covariance_in_closed_form():
    cov = np.array([[4.0, 1.2], [1.2, 1.0]])
    x, y = _exact_gaussian(cov, np.array([[0.0, 0.0], [5.0, 1.0], [-2.0, 3.0]]), 6)
    mean, s_w, _ = within_class_scatter(x, y)
    np.testing.assert_allclose(s_w, cov, atol=1e-10)
    _, w = wccn_transform(x, y, shrinkage=0.0)
    # 2x2 closed form: sqrt(M) = (M + sqrt(det M) I) / sqrt(tr M + 2 sqrt(det M))
    s = np.sqrt(np.linalg.det(cov))
    root = (cov + s * np.eye(2)) / np.sqrt(np.trace(cov) + 2 * s)
    a, b, c = root[0, 0], root[0, 1], root[1, 1]
    inv_root = np.array([[c, -b], [-b, a]]) / (a * c - b * b)
    np.testing.assert_allclose(w, inv_root, atol=1e-10)
    np.testing.assert_allclose(mean, x.mean(0))
    # shrinkage 1: the scaled identity; halfway: the mix, inverted
    _, w1 = wccn_transform(x, y, shrinkage=1.0)
    np.testing.assert_allclose(w1, np.eye(2) / np.sqrt(np.trace(cov) / 2), atol=1e-10)
    _, wh = wccn_transform(x, y, shrinkage=0.5)
    mix = 0.5 * cov + 0.5 * np.trace(cov) / 2 * np.eye(2)
    np.testing.assert_allclose(wh @ mix @ wh, np.eye(2), atol=1e-10)


def test_within_class_scatter_matches_a_direct_sum():
    rng = np.random.default_rng(2)
    x, y = rng.normal(size=(30, 4)), np.repeat(["a", "b", "c"], 10)
    _, s_w, means = within_class_scatter(x, y)
    direct = sum(
        np.outer(r - x[y == c].mean(0), r - x[y == c].mean(0)) for r, c in zip(x, y, strict=True)
    ) / (30 - 3)
    np.testing.assert_allclose(s_w, direct, atol=1e-12)
    np.testing.assert_allclose(means[1], x[y == "b"].mean(0))


def test_lda_solves_the_generalised_eigenproblem_and_spans_sklearns_discriminants():
    rng = np.random.default_rng(3)
    mu = rng.normal(size=(5, 6)) * 2
    y = np.repeat(np.arange(5), 20)
    x = mu[y] + rng.normal(size=(100, 6)) @ rng.normal(size=(6, 6))
    _, w = lda_transform(x, y)
    assert w.shape == (6, 4)
    _, s_w, means = within_class_scatter(x, y)
    c = means - x.mean(0)
    s_b = c.T @ c / 5
    np.testing.assert_allclose(w.T @ s_w @ w, np.eye(4), atol=1e-8)
    lam = np.diag(w.T @ s_b @ w)
    assert np.all(np.diff(lam) <= 1e-12)  # decreasing
    np.testing.assert_allclose(s_b @ w, s_w @ w * lam, atol=1e-8)
    sk = LinearDiscriminantAnalysis(solver="eigen").fit(x, y).scalings_[:, :4]
    # the same subspace: projecting sklearn's directions onto ours loses nothing
    q = np.linalg.qr(w)[0]
    np.testing.assert_allclose(q @ (q.T @ sk), sk, atol=1e-6 * np.abs(sk).max())


def test_identity_auc_matches_counting_pairs():
    rng = np.random.default_rng(4)
    x, y = rng.normal(size=(12, 3)), np.repeat([0, 1, 2], 4)
    d = 1 - (x @ x.T) / np.outer(np.linalg.norm(x, axis=1), np.linalg.norm(x, axis=1))
    same = [d[i, j] for i in range(12) for j in range(i + 1, 12) if y[i] == y[j]]
    diff = [d[i, j] for i in range(12) for j in range(i + 1, 12) if y[i] != y[j]]
    want = np.mean([(b > a) + 0.5 * (b == a) for a in same for b in diff])
    assert identity_auc(x, y) == pytest.approx(want)


def test_choose_shrinkage_prefers_regularising_a_world_too_small_for_its_dimension():
    rng = np.random.default_rng(6)
    d = 30
    y = np.repeat(np.arange(8), 4)  # 32 rows, 24 within-class degrees of freedom for 30 dims
    x = rng.normal(size=(8, d))[y] * 2 + rng.normal(size=(32, d))
    lam, scores = choose_shrinkage(x, y, grid=(0.0, 0.3, 1.0))
    assert lam > 0 and scores.shape == (3,)
    est = WCCN().fit(x, y)
    assert est.shrinkage_ in (0.0, 0.01, 0.03, 0.1, 0.3, 1.0) and est.shrinkage_ > 0


def test_learned_recognizers_identify_and_ignore_a_nuisance_direction():
    rng = np.random.default_rng(7)
    ident = rng.normal(size=(60, 6))  # identities differ in dims 0-5
    y = np.repeat(np.arange(60), 6)
    nuisance = np.zeros((360, 7))
    nuisance[:, 6] = rng.normal(size=360) * 20  # "lighting": large, the same for everyone
    x = np.hstack([ident[y], np.zeros((360, 1))]) + nuisance + 0.05 * rng.normal(size=(360, 7))
    world, test = y < 40, y >= 40
    for learner in (WCCN(), LDAProjection()):
        rec = WorldRecognizer(learner).learn(x[world], y[world])
        gal = test & (np.arange(360) % 6 == 0)
        rec.fit(x[gal], y[gal])
        acc = (rec.predict(x[test]) == y[test]).mean()
        plain = make_recognizer("beta-nn").fit(x[gal], y[gal]).predict(x[test]) == y[test]
        assert acc > 0.95 > plain.mean() + 0.2


def test_make_recognizer_gives_world_recognizers_for_learned_presets():
    rec = make_recognizer("delit-weighted-nn")
    assert isinstance(rec, WorldRecognizer) and isinstance(rec.learner, VertexWeights)
    assert rec.metric == "correlation"
    assert isinstance(make_recognizer("beta-lda-nn/cosine").learner, LDAProjection)


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda x, y: WCCN(shrinkage=2).fit(x, y), "shrinkage: expected a number"),
        (lambda x, y: WCCN(shrinkage="best").fit(x, y), "shrinkage: unknown"),
        (lambda x, y: WCCN().fit(x, np.zeros(len(x))), "y: expected at least 2 identities"),
        (lambda x, y: WCCN().fit(x[:, 0], y), "X: expected a non-empty 2-D"),
        (lambda x, y: WCCN().fit(np.where(x > 1, np.inf, x), y), "X: contains ±inf"),
        (lambda x, y: WCCN().fit(np.where(x > 1, np.nan, x), y), "or NaN"),
        (lambda x, y: WCCN(shrinkage=0).fit(x, y[:-1]), "y: expected 24 labels"),
        (lambda x, y: WCCN(shrinkage=0).fit(x, y).transform(x[:, :2]), "X: expected (m, 3)"),
        (lambda x, y: lda_transform(x, y, n_components=9), "n_components: expected an integer"),
        (lambda x, y: choose_shrinkage(x[:9], y[:9]), "at least 4 identities"),
        (lambda x, y: choose_shrinkage(x, y, grid=()), "grid: expected at"),
        (lambda x, y: choose_shrinkage(x, y, "pca"), "kind: unknown"),
        (lambda x, y: WorldRecognizer(WCCN()).transform(x), "call learn(X_world, y_world) first"),
        (lambda x, y: within_class_scatter(x[:8], np.arange(8)), "more rows than identities"),
    ],
)
def test_bad_input_is_one_clear_line(call, message):
    rng = np.random.default_rng(8)
    x, y = rng.normal(size=(24, 3)), np.repeat(np.arange(8), 3)
    with pytest.raises(ValueError, match=None) as info:
        call(x, y)
    text = str(info.value)
    assert message in text and "\n" not in text


_SKLEARN_VERSION = tuple(int(x) for x in __import__("sklearn").__version__.split(".")[:2])


@pytest.mark.skipif(
    _SKLEARN_VERSION < (1, 6), reason="check_estimator's transformer tags are 1.6's"
)
def test_world_recognizer_passes_scikit_learns_estimator_checks():
    """Issue 28 §2: it raised at check_estimator (a transformer without transformer tags) and
    could not fit without learn(); now, without a world set, fit learns on the gallery (a plain
    Pipeline's case) and every check of the default learner passes, none expected to fail."""
    import warnings

    from sklearn.exceptions import SkipTestWarning
    from sklearn.utils.estimator_checks import check_estimator

    from shbmm.recognize.learned import WCCN, WorldRecognizer

    with warnings.catch_warnings():
        warnings.simplefilter(
            "ignore", SkipTestWarning
        )  # the array-API check needs SCIPY_ARRAY_API
        checks = check_estimator(WorldRecognizer(WCCN(shrinkage=0.1)), on_fail=None)
    failed = [
        (c["check_name"], str(c["exception"])[:200]) for c in checks if c["status"] == "failed"
    ]
    assert len(checks) > 50 and failed == []


def test_a_world_learned_recognizer_keeps_its_world_learner_when_fitted():
    """fit after learn() stores the gallery only: the learner stays the world set's."""
    from shbmm.recognize.learned import WCCN, WorldRecognizer

    rng = np.random.default_rng(3)
    world = rng.normal(size=(40, 3)) + np.repeat(rng.normal(size=(8, 3)), 5, 0)
    rec = WorldRecognizer(WCCN(shrinkage=0.1)).learn(world, np.repeat(np.arange(8), 5))
    learned = rec.learner_
    rec.fit(rng.normal(size=(4, 3)), ["a", "b", "c", "d"])
    assert rec.learner_ is learned
    fresh = WorldRecognizer(WCCN(shrinkage=0.1)).fit(world, np.repeat(np.arange(8), 5))
    np.testing.assert_allclose(fresh.learner_.components_, learned.components_)
