"""Cast-shadow detection (shbmm.fitting.shadows) against the truth of synthetic scenes."""

import numpy as np
import pytest

from shbmm.diagnostics.truth import shadow_agreement
from shbmm.fitting.fit import fit_image
from shbmm.fitting.shadows import cast_shadow_mask, light_from_ell
from shbmm.geometry import sh
from shbmm.scene.faces import make_face
from shbmm.scene.render import RenderOptions, prepare, render_rig, rig_camera

SIDE_FLASHES = ("f04", "f05", "f11", "f12")


def _angle(a, b):
    c = np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b))
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def _hemisphere(n=2000):
    rng = np.random.default_rng(3)
    v = rng.standard_normal((n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    return v[v[:, 2] > 0.2]


@pytest.mark.parametrize("az, el", [(45, 10), (-75, 10), (0, 40), (30, -25)])
def test_light_from_ell_recovers_an_exact_directional_light(az, el):
    from shbmm.scene.rigs import light_direction

    d = light_direction(az, el)
    ell = sh.ambient_ell(30.0) + sh.directional_ell(d, 230.0)
    light = light_from_ell(ell, _hemisphere())
    assert _angle(light.direction, d) < 0.2
    assert light.intensity == pytest.approx(230.0, rel=1e-2)
    assert light.ambient == pytest.approx(30.0, rel=2e-2)
    assert light.residual < 1e-2 * 230.0


def test_light_from_ell_rejects_a_lighting_of_the_wrong_order():
    with pytest.raises(ValueError, match="order-2"):
        light_from_ell(np.zeros(4), _hemisphere())
    with pytest.raises(ValueError, match="normals"):
        light_from_ell(np.ones(9), np.ones((5, 3)))
    with pytest.raises(ValueError, match="finite"):
        light_from_ell(np.full(9, np.nan), _hemisphere())


def test_azimuth_elevation_inverts_the_rig_convention():
    from shbmm.fitting.shadows import Light
    from shbmm.scene.rigs import light_direction

    for az, el in [(0, 0), (60, 10), (-75, -20), (135, 30)]:
        light = Light(light_direction(az, el), 1.0, 0.0, 0.0)
        assert light.azimuth_elevation == pytest.approx((az, el), abs=1e-9)


def test_bad_inputs_to_the_detector_and_the_mask_name_the_argument(pie, default_model):
    from shbmm.fitting.lighting import delight

    r = render_rig(make_face(8), pie, "frontal", "f04")
    f = fit_image(r.image, r.landmarks, default_model)
    with pytest.raises(ValueError, match="image"):
        cast_shadow_mask(f, default_model, r.image[None])
    with pytest.raises(ValueError, match="cast_mask"):
        delight(f, default_model, image=r.image, cast_mask=np.zeros((4, 4), bool))


@pytest.fixture(scope="module")
def ideal8(pie):
    face = make_face(8)
    geom = prepare(face, rig_camera(pie, "frontal"))
    opts = RenderOptions.ideal()
    return {
        i: render_rig(face, pie, "frontal", i, geometry=geom, options=opts) for i in SIDE_FLASHES
    }


def test_fitted_light_direction_is_close_to_the_flash_on_ideal_renders(ideal8, default_model):
    for ill, r in ideal8.items():
        f = fit_image(r.image, r.landmarks, default_model)
        found = cast_shadow_mask(f, default_model, r.image)
        # measured 0.96-1.76 degrees (the fitted normals are the mean shape's plus α) and an
        # ambient / light ratio of 0.108-0.148 against the rig's 30 / 230 = 0.130
        assert _angle(found.light.direction, r.directions[0]) < 3.0, ill
        assert found.light.ambient / found.light.intensity == pytest.approx(30 / 230, rel=0.3)


@pytest.fixture(scope="module")
def side_lit8(pie, default_model):
    face = make_face(8)
    out = {}
    for pose in ("frontal", "side"):
        geom = prepare(face, rig_camera(pie, pose))
        for ill in SIDE_FLASHES:
            r = render_rig(face, pie, pose, ill, geometry=geom)
            out[pose, ill] = shadow_agreement(
                fit_image(r.image, r.landmarks, default_model), default_model, r.image, r
            )
    return out


def test_detected_cast_shadows_overlap_the_truth(side_lit8):
    iou = np.array([a["iou"] for a in side_lit8.values()])
    ecast = np.array([a["iou_ecast"] for a in side_lit8.values()])
    # measured on subject 8: median IoU 0.640 (E_cast alone 0.518), precision 0.74-1.0,
    # light direction 1.1-2.6 degrees off
    assert np.median(iou) > 0.55
    assert np.median(iou) > np.median(ecast) + 0.08
    assert min(a["precision"] for a in side_lit8.values()) > 0.6
    for a in side_lit8.values():
        assert a["light_error_deg"] < 4.0
        assert 0.0 <= a["undetectable_share"] <= 1.0


def test_eq13_still_beats_eq9_with_the_new_detector(side_lit8):
    better = [a["albedo_error_eq13"] < a["albedo_error_eq9"] for a in side_lit8.values()]
    assert np.mean(better) >= 0.75
    # Eq. 13 removing the detected mask instead of E_cast: measured better than Eq. 9 in 8/8
    masked = [a["albedo_error_eq13_mask"] < a["albedo_error_eq9"] for a in side_lit8.values()]
    assert np.mean(masked) >= 0.75


def test_detection_is_empty_without_cast_shadows(pie, default_model):
    face = make_face(8)
    r = render_rig(face, pie, "frontal", "f04", options=RenderOptions(cast_shadows=False))
    f = fit_image(r.image, r.landmarks, default_model)
    found = cast_shadow_mask(f, default_model, r.image)
    assert found.predicted.any()  # the fitted shape would cast some
    # but the image shows none: measured 18 of 195 predicted pixels kept
    assert found.mask.sum() < 0.2 * found.predicted.sum()


def test_shadow_report_names_a_bad_rig(default_model):
    from shbmm.diagnostics.truth import shadow_report

    with pytest.raises(ValueError, match="rig"):
        shadow_report(default_model, [0], rig="multipie")


def test_shadow_report_command_prints_the_medians(default_model, tmp_path, capsys):
    from shbmm.cli import main

    path = default_model.save(tmp_path / "m.npz")
    assert main(["shadow-report", "--subjects", "1", "--model", str(path)]) == 0
    out = capsys.readouterr().out
    assert "median IoU" in out and "| side | f04 |" in out and "8 images" in out


def test_light_from_ell_says_when_no_light_explains_ell():
    with pytest.raises(ValueError, match="no directional light"):
        light_from_ell(-sh.ambient_ell(30.0), _hemisphere())
    with pytest.raises(ValueError, match="unit"):
        light_from_ell(sh.ambient_ell(30.0), 2.0 * _hemisphere())
    with pytest.raises(ValueError, match="n_directions"):
        light_from_ell(sh.ambient_ell(30.0), _hemisphere(), n_directions=0)


def test_classify_shadows_checks_its_arrays():
    from shbmm.fitting.shadows import classify_shadows

    z, p = np.zeros((8, 8)), np.zeros((8, 8), bool)
    with pytest.raises(ValueError, match="one"):
        classify_shadows(z, z, np.zeros((4, 4)), p, 1.0)
    with pytest.raises(ValueError, match="noise_sd"):
        classify_shadows(z, z, z, p, float("nan"))
    with pytest.raises(ValueError, match="radius"):
        classify_shadows(z, z, z, p, 1.0, radius=-1)


def test_detector_refuses_a_failed_fit_and_a_per_vertex_mask(pie, default_model):
    from shbmm.fitting.lighting import delight

    r = render_rig(make_face(8), pie, "frontal", "f04")
    failed = fit_image(np.zeros_like(r.image), r.landmarks, default_model)  # too dark: no pose
    assert not failed.converged
    with pytest.raises(ValueError, match="fit"):
        cast_shadow_mask(failed, default_model, r.image)
    f = fit_image(r.image, r.landmarks, default_model)
    with pytest.raises(ValueError, match="cast_mask"):
        delight(f, default_model, cast_mask=np.zeros(r.image.shape, bool))
