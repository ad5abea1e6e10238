"""The harmonic-subspace recognizer against direct least squares, analytic facts and a
band-limited rendering of a face inside the model's span."""

from __future__ import annotations

import numpy as np
import pytest

from shbmm._util.validation import ConfigError
from shbmm.recognize import harmonic
from shbmm.recognize.harmonic import (
    HarmonicSubspaceRecognizer,
    harmonic_distances,
    harmonic_images,
    probe_samples,
)


def _lstsq(y, b):
    m = np.isfinite(y)
    c = np.linalg.lstsq(b[m], y[m], rcond=None)[0]
    return np.linalg.norm(y[m] - b[m] @ c) / np.linalg.norm(y[m])


@pytest.fixture
def random_case():
    rng = np.random.default_rng(3)
    b = rng.normal(size=(7, 300, 9))
    y = rng.normal(size=(20, 300)) + 2.0
    y[rng.random(y.shape) < 0.35] = np.nan
    y[:, :40] = np.nan  # vertices no probe saw
    return b, y


def test_distances_are_direct_least_squares_residuals(random_case, monkeypatch):
    b, y = random_case
    d = harmonic_distances(y, b)
    for i, j in [(0, 0), (3, 6), (11, 2), (19, 4)]:
        assert d[i, j] == pytest.approx(_lstsq(y[i], b[j]), rel=1e-9)
    assert ((d >= 0) & (d <= 1)).all()
    monkeypatch.setattr(harmonic, "PROBE_BLOCK", 3)  # many blocks, short last ones
    monkeypatch.setattr(harmonic, "GALLERY_BLOCK", 2)
    np.testing.assert_allclose(harmonic_distances(y, b), d, rtol=1e-12, atol=1e-14)


def test_a_probe_in_the_span_is_at_zero_whatever_the_light_strength(random_case):
    b, y = random_case
    rng = np.random.default_rng(4)
    inside = np.where(np.isfinite(y[:2]), rng.normal(size=(2, 9)) @ b[5].T, np.nan)
    d = harmonic_distances(np.vstack([inside, 7.5 * inside]), b)
    assert (d[:, 5] < 1e-7).all()
    assert (np.delete(d, 5, axis=1) > 0.3).all()
    np.testing.assert_allclose(d[2:], d[:2], atol=1e-7)  # ‖r‖ / ‖y‖: scale-free


def test_too_few_samples_or_no_signal_give_nan_and_few_vertices_stay_finite(random_case):
    b, _ = random_case
    y = np.full((3, 300), np.nan)
    y[0, :5] = 1.0  # 5 samples < min_overlap
    y[1, :50] = 0.0  # no signal
    y[2, :5] = [1.0, 2.0, 0.5, 3.0, 1.0]  # 5 < 9 samples: the span fits them exactly
    d = harmonic_distances(y, b)
    assert np.isnan(d[:2]).all()
    d1 = harmonic_distances(y[2:], b, min_overlap=1)
    assert np.isfinite(d1).all() and (d1 < 1e-6).all()


def test_bad_inputs_name_the_argument():
    b = np.ones((2, 10, 9))
    with pytest.raises(ConfigError, match=r"^images: expected \(g, n, T\) images over the n = 8"):
        harmonic_distances(np.ones((1, 8)), b)
    with pytest.raises(ConfigError, match=r"^y: infinite sample"):
        harmonic_distances(np.full((1, 10), np.inf), b)
    with pytest.raises(ConfigError, match=r"^images: must be finite"):
        harmonic_distances(np.ones((1, 10)), np.full((2, 10, 9), np.nan))
    with pytest.raises(ConfigError, match=r"^beta: expected \(g, k\) with k <= 2"):
        harmonic_images(np.ones((1, 3)), np.zeros((10, 9)), np.ones((90, 2)))
    with pytest.raises(ConfigError, match=r"^shb_basis: expected"):
        harmonic_images(np.ones((1, 2)), np.zeros((10, 9)), np.ones((80, 2)))
    with pytest.raises(ConfigError, match=r"^inliers: expected the shape of samples"):
        probe_samples(np.ones((2, 5)), np.ones((2, 4), bool))
    with pytest.raises(ConfigError, match=r"^mean_shb: the model's mean_shb"):
        HarmonicSubspaceRecognizer().fit([[0.0]], ["a"])


def test_harmonic_images_are_the_models_shb(small_model):
    beta = np.random.default_rng(5).normal(size=(3, 4))
    got = harmonic_images(beta, small_model.mean_shb, small_model.shb_basis)
    for g in range(3):
        np.testing.assert_allclose(got[g], small_model.shb(beta[g]), atol=1e-12)


def test_probe_samples_leave_out_the_non_inliers():
    s = np.arange(6.0).reshape(2, 3)
    keep = np.array([[True, False, True], [False, True, True]])
    out = probe_samples(s, keep)
    assert np.isnan(out[~keep]).all() and (out[keep] == s[keep]).all()
    assert (probe_samples(s) == s).all()


@pytest.mark.slow
def test_a_band_limited_rendering_of_a_face_in_the_span_is_nearest_its_own_subspace(small_model):
    """Exemplar faces lie in the model's span exactly; rendered band-limited (no cast shadows,
    noise, quantisation or clipping) and sampled by the fit, a face is at the distance the image
    sampling leaves from its own harmonic images: at most the residual of its true lighting
    (the subspace's least squares can only do better), small, and far below other faces'."""
    from shbmm.fitting.fit import fit_image
    from shbmm.geometry import sh
    from shbmm.geometry.camera import rotation_matrix
    from shbmm.scene.faces import EXEMPLAR, make_face
    from shbmm.scene.render import RenderOptions, render_rig
    from shbmm.scene.rigs import get_rig

    m = small_model
    first = m.provenance["exemplars"]["first_seed"]
    faces = [make_face(first + i, namespace=EXEMPLAR, resolution=m.resolution) for i in range(4)]
    true = np.stack([sh.sh_basis(f.normals, order=2, albedo=f.albedo) for f in faces])
    beta = np.linalg.lstsq(m.shb_basis, (true - m.mean_shb).reshape(len(faces), -1).T, rcond=None)[
        0
    ].T
    images = harmonic_images(beta, m.mean_shb, m.shb_basis)
    np.testing.assert_allclose(images, true, atol=1e-9)  # inside the span
    rig = get_rig("pie")
    opt = RenderOptions(
        band_limited=True, cast_shadows=False, noise=False, quantize=False, saturate=False
    )
    for pose, light in [("frontal", "f08"), ("side", "f05")]:
        r = render_rig(faces[0], rig, pose, light, options=opt)
        fit = fit_image(r.image, r.landmarks, m)
        assert fit.converged
        y = probe_samples(fit.samples[None], fit.inliers[None])[0]
        d = harmonic_distances(y[None], images)[0]
        c = sh.sh_rotation(rotation_matrix(*rig.poses[pose])).T @ r.ell  # ℓ in the model frame
        seen = np.isfinite(y)
        truth = np.linalg.norm(y[seen] - true[0][seen] @ c) / np.linalg.norm(y[seen])
        assert d[0] <= truth + 1e-12
        assert d[0] < 0.03
        assert d[0] < 0.35 * d[1:].min()


def test_recognizer_identifies_probes_in_their_subjects_span(random_case):
    from shbmm.recognize import make_recognizer, recognizer_name

    rng = np.random.default_rng(6)
    mean, basis = rng.normal(size=(200, 9)), rng.normal(size=(1800, 5))
    rec = make_recognizer("harmonic-nn", mean_shb=mean, shb_basis=basis)
    assert isinstance(rec, HarmonicSubspaceRecognizer) and rec.metric == "residual"
    gallery = rng.normal(size=(4, 5))
    rec.fit(gallery, ["a", "b", "c", "d"])
    ell = rng.normal(size=(4, 9))
    probes = np.einsum("gnt,gt->gn", rec.images_, ell)[[2, 0, 3, 1]]
    probes[:, :30] = np.nan
    assert rec.predict(probes).tolist() == ["c", "a", "d", "b"]
    assert rec.score(probes, ["c", "a", "d", "b"]) == 1.0
    assert recognizer_name("harmonic-nn-all") == "harmonic-nn-all/residual"
    with pytest.raises(ConfigError, match=r"^metric: unknown value 'cosine'; allowed: 'residual'$"):
        recognizer_name("harmonic-nn/cosine")
    with pytest.raises(ConfigError, match=r"^metric: unknown value 'residual'; allowed: 'eucl"):
        recognizer_name("beta-nn/residual")


def test_experiment_file_refuses_another_metric_for_the_harmonic_recognizer(tmp_path):
    from conftest import write_tiny

    from shbmm.experiment.config import load_experiment

    path = write_tiny(tmp_path)
    text = path.read_text()
    path.write_text(text.replace('"raw-pixels/correlation"]', '"harmonic-nn/cosine"]'))
    with pytest.raises(
        ConfigError,
        match=r"exp\.toml: recognizers\[3\]: unknown metric "
        r"'cosine' in 'harmonic-nn/cosine'; allowed: 'residual'$",
    ):
        load_experiment(path)
    path.write_text(text.replace('"raw-pixels/correlation"]', '"harmonic-nn"]'))
    assert load_experiment(path).recognizers[-1] == "harmonic-nn/residual"
