"""De-lighting, re-lighting and cast shadows against the truth of synthetic scenes."""

import numpy as np
import pytest

from shbmm.diagnostics.truth import PAPER_DELIGHT, delighting_variance, shadow_agreement
from shbmm.fitting.fit import fit_image, lighting_error
from shbmm.fitting.lighting import (
    cast_error,
    delight,
    frame_of_fit,
    frontal_frame,
    relight,
    vertex_terms,
)
from shbmm.scene.faces import make_face
from shbmm.scene.render import RenderOptions, prepare, render_rig, rig_camera


@pytest.fixture(scope="module")
def subject8(pie):
    face = make_face(8)
    geom = prepare(face, rig_camera(pie, "frontal"))
    return {
        ill: render_rig(face, pie, "frontal", ill, geometry=geom)
        for ill in ("f08", "f04", "f05", "f11", "f12", "f15")
    }


@pytest.fixture(scope="module")
def fits8(subject8, default_model):
    return {k: fit_image(r.image, r.landmarks, default_model) for k, r in subject8.items()}


def _true_albedo(render):
    g = render.geometry
    a = np.full(render.mask.shape, np.nan)
    a[g.pixels[:, 0], g.pixels[:, 1]] = g.albedo
    return a


def _scaled_error(x, y):
    """Relative RMS distance of x from y after the best scale, on pixels where both exist."""
    ok = np.isfinite(x) & np.isfinite(y)
    x, y = x[ok], y[ok]
    return np.linalg.norm((x @ y) / (x @ x) * x - y) / np.linalg.norm(y)


def test_delit_image_is_close_to_the_albedo(subject8, fits8, default_model):
    for ill in ("f08", "f04", "f12", "f15"):
        r, f = subject8[ill], fits8[ill]
        d = delight(f, default_model, image=r.image)
        alb = _true_albedo(r)
        raw = np.where(np.isfinite(d), r.image, np.nan)
        assert _scaled_error(d, alb) < 0.16, ill  # measured 0.06 frontal flash, 0.13-0.14 side
        assert _scaled_error(d, alb) < 0.3 * _scaled_error(raw, alb), ill


def test_relighting_to_the_own_lighting_gives_the_input_back(subject8, fits8, default_model):
    r, f = subject8["f04"], fits8["f04"]
    out = relight(f, f, default_model, image=r.image, cast_shadows=False)
    shading = frame_of_fit(f, default_model, r.image.shape).draw(
        vertex_terms(f, default_model)["shading"], default_model.triangles
    )
    lit = np.isfinite(shading) & (shading > 0.5 * np.nanmedian(shading)) & r.mask
    assert np.allclose(out[lit], r.image[lit], atol=1e-6)


def test_relit_image_approaches_the_true_image_under_the_target_light(pie, default_model):
    # subject 9 under a side light, re-lit as subject 10 under the frontal flash: the result
    # must be closer to subject 9's own frontal-flash image than the input is
    src = render_rig(make_face(9), pie, "frontal", "f04")
    want = render_rig(make_face(9), pie, "frontal", "f08")
    tgt = render_rig(make_face(10), pie, "side", "f08")  # another subject, another pose
    fs = fit_image(src.image, src.landmarks, default_model)
    ft = fit_image(tgt.image, tgt.landmarks, default_model)
    out = relight(fs, ft, default_model, image=src.image)
    m = src.mask & want.mask & np.isfinite(out)
    before = np.sqrt(np.mean((src.image[m] - want.image[m]) ** 2))
    after = np.sqrt(np.mean((out[m] - want.image[m]) ** 2))
    assert after < 0.6 * before


def test_eq13_beats_eq9_and_cast_errors_find_shadows(subject8, fits8, default_model):
    ious = []
    for ill in ("f04", "f05", "f11", "f12"):
        a = shadow_agreement(fits8[ill], default_model, subject8[ill].image, subject8[ill])
        assert a["albedo_error_eq13"] < a["albedo_error_eq9"], ill
        assert a["shadow_pixels"] > 50
        ious.append(a["iou"])
    assert np.median(ious) > 0.25  # measured ~0.4; README says why the paper-level 0.6 is missed


def test_cast_error_keeps_only_strong_darkening(fits8):
    f = fits8["f04"]
    low = f.thresholds[0]
    # removes half the shading | a third | 90 % but less than the fit's threshold | brighter | NaN
    e = np.array([-50.0, -30.0, -0.9 * low, 2 * low, np.nan])
    shading = np.array([100.0, 100.0, low, 100.0, 100.0])
    out = cast_error(e, f, shading)
    assert out[0] == -50.0 and (out[1:4] == 0.0).all() and np.isnan(out[4])


def test_results_exist_per_vertex_and_in_a_frontal_frame(fits8, default_model):
    f = fits8["f08"]
    per_vertex = delight(f, default_model)
    assert per_vertex.shape == (default_model.n_vertices,)
    assert np.isfinite(per_vertex[f.visible]).all() and np.isnan(per_vertex[~f.visible]).all()
    img = delight(f, default_model, frame=frontal_frame(default_model))
    assert img.shape == (128, 128) and np.isfinite(img).sum() > 4000


def test_delighting_removes_most_lighting_variation(default_model):
    res = delighting_variance(default_model, 11)
    assert res["n_images"] == 40 and res["converged"] == 40
    assert res["ratio"] <= PAPER_DELIGHT["ratio"]
    assert res["original"] > 15


def test_specular_highlights_stay_out_of_the_solve(pie, default_model):
    face = make_face(12)
    r = render_rig(face, pie, "frontal", "f08", options=RenderOptions(specular=True))
    r0 = render_rig(face, pie, "frontal", "f08")
    f = fit_image(r.image, r.landmarks, default_model)
    f0 = fit_image(r0.image, r0.landmarks, default_model)
    assert f.converged
    normals = r.geometry.normals_cam[f.visible]
    # the highlights barely move the lighting (as irradiance on the face)
    assert lighting_error(f.ell, f0.ell, normals=normals)[0] < 0.03
    assert (r.image > r0.image + 10).sum() > 30  # there were highlights to ignore


def test_vertex_terms_of_a_batch_equal_one_by_one(fits8, default_model):
    from shbmm.fitting.lighting import vertex_terms_batch

    fits = list(fits8.values())
    batch = vertex_terms_batch(fits, default_model)
    for f, t in zip(fits, batch, strict=True):
        one = vertex_terms(f, default_model)
        for k in ("basis", "albedo", "shading"):
            np.testing.assert_allclose(t[k], one[k], rtol=1e-5, atol=1e-4, err_msg=k)
        a, b = delight(f, default_model), delight(f, default_model, terms=t)
        assert np.nanmax(np.abs(a - b)) < 1e-5  # reflectance in [0, 1]: rounding only
    assert vertex_terms_batch([], default_model) == []
