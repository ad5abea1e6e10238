"""The batched β/ℓ solve (shbmm.fitting.batch) and fit_images: the same answers as the one-image
solver, to rounding, on exact models and on rendered lightings of one face."""

import numpy as np
import pytest

from shbmm.data.synthetic import render_subject
from shbmm.fitting.batch import estimate_beta_ell_batch
from shbmm.fitting.fit import fit_image, fit_images
from shbmm.fitting.settings import FitSettings
from shbmm.fitting.solver import estimate_beta_ell

EXACT = FitSettings(prior_weight=0.0, dark_level=-1e9, floor=1e9, max_iter=60)


def _bilinear(rng, v=400, t=9, k=6, m=3):
    mean = rng.uniform(0.2, 1.0, (v, t))
    basis = 0.05 * rng.standard_normal((v, t, k))
    beta = rng.standard_normal((m, k))
    ell = rng.uniform(20, 60, (m, t))
    y = np.einsum("vt,mt->mv", mean, ell) + np.einsum("vtk,mk,mt->mv", basis, beta, ell)
    return y, mean, basis, beta, ell


def test_batch_recovers_exact_bilinear_models():
    y, mean, basis, beta, ell = _bilinear(np.random.default_rng(0))
    ests = estimate_beta_ell_batch(y, mean, basis, np.ones(6), settings=EXACT)
    for est, b, l_ in zip(ests, beta, ell, strict=True):
        assert est["converged"]
        np.testing.assert_allclose(est["beta"], b, atol=1e-4)
        np.testing.assert_allclose(est["ell"], l_, rtol=1e-5)


def test_batch_equals_the_one_image_solver_with_outliers_and_the_gauge():
    rng = np.random.default_rng(1)
    y, mean, basis, _, _ = _bilinear(rng, v=600, k=8, m=4)
    y = y + rng.normal(0, 0.5, y.shape)
    y[:, :40] *= 0.3  # a cast shadow: the thresholds must take these out
    y[1, 50:60] = np.nan  # unusable samples of one image
    y[2, 60:70] = 300.0  # saturated
    gauge = rng.standard_normal(8)
    sigma = rng.uniform(0.5, 2.0, 8)
    s = FitSettings()
    ests = estimate_beta_ell_batch(y, mean, basis, sigma, settings=s, gauge=gauge)
    for yi, est in zip(y, ests, strict=True):
        ref = estimate_beta_ell(yi, mean, basis, sigma, settings=s, gauge=gauge)
        assert est["iterations"] == ref["iterations"] and est["converged"] == ref["converged"]
        np.testing.assert_array_equal(est["inliers"], ref["inliers"])
        np.testing.assert_allclose(est["beta"], ref["beta"], rtol=1e-6, atol=1e-9)
        np.testing.assert_allclose(est["ell"], ref["ell"], rtol=1e-8)
        np.testing.assert_allclose(est["rendered"], ref["rendered"], rtol=1e-7)
        assert est["cond_beta"] == pytest.approx(ref["cond_beta"], rel=1e-6)
        assert abs(float(gauge @ est["beta"])) < 1e-9


def test_batch_reports_images_it_cannot_fit():
    y, mean, basis, _, _ = _bilinear(np.random.default_rng(2), m=2)
    y[1, :] = 0.0  # all dark
    ests = estimate_beta_ell_batch(y, mean, basis, np.ones(6), settings=FitSettings())
    assert not ests[1]["converged"] and ests[1]["reason"].startswith("only 0 usable samples")
    with pytest.raises(ValueError, match=r"samples: expected shape \(m, 400\)"):
        estimate_beta_ell_batch(y[:, :10], mean, basis, np.ones(6))


@pytest.fixture(scope="module")
def lightings(pie):
    names = ["f02", "f04", "f08", "f11", "f13", "f16", "f20", "f01"]  # grazing to frontal, ambient
    renders = render_subject(5, pie, "side", names)
    return [r.image for r in renders], renders[0].landmarks


def test_fit_images_equals_fit_image_on_rendered_lightings(default_model, lightings):
    images, lm = lightings
    batch = fit_images(images, lm, default_model)
    worst = {"beta": 0.0, "ell": 0.0, "rendered": 0.0}
    for img, fb in zip(images, batch, strict=True):
        fa = fit_image(img, lm, default_model)
        assert fb.converged == fa.converged and fb.iterations == fa.iterations
        np.testing.assert_array_equal(fb.inliers, fa.inliers)
        worst["beta"] = max(worst["beta"], np.abs(fb.beta - fa.beta).max() / np.abs(fa.beta).max())
        worst["ell"] = max(worst["ell"], np.abs(fb.ell - fa.ell).max() / np.abs(fa.ell).max())
        worst["rendered"] = max(worst["rendered"], np.nanmax(np.abs(fb.rendered - fa.rendered)))
    # float32 basis products in both: agreement far below a grey level and the fits' own error
    assert worst["beta"] < 1e-4 and worst["ell"] < 1e-4 and worst["rendered"] < 1e-2, worst


def test_fit_images_keeps_bad_images_apart(default_model, lightings):
    images, lm = lightings
    mixed = [images[0], np.zeros_like(images[0]), images[2]]
    fits = fit_images(mixed, lm, default_model)
    assert fits[0].converged and fits[2].converged
    assert not fits[1].converged and "too dark" in fits[1].reason
    alone = fit_images([images[2]], lm, default_model)[0]  # float32 products: rounding only
    np.testing.assert_allclose(fits[2].beta, alone.beta, rtol=1e-4, atol=1e-8)
    lost = fit_images(images[:2], np.full_like(lm, np.nan), default_model)
    assert all(not f.converged and f.reason.startswith("pose:") for f in lost)
    with pytest.raises(ValueError, match="images: expected one size"):
        fit_images([images[0], images[0][:64]], lm, default_model)
    assert fit_images([], lm, default_model) == []


def test_solve_psd_is_scipys_cholesky_and_least_squares_when_singular():
    import scipy.linalg

    from shbmm.fitting.batch import _solve_psd

    rng = np.random.default_rng(3)
    x = rng.standard_normal((9, 40))
    a, b = x @ x.T, rng.standard_normal((9, 5))
    want = scipy.linalg.cho_solve(scipy.linalg.cho_factor(a), b)
    assert np.array_equal(_solve_psd(a, b), want)  # the same LAPACK routines: the same bits
    assert np.array_equal(_solve_psd(a, b[:, 0]), want[:, 0])
    low = x[:4].T @ x[:4]  # rank 4 of 40: singular, least squares
    bb = rng.standard_normal(40)
    np.testing.assert_allclose(_solve_psd(low, bb), np.linalg.lstsq(low, bb, rcond=None)[0])


def test_the_solvers_median_is_numpys_bit_for_bit():
    """The robust thresholds' median (one partition) gives numpy.median's number for finite
    arrays of odd and even length, with ties, numpy.nanmedian's with NaN, NaN when empty."""
    from shbmm.fitting.solver import fast_median, robust_sd

    rng = np.random.default_rng(7)
    for i in range(2000):
        n = int(rng.integers(1, 80))
        a = rng.integers(0, 4, n).astype(float) if i % 2 else rng.normal(size=n) * 10.0 ** (i % 7)
        assert fast_median(a) == np.median(a)
    a = rng.normal(size=10_322)
    assert robust_sd(a) == float(1.4826 * np.median(np.abs(a - np.median(a))))
    a[::7] = np.nan
    assert fast_median(a) == np.nanmedian(a)
    assert np.isnan(fast_median(np.array([]))) and robust_sd(np.array([])) == 0.0


def test_batch_takes_the_callers_gram_and_checks_its_shape():
    y, mean, basis, _, _ = _bilinear(np.random.default_rng(4))
    flat = basis.reshape(len(basis), -1)
    own = estimate_beta_ell_batch(y, mean, basis, np.ones(6), settings=EXACT)
    given = estimate_beta_ell_batch(y, mean, basis, np.ones(6), settings=EXACT, gram=flat.T @ flat)
    for a, b in zip(own, given, strict=True):
        np.testing.assert_array_equal(a["beta"], b["beta"])
    wrong = estimate_beta_ell_batch(
        y, mean, basis, np.ones(6), settings=EXACT, gram=2 * flat.T @ flat
    )
    assert not np.allclose(wrong[0]["beta"], own[0]["beta"])  # it is used, not recomputed
    with pytest.raises(ValueError, match=r"gram: expected shape \(54, 54\), got \(54, 53\)"):
        estimate_beta_ell_batch(y, mean, basis, np.ones(6), gram=np.zeros((54, 53)))


def test_gauged_solve_is_the_null_space_solve():
    """The bordered system gives the null-space projection's step, on the gauge's subspace."""
    from shbmm.fitting.batch import _gauged_solve
    from shbmm.fitting.solver import null_space_basis

    rng = np.random.default_rng(5)
    x = rng.standard_normal((40, 12))
    m, c, g = x.T @ x, rng.standard_normal(12), rng.standard_normal(12)
    null = null_space_basis(g, 12)
    want = null @ np.linalg.solve(null.T @ m @ null, null.T @ c)
    got = _gauged_solve(m, c, g / np.linalg.norm(g))
    np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-12)
    assert abs(g @ got) < 1e-12
    np.testing.assert_array_equal(_gauged_solve(m, c, None), np.linalg.solve(m, c))
    m[:, 0] = m[0, :] = 0.0  # singular off the gauge's subspace too: least squares, finite
    assert np.isfinite(_gauged_solve(m, c, np.eye(12)[1])).all()


def test_fit_images_without_conditions_is_the_same_fit(default_model, lightings):
    """``conditions=False`` (the runner's) leaves only the condition numbers out."""
    images, lm = lightings
    with_c = fit_images(images[:3], lm, default_model)
    without = fit_images(images[:3], lm, default_model, conditions=False)
    for a, b in zip(with_c, without, strict=True):
        assert np.isfinite(a.cond_ell) and np.isfinite(a.cond_beta) and a.cond_beta > 1
        assert np.isnan(b.cond_ell) and np.isnan(b.cond_beta)
        np.testing.assert_array_equal(a.beta, b.beta)
        np.testing.assert_array_equal(a.ell, b.ell)
        np.testing.assert_array_equal(a.inliers, b.inliers)
