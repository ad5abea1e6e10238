"""Fitting (α, β, ℓ) against the truth of synthetic scenes; subjects are never exemplars."""

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from shbmm.fitting.fit import (
    FitSettings,
    bilinear_sample,
    estimate_beta_ell,
    fit_image,
    fit_images,
    gauge_vector,
    lighting_error,
)
from shbmm.fitting.pose import rotation_error
from shbmm.geometry import sh
from shbmm.scene.faces import make_face
from shbmm.scene.render import RenderOptions, prepare, render_rig, rig_camera

IDEAL = RenderOptions.ideal()


def _face_error(fit, render):
    """Scale-free relative error of the fitted lighting as irradiance on the face's normals."""
    n = render.geometry.normals_cam[fit.visible]
    return lighting_error(fit.ell, render.ell, normals=n)[0]


def _fits(model, pie, options):
    out = {}
    for s in (0, 1, 2):
        face = make_face(s)
        for pose in ("frontal", "side", "profile"):
            geom = prepare(face, rig_camera(pie, pose))
            for ill in ("f08", "f12", "f16"):
                r = render_rig(face, pie, pose, ill, options=options, geometry=geom)
                out[s, pose, ill] = (r, fit_image(r.image, r.landmarks, model))
    return out


@pytest.fixture(scope="module")
def ideal_fits(default_model, pie):
    return _fits(default_model, pie, IDEAL)


@pytest.fixture(scope="module")
def band_limited_fits(default_model, pie):
    """Shading in the model's lighting class: order-2 SH irradiance, no terminator."""
    return _fits(default_model, pie, RenderOptions.ideal(band_limited=True))


def test_ideal_fits_converge_with_small_residual(ideal_fits):
    res = np.array([f.residual_rms for _, f in ideal_fits.values()])
    assert all(f.converged for _, f in ideal_fits.values())
    # The clamped cosine is outside the order-2 model: at the TRUE albedo, normals and order-2
    # lighting the image is still off by 2.4-4.3 levels; the fit absorbs part of that in beta.
    assert np.median(res) < 2.6 and res.max() < 3.5  # levels; README gives the measured spread
    assert min(f.used_share for _, f in ideal_fits.values()) > 0.85


def test_residual_floor_is_texture_once_shading_is_in_the_model_class(band_limited_fits):
    """What is left is identity texture outside the 99-d SHB span (grain, freckles, moles)."""
    res = np.array([f.residual_rms for _, f in band_limited_fits.values()])
    assert all(f.converged for _, f in band_limited_fits.values())
    assert np.median(res) < 2.0 and res.max() < 2.3  # measured: median 1.6, max 2.12


def test_lighting_within_five_percent_once_shading_is_in_the_model_class(band_limited_fits):
    e = [_face_error(f, r) for r, f in band_limited_fits.values()]
    assert max(e) < 0.05  # measured max 0.037 (f04 in profile, lit from the hidden side: 0.08)


def test_pose_from_exact_landmarks(ideal_fits, pie):
    err = {p: [] for p in pie.poses}
    for (_, pose, _), (_, f) in ideal_fits.items():
        err[pose].append(rotation_error(f.rotation, pie.rotation(pose)))
    assert max(err["frontal"]) < 1.0
    assert max(err["side"]) < 3.0 and max(err["profile"]) < 3.0


def test_pose_error_is_the_shape_estimate_not_the_model_or_solver(default_model, pie):
    """The 1-2 degrees off-frontal come from alpha as landmarks alone can tell it (depth trades
    against yaw and pitch in one weak-perspective view): with alpha the subject's shape
    projected onto the model's span (0.1-0.3 mm RMS away), the same solver is within 0.35
    degrees in every pose, so neither the 99-component span nor the pose solve is the limit."""
    import types

    from shbmm.fitting.pose import fit_pose_shape

    m = default_model
    basis, mean = m.shape_basis.astype(float), m.mean_shape.astype(float).ravel()
    for s in (0, 1):
        face = make_face(s)
        a = np.linalg.lstsq(basis, face.vertices.ravel() - mean, rcond=None)[0]
        span = (mean + basis @ a).reshape(-1, 3)
        assert np.sqrt(np.mean(np.sum((span - face.vertices) ** 2, 1))) < 0.5  # mm
        fixed = types.SimpleNamespace(
            mean_shape=span, shape_basis=basis[:, :0], shape_sigma=m.shape_sigma[:0], mesh=m.mesh
        )
        for pose in ("frontal", "side", "profile"):
            lm = prepare(face, rig_camera(pie, pose)).landmarks
            oracle = fit_pose_shape(lm, fixed, n_shape=0)
            assert rotation_error(oracle.rotation, pie.rotation(pose)) < 0.35
            # The posterior SD says so too. With landmarks good to 0.3 px the known shape pins
            # the pose to 0.3-0.7 degrees; under the shape prior it stays at 1.5-1.9 off-frontal.
            known = fit_pose_shape(lm, fixed, n_shape=0, landmark_sigma=0.3).rotation_sd
            prior = fit_pose_shape(lm, m, landmark_sigma=0.3).rotation_sd
            assert known < 0.7 and prior > known
            if pose != "frontal":
                assert prior > 1.2
            fit = fit_pose_shape(lm, m)
            assert rotation_error(fit.rotation, pie.rotation(pose)) < 2.0 * fit.rotation_sd


def test_lighting_matches_the_truth_on_the_face(ideal_fits):
    e = {k: _face_error(f, r) for k, (r, f) in ideal_fits.items()}
    frontal = [v for (_, p, _), v in e.items() if p == "frontal"]
    side = [v for (_, p, _), v in e.items() if p == "side"]
    assert np.median(frontal) < 0.05 and max(frontal) < 0.08
    assert np.median(side) < 0.06
    assert max(e.values()) < 0.15


def test_gauge_fixes_the_albedo_light_ambiguity(default_model, pie):
    face = make_face(4)
    r = render_rig(face, pie, "frontal", "f11", options=RenderOptions.ideal(gain=0.5))
    a = fit_image(r.image, r.landmarks, default_model)
    b = fit_image(2.0 * r.image, r.landmarks, default_model, settings=FitSettings(floor=12.0))
    g = gauge_vector(default_model)
    assert abs(g @ a.beta) < 1e-6 * np.linalg.norm(g) * np.linalg.norm(a.beta) + 1e-9
    # a brighter image means a brighter light, not a different face
    assert np.allclose(b.ell, 2.0 * a.ell, rtol=0.02, atol=0.02 * np.abs(a.ell).max())
    assert np.linalg.norm(b.beta - a.beta) < 0.05 * np.linalg.norm(a.beta)


def test_camera_and_model_frame_lighting_agree(ideal_fits):
    _, f = ideal_fits[0, "profile", "f08"]
    d = sh.sh_rotation(f.rotation)
    assert np.allclose(f.ell, d @ f.ell_model)


@pytest.mark.parametrize("sigma", [1.0, 2.0])
def test_landmark_noise_does_not_break_the_fit(default_model, pie, sigma):
    rng = np.random.default_rng(int(sigma * 10))
    errs = []
    for s in (5, 6):
        r = render_rig(make_face(s), pie, "frontal", "f08")
        lm = r.landmarks + sigma * rng.standard_normal(r.landmarks.shape)
        f = fit_image(r.image, lm, default_model, settings=FitSettings(landmark_sigma=sigma))
        assert f.converged, f.reason
        errs.append(_face_error(f, r))
    assert max(errs) < 0.10


def test_lower_orders_and_fewer_components(default_model, pie):
    r = render_rig(make_face(7), pie, "frontal", "f08", options=IDEAL)
    full = fit_image(r.image, r.landmarks, default_model)
    for order, k in [(0, 10), (1, 20), (2, 5)]:
        f = fit_image(
            r.image, r.landmarks, default_model, settings=FitSettings(order=order, n_beta=k)
        )
        assert f.converged and f.ell.shape == (sh.n_terms(order),) and f.beta.shape == (k,)
    low = fit_image(r.image, r.landmarks, default_model, settings=FitSettings(order=1))
    assert low.residual_rms > full.residual_rms  # order 1 keeps less of the lighting


@pytest.mark.parametrize(
    ("image", "word"),
    [
        (np.zeros((128, 128)), "dark"),
        (np.full((128, 128), 255.0), "saturated"),
        (np.full((128, 128), 90.0), "flat"),
    ],
)
def test_bad_images_fail_softly(default_model, pie, image, word):
    lm = render_rig(make_face(0), pie, "frontal", "f08").landmarks
    f = fit_image(image, lm, default_model)
    assert not f.converged and word in f.reason
    assert np.isnan(f.residual_rms)


def test_missing_landmarks_fail_softly(default_model, pie):
    r = render_rig(make_face(0), pie, "frontal", "f08")
    f = fit_image(r.image, np.full_like(r.landmarks, np.nan), default_model)
    assert not f.converged and f.reason.startswith("pose")


def test_settings_the_model_cannot_meet(default_model):
    img = np.zeros((16, 16))
    with pytest.raises(ValueError, match="n_beta"):
        fit_image(img, np.zeros((49, 2)), default_model, settings=FitSettings(n_beta=500))
    low = dataclasses.replace(default_model, order=1)
    with pytest.raises(ValueError, match="order"):
        fit_image(img, np.zeros((49, 2)), low, settings=FitSettings(order=2))


def test_estimate_recovers_an_exact_bilinear_model():
    rng = np.random.default_rng(0)
    v, t, k = 400, 9, 6
    mean = rng.uniform(0.2, 1.0, (v, t))
    basis = 0.05 * rng.standard_normal((v, t, k))
    beta = rng.standard_normal(k)
    ell = rng.uniform(20, 60, t)
    y = (mean + basis @ beta) @ ell
    est = estimate_beta_ell(
        y,
        mean,
        basis,
        np.ones(k),
        settings=FitSettings(prior_weight=0.0, dark_level=-1e9, floor=1e9, max_iter=60),
    )
    assert est["converged"]
    assert np.allclose(est["beta"], beta, atol=1e-4) and np.allclose(est["ell"], ell, rtol=1e-5)


def test_bilinear_sample_is_exact_on_affine_images():
    h, w = 20, 30
    vv, uu = np.mgrid[0:h, 0:w]
    img = 3.0 * uu - 2.0 * vv + 5.0
    uv = np.array([[0.0, 0.0], [3.25, 7.5], [28.9, 18.1], [29.0, 19.0], [-0.5, 3.0]])
    got = bilinear_sample(img, uv)
    assert np.allclose(got[:4], 3 * uv[:4, 0] - 2 * uv[:4, 1] + 5) and np.isnan(got[4])
    stack = np.stack([img, img**2, -img])  # a stack: each image's values as alone, bit for bit
    many = bilinear_sample(stack, uv)
    assert many.shape == (3, 5)
    for one, row in zip(stack, many, strict=True):
        np.testing.assert_array_equal(row, bilinear_sample(one, uv))
    holed = img.copy()
    holed[7, 3] = np.nan  # a NaN pixel: NaN where it weighs in, nowhere else
    got = bilinear_sample(holed, np.array([[3.25, 7.5], [3.0, 6.5], [10.5, 10.5]]))
    assert np.isnan(got[:2]).all() and got[2] == pytest.approx(3 * 10.5 - 2 * 10.5 + 5)


def test_lighting_error_is_scale_free():
    t = np.arange(1.0, 10.0)
    assert lighting_error(3.0 * t, t)[0] == pytest.approx(0.0, abs=1e-12)
    assert lighting_error(3.0 * t, t)[1] == pytest.approx(2.0)


def test_shared_sampling_gives_the_same_fit_and_checks_what_it_was_made_for(default_model, pie):
    from shbmm.fitting.fit import prepare_sampling

    face = make_face(9)
    geom = prepare(face, rig_camera(pie, "side"))
    renders = [render_rig(face, pie, "side", i, geometry=geom) for i in ("f04", "f08", "f16")]
    lm = renders[0].landmarks
    shared = prepare_sampling(lm, default_model, renders[0].image.shape)
    for r in renders:
        alone, batch = (
            fit_image(r.image, lm, default_model),
            fit_image(r.image, lm, default_model, sampling=shared),
        )
        for k, v in alone.arrays().items():
            if not k.startswith("time_"):
                np.testing.assert_array_equal(v, batch.arrays()[k], err_msg=k)
    with pytest.raises(ValueError, match="sampling: prepared for images of"):
        fit_image(renders[0].image[:64], lm, default_model, sampling=shared)
    with pytest.raises(ValueError, match="min_cos"):
        fit_image(
            renders[0].image, lm, default_model, sampling=shared, settings=FitSettings(min_cos=0.3)
        )
    hopeless = prepare_sampling(np.full_like(lm, np.nan), default_model, (128, 128))
    f = fit_image(renders[0].image, lm, default_model, sampling=hopeless)
    assert not f.converged and f.reason.startswith("pose:")


BAD_SETTINGS = [
    ("order", 3, "expected an integer from 0 to 2, got 3"),
    ("order", True, "expected an integer from 0 to 2, got True (bool)"),
    ("order", 2.0, "expected an integer from 0 to 2, got 2.0 (float)"),  # would change fit_key
    ("n_beta", 0, "expected an integer >= 1 or None, got 0"),
    ("n_alpha", -1, "expected an integer >= 0 or None, got -1"),
    ("n_alpha", 2.0, "expected an integer >= 0 or None, got 2.0 (float)"),
    ("noise_share", 0, "expected a number > 0, got 0"),
    ("prior_weight", -0.5, "expected a number >= 0, got -0.5"),
    ("gauge", 1, "expected true or false, got 1 (int)"),
    ("max_iter", 0, "expected an integer from 1 to 10000, got 0"),
    ("max_iter", True, "expected an integer from 1 to 10000, got True (bool)"),
    ("max_iter", 10_001, "expected an integer from 1 to 10000, got 10001"),
    ("xi_image", float("nan"), "expected a number >= 0, got nan"),
    ("xi_beta", -1e-3, "expected a number >= 0, got -0.001"),
    ("shadow_k", 0.0, "expected a number > 0, got 0.0"),
    ("highlight_k", "3", "expected a number > 0, got '3' (str)"),
    ("floor", -1, "expected a number >= 0, got -1"),
    ("reweight_iter", -1, "expected an integer >= 0, got -1"),
    ("shadow_ratio", 1.5, "expected a number from 0 to 1, got 1.5"),
    ("dark_level", float("inf"), "expected a finite number, got inf"),
    ("saturation_level", None, "expected a finite number, got None (NoneType)"),
    ("saturation_level", 1.0, "expected more than dark_level=1.0, got 1.0"),
    ("min_cos", 1.2, "expected a number from -1 to 1, got 1.2"),
    ("landmark_sigma", 0, "expected a number > 0, got 0"),
]


@pytest.mark.parametrize(
    ("field", "value", "message"), BAD_SETTINGS, ids=[f"{f}={v!r}" for f, v, _ in BAD_SETTINGS]
)
def test_fit_settings_check_every_field(field, value, message):
    with pytest.raises(ValueError) as info:
        FitSettings(**{field: value})
    assert str(info.value) == f"{field}: {message}"


def test_fit_settings_store_numbers_normalised():
    s = FitSettings(floor=6, n_beta=np.int64(5), gauge=np.bool_(False))
    assert type(s.floor) is float and s.floor == 6.0 and type(s.n_beta) is int
    assert s.gauge is False
    assert FitSettings() == FitSettings(**dataclasses.asdict(FitSettings()))
    with pytest.raises(ValueError, match=r"^floor: expected a number >= 0, got -1$"):
        dataclasses.replace(FitSettings(), floor=-1)


# --- landmarks and poses no face gives: refused, never reported as a fit --------------------


def _spoiled(x: np.ndarray, kind: str, model) -> np.ndarray:
    """The true landmarks ``x`` (L, 2) of a 128 x 128 frontal image, spoiled."""
    from shbmm.geometry.camera import Camera

    c = np.nanmean(x, axis=0)
    y = x.copy()
    if kind == "collinear":
        y[:, 1] = c[1] + 0.01 * (x[:, 0] - c[0])
    elif kind == "coincident":
        y[:] = c
    elif kind == "piled":
        y[:20] = 0.0
    elif kind == "mostly outside":  # 37 of 49 beyond the right edge
        y[:, 0] += 127.5 - np.nanmin(x[:, 0]) - 0.25 * np.ptp(x[:, 0])
    elif kind == "all outside":
        y[:, 0] += 500.0
    elif kind == "pitch 75":
        cam = Camera(pitch=75.0, scale=0.58, center=(64.0, 64.0))
        y = cam.screen(model.mean_shape)[model.mesh.landmark_vertices, :2]
    elif kind == "another image's":  # the side view's landmarks on the frontal image
        y = x * [0.4, 1.0] + [60.0, 0.0]
    return y


SPOILED = {  # kind -> the words of the reason
    "collinear": "pose: the image landmarks lie on a line",
    "coincident": "pose: the image landmarks all coincide",
    "piled": "pose: 20 of 49 landmarks at one position",
    "mostly outside": "landmarks: 37 of 49 usable landmarks lie outside the 128 x 128 image",
    "all outside": "landmarks: 49 of 49 usable landmarks lie outside",
    "pitch 75": "pose: implausible pitch +75.0°",
}


@pytest.mark.parametrize("kind", SPOILED)
def test_degenerate_landmarks_are_refused_with_the_reason(default_model, pie, kind):
    # before: collinear and mostly-outside landmarks converged (pitch -89.5°, a face on a
    # quarter of its landmarks), coincident ones raised ValueError in the sampling
    r = render_rig(make_face(0), pie, "frontal", "f08")
    f = fit_image(r.image, _spoiled(r.landmarks, kind, default_model), default_model)
    assert not f.converged and f.reason.startswith(SPOILED[kind]), f.reason
    assert not f.posed and np.isnan(f.residual_rms) and not f.visible.any()


def test_a_shared_sampling_of_implausible_landmarks_is_refused_too(default_model, pie):
    from shbmm.fitting.fit import prepare_sampling

    r = render_rig(make_face(0), pie, "frontal", "f08")
    lm = _spoiled(r.landmarks, "pitch 75", default_model)
    shared = prepare_sampling(lm, default_model, r.image.shape)
    f = fit_image(r.image, lm, default_model, sampling=shared)
    assert not f.converged and f.reason.startswith("pose: implausible pitch"), f.reason


def test_no_rig_image_is_refused(default_model, ideal_fits):
    """PIE: 3 subjects x 3 poses x 3 flashes (the module's fits); Yale-B: subject 0, one light
    of each subset. The landmark and pose checks do not depend on the light; the full sweep
    (PIE 3 x 3 x 4 and all 65 Yale-B lights) was run once for the change: none refused."""
    from shbmm.scene.rigs import get_rig

    assert all(f.converged for _, f in ideal_fits.values())
    yale = get_rig("yaleb")
    lights = ["A+000E+00", "A+000E+20", "A+050E+00", "A+070E+00", "A+110E+15"]  # subsets 1-5
    for s in (0,):
        face = make_face(s)
        geom = prepare(face, rig_camera(yale, "frontal"))
        for ill in lights:
            r = render_rig(face, yale, "frontal", ill, geometry=geom)
            f = fit_image(r.image, r.landmarks, default_model)
            assert f.converged or "dark" in f.reason, (s, ill, f.reason)


# --- properties: any image, any landmarks -------------------------------------------------


@pytest.fixture(scope="module")
def small_render(small_model, pie):
    """A frontal render on the small model's mesh: a real face for the property tests."""
    return render_rig(make_face(0, resolution=small_model.resolution), pie, "frontal", "f08")


_SIZES = [(3, 3), (8, 8), (1, 200), (40, 9), (64, 64), (128, 128), (200, 100), (1024, 1024)]
_IMAGES = ["face", "black", "white", "constant", "noise", "gradient", "nan", "inf", "face+nan"]
_LANDMARKS = [
    "true",
    "scaled",
    "random",
    "collinear",
    "coincident",
    "nan rows",
    "far",
    "huge",
    "few points",
    "elements",
]


@st.composite
def _images(draw, face):
    """Every kind of image at every size: constant, black, white, noise, NaN / inf pixels."""
    kind = draw(st.sampled_from(_IMAGES))
    shape = (128, 128) if kind.startswith("face") else draw(st.sampled_from(_SIZES))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    img = {
        "black": lambda: np.zeros(shape),
        "white": lambda: np.full(shape, 255.0),
        "constant": lambda: np.full(shape, draw(st.floats(0, 255))),
        "noise": lambda: rng.uniform(0, 255, shape),
        "gradient": lambda: np.add.outer(np.arange(shape[0]), np.arange(shape[1])) * 1.0,
    }.get(kind, lambda: face.image.astype(float))()
    if kind in ("nan", "inf", "face+nan"):
        img = rng.uniform(0, 255, shape) if kind != "face+nan" else img.copy()
        bad = np.nan if "nan" in kind else np.inf
        img.flat[rng.integers(0, img.size, 1 + img.size // 50)] = bad
    return img


@st.composite
def _landmark_sets(draw, face, shape=(128, 128)):
    """(49, 2) landmarks: the true ones, scaled, random, collinear, coincident, mostly NaN,
    far outside, huge, on a few points, or any numbers."""
    kind = draw(st.sampled_from(_LANDMARKS))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    h, w = shape
    true = face.landmarks
    c = np.nanmean(true, 0)
    return {
        "true": lambda: true.copy(),
        "scaled": lambda: (true - c) * draw(st.floats(0.01, 20)) + c,
        "random": lambda: rng.uniform(0, 1, (49, 2)) * [w, h],
        "collinear": lambda: c + rng.uniform(-40, 40, 49)[:, None] * rng.standard_normal(2),
        "coincident": lambda: np.tile(rng.uniform(0, 128, 2), (49, 1)),
        "nan rows": lambda: np.where(rng.random((49, 1)) < 0.8, np.nan, true),
        "far": lambda: true + draw(st.sampled_from([-1e4, 300.0, 1e6])),
        "huge": lambda: rng.uniform(-1, 1, (49, 2)) * 1e300,
        "few points": lambda: rng.uniform(0, 128, (3, 2))[rng.integers(0, 3, 49)],
        "elements": lambda: np.array(
            draw(
                st.lists(
                    st.one_of(st.floats(-50, 200), st.sampled_from([np.nan, np.inf, -1e9])),
                    min_size=98,
                    max_size=98,
                )
            )
        ).reshape(49, 2),
    }[kind]()


def _check_fit(f) -> None:
    """A fit is either converged with finite results, or not with a reason."""
    if f.converged:
        for k in (
            "alpha",
            "beta",
            "ell",
            "ell_model",
            "scale",
            "rotation",
            "t2d",
            "residual_rms",
            "residual_rms_all",
        ):
            assert np.isfinite(getattr(f, k)).all(), k
        assert f.posed and f.visible.any() and 0 < f.used_share <= 1
    else:
        assert f.reason


@pytest.mark.slow
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_a_fit_never_raises_nor_converges_to_non_finite_results(small_model, small_render, data):
    img = data.draw(_images(small_render))
    lm = data.draw(_landmark_sets(small_render, img.shape))
    _check_fit(fit_image(img, lm, small_model))


@pytest.mark.slow
@settings(max_examples=80, deadline=None)
@given(data=st.data())
def test_a_face_with_any_landmarks_fits_or_says_why(small_model, small_render, data):
    noise = np.random.default_rng(1).uniform(0, 255, (128, 128))
    img = data.draw(st.sampled_from([small_render.image, noise]))
    _check_fit(fit_image(img, data.draw(_landmark_sets(small_render)), small_model))


@pytest.mark.parametrize("shape", [(3, 3), (8, 8), (1024, 1024)])
@pytest.mark.parametrize("lm", ["true", "nan"])
def test_tiny_and_large_images_fit_softly(small_model, small_render, shape, lm):
    rng = np.random.default_rng(0)
    x = small_render.landmarks if lm == "true" else np.full((49, 2), np.nan)
    f = fit_image(rng.uniform(0, 255, shape), x, small_model)
    _check_fit(f)
    assert f.converged is False or shape == (1024, 1024)


def test_a_pose_that_puts_the_face_off_the_image_is_not_fitted(default_model, pie):
    from shbmm.fitting.pose import fit_pose_shape

    r = render_rig(make_face(0), pie, "frontal", "f08")
    elsewhere = fit_pose_shape(r.landmarks + np.array([500.0, 0.0]), default_model)
    f = fit_image(r.image, r.landmarks, default_model, pose=elsewhere)  # before: empty means
    assert not f.converged and f.reason.startswith("sampling: no vertex of the fitted face")
    assert not f.posed and np.isnan(f.residual_rms)


# --- issue 26 §4: resolution, landmarks inconsistent with the image -----------------------


def _resized(image, lm, factor):
    """The image resized by ``factor`` (cv2) and its landmarks, pixel centres at integers:
    ``u' = (u + 0.5) factor - 0.5``."""
    import cv2

    h, w = image.shape
    size = (round(w * factor), round(h * factor))
    how = cv2.INTER_AREA if factor < 1 else cv2.INTER_LINEAR
    return cv2.resize(np.asarray(image, np.float32), size, interpolation=how), (
        lm + 0.5
    ) * factor - 0.5


@pytest.mark.slow
@pytest.mark.parametrize(
    ("rig", "pose", "ill", "noisy"),
    [
        ("pie", "side", "f05", False),
        ("pie", "profile", "f11", True),
        ("yaleb", "frontal", "A-050E+00", True),
    ],
)
def test_light_and_pose_do_not_depend_on_the_resolution(default_model, rig, pose, ill, noisy):
    """0.5x, 1x, 2x, 4x of one render: the same pose (to 0.01°) and light (irradiance on the
    face within 4 % of the 1x fit over 0.5-4x, 1 % over 1-4x; measured 3.3 % / 0.5 %, the 0.5x
    image being half the data). Before, with the landmark SD in image pixels, the rotation
    moved 0.3-9° and the light up to 12 % (profile, 2 px landmark noise)."""
    import _disksets as D

    from shbmm.geometry.mesh import vertex_normals
    from shbmm.scene.render import RenderOptions

    r = D.renders(3, rig, pose, [ill])[0][0]
    lm = r.landmarks
    if noisy:  # the sensor's noise, 8 bits, and 2 px of landmark noise
        from shbmm.data.synthetic import render_subject
        from shbmm.scene.rigs import get_rig

        opts = RenderOptions(landmark_noise=2.0)
        r = render_subject(3, get_rig(rig), pose, [ill], options=opts, resolution=D.RES)[0]
        lm = r.landmarks + np.random.default_rng(1).normal(0, 2.0, lm.shape)
    fits = {k: fit_image(*_resized(r.image, lm, k), default_model) for k in (0.5, 1, 2, 4)}
    one = fits[1]
    normals = vertex_normals(default_model.shape(one.alpha), default_model.triangles)
    n = (normals @ one.rotation.T)[one.visible]
    for k, f in fits.items():
        assert f.converged, (k, f.reason)
        assert rotation_error(f.rotation, one.rotation) < 0.01, k
        err = lighting_error(f.ell, one.ell, normals=n)[0]
        assert err < (0.04 if k < 1 else 0.01), (k, err)


@pytest.mark.slow
def test_landmarks_inconsistent_with_the_image_are_refused(default_model, pie):
    """One landmark 30 % of the face's diameter off: before, a converged fit (exit 0)."""
    r = render_rig(make_face(4), pie, "side", "f08")
    x = r.landmarks.copy()
    k = 43  # radially outward; some moves (e.g. rows 8, 16, 20 here) pose and shape absorb
    ok = np.isfinite(x).all(1)
    radius = np.sqrt(np.mean(np.sum((x[ok] - x[ok].mean(0)) ** 2, 1)))
    d = x[k] - x[ok].mean(0)
    x[k] += 0.6 * radius * d / np.linalg.norm(d)
    for f in (fit_image(r.image, x, default_model), *fit_images([r.image], x, default_model)):
        assert not f.converged and not f.posed
        assert f.reason.startswith(f"landmarks: inconsistent with the image (landmark {k} ")
    assert fit_image(r.image, r.landmarks, default_model).converged


@pytest.mark.slow
def test_a_face_mostly_outside_the_frame_is_refused(default_model, pie):
    from shbmm.fitting.pose import fit_pose_shape

    r = render_rig(make_face(0), pie, "frontal", "f08")
    shifted = fit_pose_shape(r.landmarks + np.array([75.0, 0.0]), default_model)
    f = fit_image(r.image, r.landmarks, default_model, pose=shifted)
    assert not f.converged and not f.posed
    assert f.reason.startswith("landmarks: inconsistent with the image (only ")
    assert "of the fitted face inside the 128 x 128 frame" in f.reason


def test_frame_problem_counts_the_vertices_inside():
    from shbmm.fitting.plausibility import frame_problem

    uv = np.column_stack([np.linspace(0, 200, 101), np.full(101, 10.0)])  # 64 of 101 inside
    assert frame_problem(uv, (128, 128)) == ""
    assert "only 32% of the fitted face" in frame_problem(uv, (128, 64))
