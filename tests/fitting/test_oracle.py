"""Oracle fits (shbmm.fitting.oracle): each stage given the truth returns that truth, and no
oracle is the plain fit."""

from __future__ import annotations

import numpy as np
import pytest

from shbmm.data.synthetic import render_subject
from shbmm.fitting.fit import fit_images
from shbmm.fitting.oracle import (
    Oracles,
    beta_given_ell,
    ell_given_basis,
    fit_images_oracle,
    true_alpha,
)
from shbmm.pipeline.oracle import render_truth
from shbmm.scene.render import RenderOptions
from shbmm.scene.rigs import get_rig

ILLS = ["f05", "f08", "f11"]


@pytest.fixture(scope="module")
def scene(small_model):
    """Subject 0, side pose, three flashes, rendered on the small model's mesh."""
    rig = get_rig("pie")
    renders = render_subject(0, rig, "side", ILLS, resolution=small_model.resolution)
    by_name = dict(zip(ILLS, renders, strict=True))
    rows = [{"kind": "single", "illumination": n} for n in ILLS]
    truth = render_truth(renders, rows, by_name, rig.ambient, small_model.order)
    return [r.image for r in renders], renders[0].landmarks, truth, renders


def test_no_oracle_is_the_plain_fit(scene, small_model):
    images, lm, truth, _ = scene
    plain = fit_images(images, lm, small_model)
    oracle = fit_images_oracle(images, lm, small_model, truth, oracles=Oracles())
    for a, b in zip(plain, oracle, strict=True):
        for key, value in a.arrays().items():
            if key.startswith("time_"):  # clocks
                continue
            np.testing.assert_array_equal(value, b.arrays()[key], err_msg=key)


def test_true_pose_fit_has_the_true_rotation(scene, small_model):
    images, lm, truth, renders = scene
    plain = fit_images(images, lm, small_model)[0]
    fit = fit_images_oracle(images, lm, small_model, truth, oracles=Oracles(pose=True))[0]
    cam = renders[0].geometry.camera
    np.testing.assert_array_equal(fit.rotation, cam.rotation)
    np.testing.assert_array_equal(fit.t2d, cam.t2d)
    assert fit.scale == cam.scale and fit.converged
    assert not np.allclose(plain.rotation, cam.rotation, atol=1e-6)  # the plain fit is not it


def test_true_alpha_is_the_projection(scene, small_model):
    images, lm, truth, _ = scene
    fit = fit_images_oracle(images, lm, small_model, truth, oracles=Oracles(alpha=True))[0]
    alpha = true_alpha(truth.vertices, small_model)
    np.testing.assert_array_equal(fit.alpha, alpha)
    # independent: the projection's residual is orthogonal to the basis (normal equations)
    resid = (truth.vertices - small_model.shape(alpha)).ravel()
    assert np.abs(small_model.shape_basis.T @ resid).max() < 1e-8 * np.abs(resid).max()
    both = fit_images_oracle(
        images, lm, small_model, truth, oracles=Oracles(pose=True, alpha=True)
    )[0]
    np.testing.assert_array_equal(both.alpha, alpha)


def test_true_ell_fits_return_exactly_the_given_ell(scene, small_model):
    images, lm, truth, _ = scene
    fits = fit_images_oracle(images, lm, small_model, truth, oracles=Oracles(ell=True))
    for fit, ell in zip(fits, truth.ells, strict=True):
        np.testing.assert_array_equal(fit.ell, ell)
        assert fit.converged and np.isfinite(fit.beta).all()


def test_beta_given_ell_recovers_a_model_face():
    """A face inside the span, lit by a known ℓ, without noise: β comes back (prior ~0)."""
    rng = np.random.default_rng(0)
    v, t, k = 400, 9, 5
    mean, basis = rng.uniform(0.2, 1, (v, t)), rng.normal(0, 0.05, (v, t, k))
    beta, ell = rng.normal(0, 1, k), np.array([60, 10, -5, 3, 1, 0.5, 0.2, -0.3, 0.1])
    y = (mean + basis @ beta) @ ell
    est = beta_given_ell(y, mean, basis, np.full(k, 1e6), ell)
    np.testing.assert_allclose(est["beta"], beta, rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(est["rendered"], y, rtol=1e-9)


def test_ell_given_basis_ignores_a_cast_shadow():
    rng = np.random.default_rng(1)
    b = rng.uniform(0.1, 1, (500, 9)) * np.r_[1, rng.uniform(-0.3, 0.3, 8)]
    ell = np.array([200, 20, -10, 5, 2, 1, 0, 0, 0.5])
    y = b @ ell
    y[:40] *= 0.2  # a cast shadow over 8 % of the samples
    est = ell_given_basis(y, b)
    np.testing.assert_allclose(est["ell"], ell, rtol=1e-8, atol=1e-9)
    assert not est["inliers"][:40].any() and est["inliers"][40:].all()


def test_own_basis_delights_to_the_albedo(small_model):
    """Band-limited, shadow- and noise-free image: the own basis explains it up to the
    sampling of a coarse mesh, so ℓ is near the true one and the de-lit values near the
    albedo (the plain fit's are the albedo only up to the model's gauge and its span)."""
    from shbmm.fitting.fit import lighting_error
    from shbmm.fitting.lighting import delight
    from shbmm.pipeline.oracle import _own_terms

    rig = get_rig("pie")
    opts = RenderOptions.ideal(band_limited=True)
    renders = render_subject(
        1, rig, "frontal", ["f08"], options=opts, resolution=small_model.resolution
    )
    rows = [{"kind": "single", "illumination": "f08"}]
    truth = render_truth(renders, rows, {"f08": renders[0]}, rig.ambient, small_model.order)
    albedo = renders[0].geometry.face.albedo
    errors = {}
    for oracles in (Oracles(), Oracles(pose=True, alpha=True, own_basis=True)):
        fit = fit_images_oracle(
            [renders[0].image], renders[0].landmarks, small_model, truth, oracles=oracles
        )[0]
        terms = _own_terms(fit, truth.basis) if oracles.own_basis else None
        d = delight(fit, small_model, terms=terms)
        seen = np.isfinite(d) & fit.inliers
        assert seen.sum() > 1000
        errors[oracles.own_basis] = (
            lighting_error(fit.ell, truth.ells[0])[1],
            np.median(np.abs(d[seen] / albedo[seen] - 1)),
        )
    assert errors[True][0] < 0.05 < errors[False][0]
    assert errors[True][1] < 0.02 < 0.2 < errors[False][1]


@pytest.mark.parametrize(("field", "value"), [("pose", 1), ("ell", 0.5), ("own_basis", "yes")])
def test_bad_oracle_field_is_one_line(field, value):
    with pytest.raises(ValueError, match=rf"^{field}: ") as err:
        Oracles(**{field: value})
    assert "\n" not in str(err.value)


def test_document_and_active():
    assert not Oracles().active and Oracles().document() == {}
    o = Oracles(ell=True, own_basis=True)
    assert o.active and o.document() == {"ell": True, "own_basis": True}


def test_beta_given_ell_holds_the_gauge():
    """With the fit's gauge, a face inside the span whose β obeys it comes back, and every
    solution obeys it (the overall albedo is then the lighting's)."""
    rng = np.random.default_rng(2)
    v, t, k = 400, 9, 5
    mean, basis = rng.uniform(0.2, 1, (v, t)), rng.normal(0, 0.05, (v, t, k))
    gauge = rng.normal(0, 1, k)
    beta = rng.normal(0, 1, k)
    beta -= gauge * (gauge @ beta) / (gauge @ gauge)  # inside the gauge
    ell = np.array([60, 10, -5, 3, 1, 0.5, 0.2, -0.3, 0.1])
    y = (mean + basis @ beta) @ ell
    est = beta_given_ell(y, mean, basis, np.full(k, 1e6), ell, gauge=gauge)
    np.testing.assert_allclose(est["beta"], beta, rtol=1e-6, atol=1e-8)
    off = beta_given_ell(1.3 * y, mean, basis, np.full(k, 1e6), ell, gauge=gauge)
    assert abs(gauge @ off["beta"]) < 1e-9 * np.abs(off["beta"]).max()


def test_ell_gauge_scales_the_true_ell_by_the_faces_albedo(scene, small_model):
    images, lm, truth, _ = scene
    from shbmm.fitting.solver import gauge_vector

    fits = fit_images_oracle(
        images, lm, small_model, truth, oracles=Oracles(ell=True, ell_gauge=True)
    )
    ratio = np.mean(truth.basis[:, 0]) / np.mean(small_model.mean_shb[:, 0])
    assert abs(ratio - 1) > 0.01  # this face's albedo is not the mean's: the scale matters
    g = gauge_vector(small_model)
    for fit, ell in zip(fits, truth.ells, strict=True):
        np.testing.assert_allclose(fit.ell, ratio * ell, rtol=1e-6, atol=1e-6)
        assert abs(g @ fit.beta) < 1e-6 * np.abs(fit.beta).max()


def test_ell_visible_is_the_true_ell_only_when_the_shading_is_band_limited(small_model):
    """The best order-2 ℓ of the visible face (own basis, least squares) is the SH projection
    of the lights when the shading is order 2; under a point light's clamped cosine it is not:
    the analytic reason a true-ℓ oracle can be a wrong one for the fit."""
    from shbmm.fitting.fit import lighting_error

    rig = get_rig("pie")
    errors = {}
    for band in (True, False):
        opts = RenderOptions.ideal(band_limited=band)
        r = render_subject(
            1, rig, "frontal", ["f05"], options=opts, resolution=small_model.resolution
        )
        rows = [{"kind": "single", "illumination": "f05"}]
        truth = render_truth(r, rows, {"f05": r[0]}, rig.ambient, small_model.order)
        fit = fit_images_oracle(
            [r[0].image],
            r[0].landmarks,
            small_model,
            truth,
            oracles=Oracles(pose=True, alpha=True, ell_visible=True),
        )[0]
        errors[band] = lighting_error(fit.ell, truth.ells[0])[1]
    assert errors[True] < 0.05 < errors[False]


@pytest.mark.parametrize(
    "fields",
    [
        {"ell": True, "ell_visible": True},
        {"own_basis": True, "ell_visible": True},
        {"ell_gauge": True},
    ],
)
def test_the_ell_oracles_do_not_combine(fields):
    with pytest.raises(ValueError, match=r"^(ell_visible|ell_gauge): expected"):
        Oracles(**fields)
