"""The renderer against analytic truth: SH irradiance bound, brute-force shadows, sensor; and
the scene's two sizes (issue 11, model order): ``[render] image_size`` (square images of
another side, the scale in proportion) and ``[render] mesh`` (the mesh the faces are rendered
on, apart from the model's), through the renderer, the fit-cache keys and the runner; and a
coarse model fitted to a fine-mesh scene, against the truth."""

from __future__ import annotations

from types import SimpleNamespace

import cv2
import numpy as np
import pytest

import shbmm.pipeline.fitcache as fitcache
from shbmm.data.synthetic import render_subject, synthetic_table
from shbmm.experiment.config import load_experiment
from shbmm.fitting.fit import FitSettings, fit_image, lighting_error
from shbmm.fitting.pose import rotation_error
from shbmm.geometry import sh
from shbmm.geometry.camera import Camera
from shbmm.geometry.mesh import face_mesh
from shbmm.pipeline.items import WorkItem
from shbmm.pipeline.runner import compute_features
from shbmm.scene.faces import make_face
from shbmm.scene.render import RenderOptions, prepare, render, render_rig, rig_camera, shade
from shbmm.scene.rigs import get_rig, light_direction

IDEAL = RenderOptions.ideal()


@pytest.fixture(scope="module")
def geom(face):
    return prepare(face, Camera())


def _pixels(r):
    g = r.geometry
    return r.image[g.pixels[:, 0], g.pixels[:, 1]]


@pytest.mark.parametrize(("az", "el"), [(0, 0), (40, 20), (-70, -10), (95, 0)])
def test_ideal_image_is_albedo_times_sh_irradiance_within_kernel_bound(geom, az, el):
    d = light_direction(az, el)[None]
    e, amb = np.array([200.0]), 20.0
    r = shade(geom, d, e, amb, options=IDEAL)
    img = _pixels(r)
    exact = geom.albedo * (amb + e[0] * np.maximum(geom.normals @ d[0], 0))
    assert np.allclose(img, exact, rtol=1e-5, atol=1e-3)  # no effect but Lambert + ambient
    approx = geom.albedo * (sh.sh_basis(geom.normals) @ r.ell)
    err = np.abs(img - approx)
    bound = geom.albedo * 0.09375 * e[0]
    assert (err <= bound + 1e-3).all()
    assert err.max() > 0.2 * bound.max()  # the bound is not vacuous: truncation shows


@pytest.mark.parametrize(("az", "el"), [(0, 0), (-70, -10)])
def test_band_limited_shading_is_exactly_the_order_two_irradiance(geom, az, el):
    d = light_direction(az, el)[None]
    r = shade(geom, d, np.array([200.0]), 20.0, options=RenderOptions.ideal(band_limited=True))
    # closed form of the order-2 clamped cosine: 1/4 + t/2 + (5/32)(3t² − 1), t = n·d
    t = geom.normals @ d[0]
    exact = geom.albedo * (20.0 + 200.0 * (0.25 + 0.5 * t + 5.0 / 32.0 * (3.0 * t * t - 1.0)))
    assert np.allclose(_pixels(r), exact, rtol=1e-5, atol=1e-3)
    clamped = shade(geom, d, np.array([200.0]), 20.0, options=IDEAL)
    assert np.abs(_pixels(clamped) - exact).max() > 5.0  # the terminator is what changed


def test_ambient_alone_is_exact_in_band_zero(geom):
    r = shade(geom, np.zeros((0, 3)), np.zeros(0), 50.0, options=IDEAL)
    assert np.allclose(_pixels(r), 50.0 * geom.albedo, rtol=1e-5)
    assert np.allclose(r.ell[1:], 0) and r.ell[0] == pytest.approx(50 * np.sqrt(4 * np.pi))


def _moller_trumbore(points, d, v, tris, eps):
    """Brute force: does the ray points + t d (t > eps) hit any triangle? (p,) bool."""
    a, b, c = v[tris[:, 0]], v[tris[:, 1]], v[tris[:, 2]]
    e1, e2 = b - a, c - a
    pvec = np.cross(d, e2)
    det = (e1 * pvec).sum(1)
    ok = np.abs(det) > 1e-12
    inv = np.where(ok, 1 / np.where(ok, det, 1), 0)
    s = points[:, None, :] - a[None]
    u = (s * pvec[None]).sum(-1) * inv
    q = np.cross(s, e1[None])
    w = (q @ d) * inv
    t = (q * e2[None]).sum(-1) * inv
    tol = 1e-9
    hit = ok & (u >= -tol) & (w >= -tol) & (u + w <= 1 + tol) & (t > eps)
    return hit.any(1)


@pytest.mark.slow
def test_cast_shadows_equal_brute_force_ray_tests():
    face = make_face(3, resolution=31)
    geom = prepare(face, Camera(yaw=20))
    d = light_direction(70, 15) @ Camera(yaw=20).rotation.T
    r = shade(geom, d[None], [200.0], 10.0, options=RenderOptions.ideal(cast_shadows=True))
    mask = r.shadow[0][geom.pixels[:, 0], geom.pixels[:, 1]]
    assert mask.sum() > 20  # the nose shadows the cheek
    eps = 1e-3 * np.linalg.norm(np.ptp(geom.vertices_cam, axis=0))
    facing = geom.normals @ d > 0
    brute = _moller_trumbore(geom.points, d, geom.vertices_cam, face.mesh.triangles, eps) & facing
    assert (mask == brute).mean() > 0.998  # equal up to points within eps of an edge
    assert (mask & ~brute).sum() + (~mask & brute).sum() <= 3
    # a shadowed pixel keeps only its ambient term
    img = _pixels(r)
    assert np.allclose(img[mask], 10.0 * geom.albedo[mask], rtol=1e-5)


def test_side_light_shadows_fall_away_from_the_light(geom):
    d = light_direction(-55, 5)[None]  # from the subject's left: image right
    r = shade(geom, d, [200.0], 10.0, options=RenderOptions.ideal(cast_shadows=True))
    _, cols = np.nonzero(r.shadow[0])
    nose_u = geom.screen[geom.face.mesh.landmarks["prn"], 0]
    assert len(cols) > 30 and np.median(cols) < nose_u  # the nose shadow lies on the image left
    frontal = shade(
        geom,
        light_direction(0, 0)[None],
        [200.0],
        10.0,
        options=RenderOptions.ideal(cast_shadows=True),
    )
    assert frontal.shadow.sum() < 0.2 * r.shadow.sum()


def test_specular_adds_highlights_only_where_lit(geom):
    d = light_direction(20, 20)[None]
    base = shade(geom, d, [200.0], 10.0, options=IDEAL)
    spec = shade(geom, d, [200.0], 10.0, options=RenderOptions.ideal(specular=True))
    diff = _pixels(spec) - _pixels(base)
    assert diff.min() >= -1e-4 and diff.max() > 5
    assert np.all(diff[geom.normals @ d[0] <= 0] <= 1e-6)


def test_sensor_quantises_saturates_and_is_seeded(geom):
    d = light_direction(0, 0)[None]
    hot = shade(geom, d, [900.0], 30.0, options=RenderOptions(), seed=1)
    assert hot.image.max() == 255 and hot.saturated.any()
    assert np.array_equal(hot.image, np.round(hot.image))
    a = shade(geom, d, [200.0], 30.0, seed=5).image
    b = shade(geom, d, [200.0], 30.0, seed=5).image
    c = shade(geom, d, [200.0], 30.0, seed=6).image
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    clean = shade(geom, d, [200.0], 30.0, options=IDEAL).image
    noisy = shade(geom, d, [200.0], 30.0, options=RenderOptions.ideal(noise=True), seed=2).image
    m = geom.raster.mask
    expected = np.sqrt(1.0 + 0.05 * clean[m])
    assert np.std((noisy - clean)[m] / expected) == pytest.approx(1.0, abs=0.05)


def test_gamma_is_the_display_power_law(geom):
    d = light_direction(0, 0)[None]
    lin = shade(geom, d, [200.0], 30.0, options=IDEAL).image
    gam = shade(geom, d, [200.0], 30.0, options=RenderOptions.ideal(gamma=2.2)).image
    assert np.allclose(gam, 255 * (lin / 255) ** (1 / 2.2), atol=1e-3)


def test_landmarks_hide_on_the_far_side_in_profile(face):
    rig = get_rig("pie")
    names = face.mesh.landmark_names
    front = render_rig(face, rig, "frontal", "f08").landmarks
    prof = render_rig(face, rig, "profile", "f08").landmarks
    assert np.isfinite(front[: face.mesh.n_major]).all()
    assert np.isnan(prof[names.index("zy_r")]).all()
    assert (
        np.isfinite(prof[names.index("zy_l")]).all() and np.isfinite(prof[names.index("prn")]).all()
    )
    # the nose tip moves toward image left when the face turns to the camera's left
    assert prof[names.index("prn"), 0] < front[names.index("prn"), 0]


def test_lights_stay_in_the_room_when_the_head_turns(face):
    # the same flash lights the same side of the face from every camera (PIE), so the shading of
    # a vertex, with model-frame normals and room-frame light, matches across poses
    rig = get_rig("pie")
    g0 = prepare(face, rig_camera(rig, "frontal"))
    g1 = prepare(face, rig_camera(rig, "profile"))
    d0, _, _ = rig.lights("frontal", "f05")
    d1, _, _ = rig.lights("profile", "f05")
    assert np.allclose(g0.normals_cam @ d0[0], g1.normals_cam @ d1[0])


def test_render_validates_lights(face):
    cam = Camera()
    with pytest.raises(ValueError, match="directions"):
        render(face, cam, [[0, 0, 2.0]], [1.0])
    with pytest.raises(ValueError, match="intensities"):
        render(face, cam, [[0, 0, 1.0]], [-1.0])
    with pytest.raises(ValueError, match="ambient"):
        render(face, cam, [[0, 0, 1.0]], [1.0], ambient=-2)
    with pytest.raises(ValueError, match="pose"):
        rig_camera(get_rig("pie"), "upside-down")


def test_undo_gamma_inverts_apply_gamma():
    from shbmm.scene.render import apply_gamma, undo_gamma

    x = np.linspace(0.0, 255.0, 101)
    for g in (1.0, 1.8, 2.2):
        np.testing.assert_allclose(undo_gamma(apply_gamma(x, g), g), x, atol=1e-9)
    # the display curve brightens mid-tones: 255 (1/2) ** (1/2.2) = 186.1
    assert apply_gamma(np.array([127.5]), 2.2)[0] == pytest.approx(255 * 0.5 ** (1 / 2.2))
    with pytest.raises(ValueError, match="gamma: expected a number > 0, got 0"):
        undo_gamma(x, 0)


BAD_OPTIONS = [
    ("cast_shadows", 1, "expected true or false, got 1 (int)"),
    ("band_limited", "no", "expected true or false, got 'no' (str)"),
    ("specular", None, "expected true or false, got None (NoneType)"),
    ("noise", 0, "expected true or false, got 0 (int)"),
    ("quantize", 1.0, "expected true or false, got 1.0 (float)"),
    ("saturate", "true", "expected true or false, got 'true' (str)"),
    ("gain", 0, "expected a number > 0, got 0"),
    ("gain", True, "expected a number > 0, got True (bool)"),
    ("gamma", -2.2, "expected a number > 0 or None, got -2.2"),
    ("read_noise", -1, "expected a number >= 0, got -1"),
    ("shot_noise", float("nan"), "expected a number >= 0, got nan"),
    ("background", -5.0, "expected a number >= 0, got -5.0"),
]


@pytest.mark.parametrize(
    ("field", "value", "message"), BAD_OPTIONS, ids=[f"{f}={v!r}" for f, v, _ in BAD_OPTIONS]
)
def test_render_options_check_every_field(field, value, message):
    with pytest.raises(ValueError) as info:
        RenderOptions(**{field: value})
    assert str(info.value) == f"{field}: {message}"
    with pytest.raises(ValueError, match=f"^{field}: "):
        RenderOptions.ideal(**{field: value})


def test_render_options_store_numbers_normalised():
    o = RenderOptions(gain=2, gamma=2, background=np.float32(1.5))
    assert (o.gain, o.gamma, o.background) == (2.0, 2.0, 1.5)
    assert all(type(v) is float for v in (o.gain, o.gamma, o.background))
    assert RenderOptions(gamma=None).gamma is None


def test_default_strengths_render_exactly_todays_formula(geom):
    """Opaque shadows and the face's own highlight strength by default: the image is, bit for
    bit, ``albedo (ambient + Σ E max(0, n·l) ~shadow) + ks Σ E max(0, n·h)^s [n·l > 0, lit]``
    as it was before the strengths existed (computed here in the same order)."""
    d = light_direction(40, 15)[None]
    o = RenderOptions.ideal(cast_shadows=True, specular=True)
    r = shade(geom, d, [200.0], 20.0, options=o)
    cos, shadow = geom.normals @ d.T, r.shadow[:, geom.pixels[:, 0], geom.pixels[:, 1]].T
    lit = np.maximum(cos, 0.0) * ~shadow
    ks, shininess = geom.face.specular
    half = (d + np.array([0.0, 0.0, 1.0])) / np.linalg.norm(d + np.array([0.0, 0.0, 1.0]))
    spec = np.maximum(geom.normals @ half.T, 0.0) ** shininess * ((cos > 0) & ~shadow)
    expected = geom.albedo * (20.0 + lit @ np.array([200.0])) + ks * spec @ np.array([200.0])
    assert r.shadow.any()
    assert np.array_equal(_pixels(r), expected.astype(np.float32))
    explicit = RenderOptions.ideal(
        cast_shadows=True, specular=True, shadow_strength=1.0, specular_strength=1.0
    )
    assert np.array_equal(shade(geom, d, [200.0], 20.0, options=explicit).image, r.image)
    noisy = shade(geom, d, [200.0], 20.0, seed=3)  # the default sensor: the same draws
    assert np.array_equal(
        noisy.image,
        shade(geom, d, [200.0], 20.0, seed=3, options=RenderOptions(shadow_strength=1.0)).image,
    )


def test_shadow_strength_blends_between_no_and_opaque_shadows(geom):
    d = light_direction(60, 10)[None]
    off = shade(geom, d, [200.0], 20.0, options=RenderOptions.ideal())
    full = shade(geom, d, [200.0], 20.0, options=RenderOptions.ideal(cast_shadows=True))
    zero = shade(
        geom, d, [200.0], 20.0, options=RenderOptions.ideal(cast_shadows=True, shadow_strength=0.0)
    )
    assert np.array_equal(zero.image, off.image)
    part = shade(
        geom, d, [200.0], 20.0, options=RenderOptions.ideal(cast_shadows=True, shadow_strength=0.3)
    )
    blend = 0.7 * off.linear + 0.3 * full.linear
    assert np.abs(part.linear - blend).max() < 1e-3
    assert np.array_equal(part.shadow, full.shadow) and full.shadow.any()
    loss = off.linear - full.linear  # what opaque shadows take: 30 % of it is gone
    assert loss.max() > 20 and np.abs((off.linear - part.linear) - 0.3 * loss).max() < 1e-3


def test_specular_strength_scales_the_highlights_only(geom):
    d = light_direction(20, 20)[None]
    diffuse = shade(geom, d, [200.0], 10.0, options=IDEAL)

    def highlight(k):
        o = RenderOptions.ideal(specular=True, specular_strength=k)
        return shade(geom, d, [200.0], 10.0, options=o).linear - diffuse.linear

    one = highlight(1.0)
    assert one.max() > 5 and np.abs(highlight(0.0)).max() == 0
    assert np.abs(highlight(3.0) - 3 * one).max() < 1e-3


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("shadow_strength", 1.5, "expected a number from 0 to 1, got 1.5"),
        ("specular_strength", -1, "expected a number >= 0, got -1"),
        ("landmark_noise", float("inf"), "expected a number >= 0, got inf"),
    ],
)
def test_strength_options_are_checked(field, value, message):
    with pytest.raises(ValueError) as info:
        RenderOptions(**{field: value})
    assert str(info.value) == f"{field}: {message}"


def test_shade_takes_given_shadow_masks_and_checks_their_shape(geom):
    d = light_direction(40, 20)[None]
    own = shade(geom, d, [1.0], 0.1, options=RenderOptions(noise=False))
    given = shade(
        geom,
        d,
        [1.0],
        0.1,
        options=RenderOptions(noise=False),
        shadows=own.shadow[0][geom.pixels[:, 0], geom.pixels[:, 1]][:, None],
    )
    assert np.array_equal(own.image, given.image) and own.shadow.any()
    none = np.zeros((len(geom.points), 1), dtype=bool)
    lit = shade(geom, d, [1.0], 0.1, options=RenderOptions(noise=False), shadows=none)
    assert not lit.shadow.any() and (lit.image >= own.image).all()
    with pytest.raises(ValueError, match=r"shadows: expected shape \(\d+, 1\), got \(3, 1\)"):
        shade(geom, d, [1.0], 0.1, shadows=np.zeros((3, 1), dtype=bool))


# === the scene's two sizes: [render] image_size and [render] mesh (issue 11) ===================
# --- the rig's images at another size ------------------------------------------------------
def test_a_resized_rig_keeps_the_face_at_the_same_share_of_the_frame():
    """Pixel centres at integers: a side k times the rig's maps (u, v) to (u + ½) k − ½, so
    every landmark lands exactly there, and the face covers the same share of the frame."""
    pie, face = get_rig("pie"), make_face(0, resolution=41)
    assert pie.resized(128) is pie and RenderOptions(image_size=128).sized(pie) is pie
    assert RenderOptions().sized(pie) is pie
    full = prepare(face, rig_camera(pie, "side"))
    for side in (32, 64, 200):
        rig = RenderOptions(image_size=side).sized(pie)
        assert rig.shape == (side, side) and rig.scale == pytest.approx(0.58 * side / 128)
        assert rig.poses == pie.poses and rig.illuminations == pie.illuminations
        small = prepare(face, rig_camera(rig, "side"))
        k = side / 128
        np.testing.assert_allclose(small.landmarks, (full.landmarks + 0.5) * k - 0.5, atol=1e-9)
        assert small.raster.mask.mean() == pytest.approx(full.raster.mask.mean(), abs=0.01)


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("image_size", 8, "image_size: expected an integer from 16 to 1024 or None, got 8"),
        ("image_size", 2048, "image_size: expected an integer from 16 to 1024 or None, got 2048"),
        ("image_size", 64.0, "image_size: expected an integer from 16 to 1024 or None, got 64.0"),
        ("mesh", True, "mesh: expected an integer from 16 to 1024 or None, got True (bool)"),
        ("mesh", 15, "mesh: expected an integer from 16 to 1024 or None, got 15"),
    ],
)
def test_the_sizes_are_checked(field, value, message):
    with pytest.raises(ValueError) as err:
        RenderOptions(**{field: value})
    assert message in str(err.value)


EXP = """name = "e"
protocol = "p.toml"
recognizers = ["beta-nn/cosine"]
[model]
exemplars = 12
resolution = 41
{extra}
"""
SYNTH = (
    'name = "p"\ndataset = "synthetic-pie"\n[subjects]\ncount = 2\n[gallery]\n'
    'illumination = "f08"\n'
)
DISK = (
    'name = "p"\ndataset = "yaleb-folder"\n[data]\npath = "CY"\nlandmarks = "pts"\n'
    '[gallery]\nillumination = "A+000E+00"\n[cells]\ncols = ["subset"]\n'
)


@pytest.mark.parametrize(
    "protocol, extra, message",
    [
        (
            SYNTH,
            "[render]\nimage_size = 8",
            "e.toml: render.image_size: expected an integer from 16 to 1024 or None, got 8",
        ),
        (
            SYNTH,
            '[render]\nmesh = "fine"',
            "e.toml: render.mesh: expected an integer from 16 to 1024 or None",
        ),
        (
            SYNTH,
            "[render]\nmesh = 113\n[oracle]\npose = true",
            "e.toml: render.mesh: oracle fits take the truth on the model's own mesh (41 columns)",
        ),
        (
            DISK,
            "[render]\nimage_size = 64",
            "e.toml: render.image_size: sets how synthetic faces "
            "are rendered; the protocol's dataset 'yaleb-folder' is images on disk",
        ),
        (DISK, "[render]\nmesh = 41", "e.toml: render.mesh: sets how synthetic faces"),
    ],
)
def test_bad_sizes_in_an_experiment_file_are_one_line(tmp_path, protocol, extra, message):
    (tmp_path / "p.toml").write_text(protocol)
    (tmp_path / "e.toml").write_text(EXP.format(extra=extra))
    for name in ("A+000E+00", "A+005E+10"):  # a Yale-B folder holding two images
        (tmp_path / "CY" / "yaleB01").mkdir(parents=True, exist_ok=True)
        cv2.imwrite(
            str(tmp_path / "CY" / "yaleB01" / f"yaleB01_P00{name}.pgm"),
            np.zeros((16, 16), np.uint8),
        )
    with pytest.raises(ValueError) as err:
        load_experiment(tmp_path / "e.toml")
    assert message in str(err.value) and "\n" not in str(err.value)


def test_a_sweep_of_the_image_size_of_images_on_disk_is_refused(tmp_path):
    from shbmm.studies.modelorder import load_model_sweep

    (tmp_path / "p.toml").write_text(DISK)
    (tmp_path / "CY" / "yaleB01").mkdir(parents=True)
    cv2.imwrite(
        str(tmp_path / "CY" / "yaleB01" / "yaleB01_P00A+000E+00.pgm"), np.zeros((16, 16), np.uint8)
    )
    (tmp_path / "s.toml").write_text(EXP.format(extra="[sweep]\nimage = [32]"))
    with pytest.raises(ValueError) as err:
        load_model_sweep(tmp_path / "s.toml")
    assert str(err.value) == (
        f"{tmp_path / 's.toml'}: sweep.image: sets how synthetic faces are "
        "rendered; the protocol's dataset 'yaleb-folder' is images on disk"
    )


# --- fit-cache keys -------------------------------------------------------------------------
def _keys(options, resolution, *, rig="pie", h="a" * 64):
    rows = (
        {"kind": "single", "illumination": "f05"},
        {"kind": "multi", "parents": ("f05", "f08"), "weights": (0.6, 0.4)},
    )
    item = WorkItem(3, "frontal", rig, ("f05", "f08"), rows)
    model = SimpleNamespace(resolution=resolution, hash=h)
    keys, store = fitcache.lookup(item, model, FitSettings(), options, None, {"render": "r"})
    assert store is None
    return keys


def test_keys_name_the_images_size_and_the_scenes_mesh():
    base = _keys(RenderOptions(), 41)
    # what changes nothing keeps the key: the rig's own size, the model's own mesh
    assert _keys(RenderOptions(image_size=128), 41) == base
    assert _keys(RenderOptions(mesh=41), 41) == base
    # the recipe names the mesh the face is rendered on, whichever model fits it
    assert _keys(RenderOptions(mesh=113), 41) == _keys(RenderOptions(), 113) != base
    others = [_keys(RenderOptions(image_size=s), 41) for s in (32, 64, 127)]
    assert len({tuple(k) for k in [base, *others]}) == 4
    assert all(len(set(k)) == 2 for k in others)  # single and multi-light apart


# --- the runner -------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def sized(small_model, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("sized")
    path = small_model.save(tmp / "model.npz")
    table = synthetic_table("pie", [5], poses=["side"], illuminations=["f01", "f08"])
    return table, path, tmp / "cache"


@pytest.mark.parametrize(
    "options, resolution, side",
    [
        (RenderOptions(image_size=32), 41, 32),
        (RenderOptions(mesh=57), 57, 128),
    ],
)
def test_the_runner_fits_the_images_of_that_size_and_mesh(sized, options, resolution, side):
    """The entries hold the images rendered at that side on that mesh (the renderer's own,
    fitted by the 41-column model), stored under their own keys and read back warm."""
    table, path, cache = sized
    cold = compute_features(table, path, options=options, cache=cache)
    rig = options.sized(get_rig("pie"))
    want = render_subject(5, rig, "side", ["f01", "f08"], options=options, resolution=resolution)
    np.testing.assert_array_equal(cold.raw, np.stack([r.image.ravel() for r in want]))
    assert cold.raw.shape == (2, side * side) and cold.converged.all()
    warm = compute_features(table, path, options=options, cache=cache)
    assert warm.cached.all() and warm.keys == cold.keys
    np.testing.assert_array_equal(warm.beta, cold.beta)
    plain = compute_features(table, path, cache=cache)
    assert not set(plain.keys) & set(cold.keys)


# --- a coarse model on a fine-mesh scene, against the truth ---------------------------------
def _fits(model, subject, pose, resolution, lights=("f08", "f12"), landmarks=None):
    pie = get_rig("pie")
    face = make_face(subject, resolution=resolution)
    geom = prepare(face, rig_camera(pie, pose))
    lm = geom.landmarks if landmarks is None else landmarks(geom)
    out = []
    for ill in lights:
        r = render_rig(face, pie, pose, ill, options=IDEAL, geometry=geom)
        fit = fit_image(r.image, lm, model)
        light = lighting_error(fit.ell, r.ell, normals=geom.normals_cam[geom.visible])[0]
        out.append((rotation_error(fit.rotation, pie.rotation(pose)), light, fit.converged))
    return out


@pytest.mark.slow
def test_a_coarse_model_fits_a_fine_mesh_scene(small_model):
    """The 41-column model on faces rendered on the 113-column mesh (what the model-order
    sweep's resolution axis now does): its own vertices are sampled and its own visibility
    computed, so frontal and side fits stay within 3 degrees and 0.1 of the light (measured:
    at most 1.7 degrees, 0.085), no worse than on the model's own mesh by more than 0.02."""
    for s in (0, 1):
        for pose in ("frontal", "side"):
            fine, own = _fits(small_model, s, pose, 113), _fits(small_model, s, pose, 41)
            for (rot, light, ok), (_, own_light, _) in zip(fine, own, strict=True):
                assert ok and rot < 3.0 and light < 0.1 and light < own_light + 0.02


@pytest.mark.slow
def test_in_profile_a_coarse_models_error_is_its_landmark_vertices(small_model):
    """A mesh's landmarks are its vertices nearest the canonical points, so the 41-column
    model's lie up to 3 mm (1.5 mm on average) from the fine scene's. In profile that turns
    the fitted head by 6-12 degrees (3-5 on the model's own mesh). Given the fine scene's
    projections of the points the coarse model calls its landmarks, the same fit is back
    under 5 degrees: the error is the landmark definitions, not the sampling or visibility."""
    coarse, fine = face_mesh(41), face_mesh(113)
    ours = coarse.uv[coarse.landmark_vertices]
    d = np.linalg.norm(ours - fine.uv[fine.landmark_vertices], axis=1)
    assert 1.0 < d.mean() < 2.0 and d.max() < 3.1  # mm
    near = ((fine.uv[None] - ours[:, None]) ** 2).sum(-1).argmin(1)

    def theirs(geom):
        lm = geom.screen[near, :2].copy()
        lm[~geom.visible[near]] = np.nan
        return lm

    for s in (0, 1):
        plain = _fits(small_model, s, "profile", 113, lights=("f08",))[0][0]
        given = _fits(small_model, s, "profile", 113, lights=("f08",), landmarks=theirs)[0][0]
        assert plain > 5.0 and given < 5.0 and given < 0.6 * plain


def test_an_oracle_fit_refuses_a_scene_mesh_other_than_the_models(sized):
    """The oracle's truth (vertices, own basis) is the render's face, so its mesh must be the
    model's: compute_features called directly says so before rendering anything."""
    from shbmm.fitting.oracle import Oracles

    table, path, _ = sized
    with pytest.raises(ValueError) as err:
        compute_features(table, path, options=RenderOptions(mesh=57), oracles=Oracles(pose=True))
    assert str(err.value) == (
        "render.mesh: oracle fits take the truth on the model's own mesh (41 columns), got 57"
    )
