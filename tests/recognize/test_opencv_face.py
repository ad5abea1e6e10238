"""cv2.face models turned into full distance matrices: every nearest neighbour and distance
equals OpenCV's own predict / predict_collect."""

import cv2
import numpy as np
import pytest

from shbmm._util.validation import ConfigError
from shbmm.recognize import (
    Eigenfaces,
    EigenfacesWithoutFirst3,
    Fisherfaces,
    lbph_distances,
    lbph_histograms,
    make_recognizer,
    pairwise_distances,
    subspace_distances,
)


def _faces(n_id=6, per=5, side=12, seed=0):
    rng = np.random.default_rng(seed)
    base = rng.uniform(30, 200, (n_id, side, side))
    light = rng.uniform(0.6, 1.4, (n_id * per, 1, 1))
    x = np.repeat(base, per, 0) * light + rng.normal(0, 8, (n_id * per, side, side))
    return np.clip(x, 0, 255), np.repeat(np.arange(n_id), per)


def _collected(model, probe):
    c = cv2.face.StandardCollector_create()
    model.predict_collect(probe, c)
    return np.array([d for _, d in c.getResults(True)])


@pytest.mark.parametrize("learner", [Eigenfaces(), Fisherfaces(per_identity=3)])
def test_subspace_distances_are_predict_collects(learner):
    x, y = _faces()
    train, probes = x[::2], x[1::2]
    learner.fit(train, y[::2])
    dist = subspace_distances(learner, probes)
    assert dist.shape == (len(probes), learner.n_train_)
    for i in (0, 3, len(probes) - 1):
        np.testing.assert_allclose(
            np.sort(dist[i]), _collected(learner.model_, probes[i]), rtol=1e-9
        )
        label, d = learner.model_.predict(probes[i])  # identities 0..5 are their own codes
        assert d == pytest.approx(dist[i].min(), rel=1e-9) and label == y[::2][dist[i].argmin()]
    # the recognizer preset: its distances are the model's (Eigenfaces: gallery = training)
    rec = make_recognizer("eigenfaces").learn(train, y[::2]).fit(train, y[::2])
    ref = subspace_distances(rec.learner_, probes)
    np.testing.assert_allclose(
        rec.decision_distances(probes.reshape(len(probes), -1)), ref, rtol=1e-9, atol=1e-9
    )


def test_eigenfaces_without_the_first_three():
    x, y = _faces()
    full, no3 = Eigenfaces().fit(x, y), EigenfacesWithoutFirst3().fit(x, y)
    assert no3.skip == 3 and no3.components_.shape[1] == full.components_.shape[1] - 3
    np.testing.assert_allclose(no3.transform(x), full.transform(x)[:, 3:])
    w = full.components_[:, : len(x) - 1]  # the last of N is the centred data's null space
    np.testing.assert_allclose(w.T @ w, np.eye(len(x) - 1), atol=1e-8)


def test_fisherfaces_train_on_few_images_per_identity():
    x, y = _faces(n_id=4, per=7)
    f = Fisherfaces(per_identity=3).fit(x, y)
    assert f.n_train_ == 12 and f.components_.shape[1] == 3  # C - 1 discriminants
    # rows with NaN (failed fits) are not trained on and project to NaN
    bad = x.copy()
    bad[0, 0, 0] = np.nan
    g = Fisherfaces(per_identity=3).fit(bad, y)
    assert np.isnan(g.transform(bad)[0]).all() and np.isfinite(g.transform(bad)[1:]).all()


def test_lbph_histograms_and_chi_square_are_opencvs():
    x, y = _faces(side=16)
    model = cv2.face.LBPHFaceRecognizer_create()
    model.train(list(x[:10].astype(np.float32)), y[:10].astype(np.int32))
    gal = lbph_histograms(x[:10])
    np.testing.assert_array_equal(gal, np.vstack(model.getHistograms()))
    assert gal.shape == (10, 64 * 256)
    probes = lbph_histograms(x[10:])
    dist = lbph_distances(probes, gal)
    for i in (0, 7):
        probe = x[10 + i].astype(np.float32)
        np.testing.assert_allclose(np.sort(dist[i]), _collected(model, probe), rtol=1e-5)
    # the preset's metric is Ahonen's chi2, half of OpenCV's CHISQR_ALT: the same ranking
    np.testing.assert_allclose(2 * pairwise_distances(probes, gal, metric="chi2"), dist, rtol=1e-5)
    nan = np.array(x[:2], float)
    nan[1, 0, 0] = np.nan
    assert np.isnan(lbph_histograms(nan)[1]).all()


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: Eigenfaces().fit(np.ones((4, 10)), [0, 0, 1, 1]), "X: expected rows of square"),
        (lambda: Eigenfaces().fit(np.ones((3, 9)), [0, 0, 0]), "y: expected at least 2 identities"),
        (
            lambda: (
                Eigenfaces(skip=4)
                .fit(np.ones((4, 9)) * np.arange(4)[:, None] ** 2, [0, 0, 1, 1])
                .components_
            ),
            "skip: 4 leaves none of 4",
        ),
        (lambda: Fisherfaces(per_identity=1).fit(np.ones((4, 9)), [0, 0, 1, 1]), "per_identity:"),
        (lambda: Eigenfaces().fit(np.ones((4, 9)), [0, 1]), "y: expected 4 labels"),
    ],
)
def test_bad_input_is_one_line(call, message):
    with pytest.raises(ConfigError) as info:
        call()
    assert message in str(info.value)
