"""ImageToBeta (issue 28 §2): a pipeline from pixels to a subject, the harness's own β."""

import numpy as np
import pytest
from sklearn.pipeline import make_pipeline

from shbmm.data.synthetic import render_subject
from shbmm.fitting.estimator import ImageToBeta
from shbmm.fitting.fit import fit_images
from shbmm.recognize import NearestNeighborRecognizer, beta_features
from shbmm.scene.rigs import get_rig

ILLS = ["f05", "f08", "f11", "f13"]


@pytest.fixture(scope="module")
def pairs(small_model):
    rig = get_rig("pie")
    out = {}
    for subject in range(3):
        renders = render_subject(subject, rig, "frontal", ILLS, resolution=small_model.resolution)
        out[subject] = [(r.image, r.landmarks) for r in renders]
    return out


def test_the_transform_is_the_harness_fit_batched_by_landmarks(pairs, small_model):
    x = pairs[0]
    beta = ImageToBeta(small_model).fit_transform(x)
    want = beta_features(fit_images([p[0] for p in x], x[0][1], small_model), small_model.shb_sigma)
    np.testing.assert_allclose(beta, want, rtol=1e-6, atol=1e-9)
    raw = ImageToBeta(small_model, whiten=False).fit_transform(x[:1])
    np.testing.assert_allclose(raw[0] / small_model.shb_sigma, beta[0], rtol=1e-6)


def test_a_pipeline_from_pixels_recognises_the_subjects(pairs, small_model):
    gallery = [pairs[s][1] for s in pairs]  # f08, the harness's gallery light
    probes = [p for s in pairs for i, p in enumerate(pairs[s]) if i != 1]
    truth = [s for s in pairs for i in range(len(ILLS)) if i != 1]
    pipe = make_pipeline(ImageToBeta(small_model), NearestNeighborRecognizer(metric="cosine"))
    pipe.fit(gallery, list(pairs))
    assert (pipe.predict(probes) == truth).mean() >= 0.75


def test_a_pair_that_is_not_one_is_a_clear_line(small_model):
    with pytest.raises(ValueError, match=r"^X\[0\]: expected an \(image, landmarks\) pair"):
        ImageToBeta(small_model).fit_transform([np.zeros((8, 8))])
