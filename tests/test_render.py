"""The renderer against analytic truth: SH irradiance bound, brute-force shadows, sensor."""

import numpy as np
import pytest

from shbmm.geometry import sh
from shbmm.geometry.camera import Camera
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
