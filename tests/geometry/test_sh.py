"""Tests of shbmm.geometry.sh against analytic truth (quadrature, closed forms, other tools'
formulas)."""

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from numpy.polynomial import legendre

from shbmm.geometry import sh, sh_convert

PI = math.pi
BANDS = [slice(0, 1), slice(1, 4), slice(4, 9)]


def sphere_quadrature(n_mu=10, n_phi=24, mu_range=(-1.0, 1.0)):
    """Gauss–Legendre in cos θ over mu_range × uniform φ: exact for low-degree polynomials."""
    x, wx = legendre.leggauss(n_mu)
    a, b = mu_range
    mu = 0.5 * (b - a) * x + 0.5 * (b + a)
    wmu = 0.5 * (b - a) * wx
    phi = (np.arange(n_phi) + 0.5) * 2 * PI / n_phi
    mu, phi = np.meshgrid(mu, phi, indexing="ij")
    s = np.sqrt(1 - mu**2)
    pts = np.stack([s * np.cos(phi), s * np.sin(phi), mu], axis=-1).reshape(-1, 3)
    w = (wmu[:, None] * np.full(n_phi, 2 * PI / n_phi)).ravel()
    return pts, w


def unit(rng, n):
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def frame_to(d):
    """A rotation whose third column is the unit vector d (maps z to d)."""
    a = np.array([1.0, 0, 0]) if abs(d[0]) < 0.9 else np.array([0, 1.0, 0])
    e1 = np.cross(a, d)
    e1 /= np.linalg.norm(e1)
    return np.column_stack([e1, np.cross(d, e1), d])


def random_rotations(rng, k):
    """Haar-random proper rotations from the QR decomposition of Gaussian matrices."""
    out = []
    for _ in range(k):
        q, r = np.linalg.qr(rng.normal(size=(3, 3)))
        q = q * np.sign(np.diag(r))
        out.append(q if np.linalg.det(q) > 0 else -q)
    return out


def quat_to_matrix(q):
    w, x, y, z = np.asarray(q) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def legendre_p(band, mu):
    return legendre.legval(mu, np.eye(band + 1)[band])


# --------------------------------------------------------------------------- basis


def test_gram_matrix_is_identity():
    pts, w = sphere_quadrature()
    assert abs(w.sum() - 4 * PI) < 1e-12
    b = sh.sh_basis(pts)
    gram = b.T @ (w[:, None] * b)
    assert np.abs(gram - np.eye(9)).max() < 1e-12


def test_constants_from_reference():
    r = 1 / math.sqrt(2)
    n = np.array([[0, 0, 1.0], [1.0, 0, 0], [r, r, 0], [r, 0, r], [0, r, r], [0, 1.0, 0]])
    b = sh.sh_basis(n)
    assert b[0, 0] == pytest.approx(0.282095, abs=1e-6)
    assert b[0, 1] == pytest.approx(0.488603, abs=1e-6)  # b10 = z
    assert b[1, 2] == pytest.approx(0.488603, abs=1e-6)  # b11e = x
    assert b[5, 3] == pytest.approx(0.488603, abs=1e-6)  # b11o = y
    assert b[0, 4] == pytest.approx(2 * 0.315392, abs=1e-6)  # b20 = 2z² − x² − y²
    assert b[1, 4] == pytest.approx(-0.315392, abs=1e-6)
    assert b[3, 5] == pytest.approx(0.5 * 1.092548, abs=1e-6)  # b21e = xz
    assert b[4, 6] == pytest.approx(0.5 * 1.092548, abs=1e-6)  # b21o = yz
    assert b[1, 7] == pytest.approx(0.546274, abs=1e-6)  # b22e = x² − y²
    assert b[5, 7] == pytest.approx(-0.546274, abs=1e-6)
    assert b[2, 8] == pytest.approx(0.5 * 1.092548, abs=1e-6)  # b22o = xy
    # terms that must vanish at these normals
    assert np.abs(b[0, [2, 3, 5, 6, 7, 8]]).max() < 1e-15


def test_addition_theorem_per_band():
    n = unit(np.random.default_rng(0), 50)
    b = sh.sh_basis(n)
    for band, sl in enumerate(BANDS):
        assert np.allclose((b[:, sl] ** 2).sum(axis=1), (2 * band + 1) / (4 * PI), atol=1e-12)


def test_orders_are_prefixes_albedo_and_dtype():
    rng = np.random.default_rng(1)
    n = unit(rng, 7)
    full = sh.sh_basis(n)
    for order, m in sh.N_TERMS.items():
        assert sh.n_terms(order) == m
        assert np.array_equal(sh.sh_basis(n, order=order), full[:, :m])
    a = rng.uniform(0.2, 1, size=7)
    assert np.allclose(sh.sh_basis(n, albedo=a), full * a[:, None], rtol=1e-15)
    assert sh.sh_basis(n.astype(np.float32)).dtype == np.float32
    assert sh.sh_basis(np.array([[0, 0, 1]])).dtype == np.float64
    assert np.allclose(sh.sh_basis(n.astype(np.float32)), full, atol=1e-6)
    assert list(sh.BAND_OF_TERM) == [0, 1, 1, 1, 2, 2, 2, 2, 2]


# --------------------------------------------------------------------------- kernel


def test_kernel_factors_closed_form_values():
    expected = [PI, 2 * PI / 3, PI / 4, 0.0, -PI / 24]
    for band, e in enumerate(expected):
        assert sh.lambertian_kernel(band) == pytest.approx(e, abs=1e-12)
    assert np.allclose(sh.kernel_factors(2), [PI] + [2 * PI / 3] * 3 + [PI / 4] * 5)
    assert sh.kernel_factors(1).shape == (4,)
    assert sh.kernel_factors(0).shape == (1,)


def test_kernel_closed_form_matches_funk_hecke_integral():
    # Â_l = 2π ∫_0^1 μ P_l(μ) dμ, exactly by Gauss–Legendre on [0, 1].
    x, wx = legendre.leggauss(20)
    mu, wmu = 0.5 * x + 0.5, 0.5 * wx
    for band in range(12):
        integral = 2 * PI * np.sum(wmu * mu * legendre_p(band, mu))
        assert sh.lambertian_kernel(band) == pytest.approx(integral, abs=1e-12)


def test_kernel_energy_fractions():
    total = 2 * PI / 3  # ∫ max(0, cos θ)² dω
    energy = [sh.lambertian_kernel(b) ** 2 * (2 * b + 1) / (4 * PI) for b in range(200)]
    assert sum(energy) == pytest.approx(total, rel=1e-5)  # Parseval: the formula is complete
    fractions = np.cumsum(energy[:3]) / total
    assert np.allclose(fractions, [0.375, 0.875, 0.99219], atol=1e-5)


def test_point_light_worst_case_error():
    mu = np.cos(np.linspace(0, PI, 200_001))
    exact = np.maximum(mu, 0)
    approx = np.zeros_like(mu)
    worst = []
    for band in range(3):
        approx += sh.lambertian_kernel(band) * (2 * band + 1) / (4 * PI) * legendre_p(band, mu)
        worst.append(np.abs(approx - exact).max())
    assert worst[1] == pytest.approx(0.25, abs=1e-4)
    assert worst[2] == pytest.approx(0.09375, abs=1e-4)
    # the same through the public API: one light along z, normals on a great circle
    t = np.linspace(0, PI, 20_001)
    n = np.column_stack([np.sin(t), np.zeros_like(t), np.cos(t)])
    z = np.array([0, 0, 1.0])
    for order, bound in [(1, 0.25), (2, 0.09375)]:
        e = sh.sh_basis(n, order=order) @ sh.directional_ell(z, order=order)
        err = np.abs(e - sh.clamped_cosine(n, z)[:, 0]).max()
        assert err == pytest.approx(bound, abs=1e-4)


# --------------------------------------------------------------------------- lights


def fit_clamped_cosine(d):
    """Weighted least-squares fit of max(0, n·d) onto the 9 functions, exact quadrature."""
    pts, w = sphere_quadrature(n_mu=12, n_phi=24, mu_range=(0.0, 1.0))  # the lit hemisphere
    q = frame_to(d)
    n = pts @ q.T  # hemisphere around d
    b = sh.sh_basis(n) * np.sqrt(w)[:, None]
    f = (n @ d) * np.sqrt(w)
    # the unlit hemisphere contributes f = 0 rows: add them so the fit is over the whole sphere
    n2 = -n
    b2 = sh.sh_basis(n2) * np.sqrt(w)[:, None]
    coef, *_ = np.linalg.lstsq(np.vstack([b, b2]), np.concatenate([f, 0 * f]), rcond=None)
    return coef


def test_single_light_fit_band_weights():
    coef = fit_clamped_cosine(np.array([0, 0, 1.0]))
    assert coef[0] == pytest.approx(0.886, abs=1e-3)
    assert coef[1] == pytest.approx(1.023, abs=1e-3)
    assert coef[4] == pytest.approx(0.495, abs=1e-3)
    assert np.abs(coef[[2, 3, 5, 6, 7, 8]]).max() < 1e-12
    assert np.allclose(coef, sh.directional_ell([0, 0, 1.0]), atol=1e-12)
    d = unit(np.random.default_rng(2), 1)[0]
    assert np.allclose(fit_clamped_cosine(d), sh.directional_ell(d), atol=1e-12)


def test_directional_irradiance_within_worst_case_bound():
    rng = np.random.default_rng(3)
    n = unit(rng, 2000)
    d = unit(rng, 3)
    e = np.array([0.5, 1.0, 2.0])
    rows = sh.directional_ell(d, e)
    total = sh.directional_ell(d, e, sum=True)
    assert rows.shape == (3, 9) and total.shape == (9,)
    assert np.allclose(rows.sum(axis=0), total)
    err = np.abs(sh.sh_basis(n) @ total - sh.clamped_cosine(n, d) @ e)
    assert err.max() <= 0.09375 * e.sum() + 1e-12
    assert err.max() > 0.01  # order 2 is an approximation, not exact
    assert sh.directional_ell(d[0], order=1).shape == (4,)


def test_ambient_gives_constant_irradiance():
    n = unit(np.random.default_rng(4), 100)
    ell = sh.ambient_ell(2.5)
    assert np.count_nonzero(ell) == 1
    assert np.allclose(sh.sh_basis(n) @ ell, 2.5, atol=1e-12)
    assert sh.ambient_ell(1.0, order=0).shape == (1,)


def test_radiance_ell_round_trip():
    L = np.random.default_rng(5).normal(size=(4, 9))
    ell = sh.radiance_to_ell(L)
    assert np.allclose(ell, L * sh.kernel_factors())
    assert np.allclose(sh.ell_to_radiance(ell), L)
    assert sh.radiance_to_ell(L[:, :4]).shape == (4, 4)
    # a uniform environment of radiance 1 gives irradiance π (Lambert)
    L0 = np.zeros(9)
    L0[0] = math.sqrt(4 * PI)
    assert np.allclose(sh.sh_basis(unit(np.random.default_rng(6), 5)) @ sh.radiance_to_ell(L0), PI)


# --------------------------------------------------------------------------- rotation


def test_rotation_matches_basis_and_is_orthogonal_block_diagonal():
    rng = np.random.default_rng(7)
    n = unit(rng, 200)
    for r in random_rotations(rng, 5):
        d = sh.sh_rotation(r)
        assert np.abs(sh.sh_basis(n @ r.T) - sh.sh_basis(n) @ d.T).max() < 1e-10
        assert np.abs(d.T @ d - np.eye(9)).max() < 1e-10
        off = sh.BAND_OF_TERM[:, None] != sh.BAND_OF_TERM[None, :]
        assert np.all(d[off] == 0)
        # band 1 is (z, x, y): its block is R with axes permuted
        p = np.eye(3)[[2, 0, 1]]
        assert np.allclose(d[1:4, 1:4], p @ r @ p.T, atol=1e-12)
        assert np.allclose(sh.sh_rotation(r, order=1), d[:4, :4])
        assert np.allclose(sh.sh_rotation(r.T), d.T, atol=1e-12)


def test_rotation_composes_and_transforms_lighting():
    r1, r2 = random_rotations(np.random.default_rng(9), 2)
    d1, d2 = sh.sh_rotation(r1), sh.sh_rotation(r2)
    assert np.allclose(sh.sh_rotation(r1 @ r2), d1 @ d2, atol=1e-12)
    rng = np.random.default_rng(10)
    lights = unit(rng, 3)
    e = np.array([1.0, 0.3, 0.7])
    ell = sh.directional_ell(lights, e, sum=True)
    # lights rotated by R, head fixed: ℓ' = D ℓ
    assert np.allclose(sh.directional_ell(lights @ r1.T, e, sum=True), d1 @ ell, atol=1e-12)
    # head rotated by R, lights fixed: same image as the unrotated head under Dᵀ ℓ
    n = unit(rng, 50)
    assert np.allclose(sh.sh_basis(n @ r1.T) @ ell, sh.sh_basis(n) @ (d1.T @ ell), atol=1e-12)


quaternions = st.tuples(*[st.floats(-1, 1, allow_nan=False)] * 4)


@settings(max_examples=60, deadline=None)
@given(q=quaternions, ell=st.lists(st.floats(-10, 10, allow_nan=False), min_size=9, max_size=9))
def test_rotation_preserves_energy_per_band(q, ell):
    assume(np.linalg.norm(q) > 0.1)
    r = quat_to_matrix(q)
    assert np.allclose(r.T @ r, np.eye(3)) and np.linalg.det(r) > 0
    ell = np.array(ell)
    rotated = sh.sh_rotation(r) @ ell
    for sl in BANDS:
        assert np.linalg.norm(rotated[sl]) == pytest.approx(np.linalg.norm(ell[sl]), abs=1e-9)


# --------------------------------------------------------------------------- conversions
# Each tool's shading written out independently from its published code.


def deca_shading(n, coeff):
    """DECA decalib/utils/renderer.py add_SHlight with its constant_factor; n in its frame."""
    x, y, z = n.T
    c = [
        1 / np.sqrt(4 * PI),
        ((2 * PI) / 3) * np.sqrt(3 / (4 * PI)),
        ((2 * PI) / 3) * np.sqrt(3 / (4 * PI)),
        ((2 * PI) / 3) * np.sqrt(3 / (4 * PI)),
        (PI / 4) * 3 * np.sqrt(5 / (12 * PI)),
        (PI / 4) * 3 * np.sqrt(5 / (12 * PI)),
        (PI / 4) * 3 * np.sqrt(5 / (12 * PI)),
        (PI / 4) * (3 / 2) * np.sqrt(5 / (12 * PI)),
        (PI / 4) * (1 / 2) * np.sqrt(5 / (4 * PI)),
    ]
    basis = np.stack([x * 0 + 1, x, y, z, x * y, x * z, y * z, x**2 - y**2, 3 * z**2 - 1], 1)
    return (basis * np.array(c)) @ coeff


def standard_basis(n):
    x, y, z = n.T
    r = np.sqrt(PI)
    return np.stack(
        [
            x * 0 + 0.5 / r,
            np.sqrt(3) / 2 / r * y,
            np.sqrt(3) / 2 / r * z,
            np.sqrt(3) / 2 / r * x,
            np.sqrt(15) / 2 / r * y * x,
            np.sqrt(15) / 2 / r * y * z,
            np.sqrt(5) / 4 / r * (3 * z**2 - 1),
            np.sqrt(15) / 2 / r * x * z,
            np.sqrt(15) / 4 / r * (x**2 - y**2),
        ],
        1,
    )


ATT = PI * np.array([1, 2 / 3, 2 / 3, 2 / 3, 1 / 4, 1 / 4, 1 / 4, 1 / 4, 1 / 4])


def dpr_shading(n, coeff):
    """DPR utils/utils_SH.py SH_basis (att folded in) @ coeff; n in its frame."""
    return (standard_basis(n) * ATT) @ coeff


def standard_shading(n, coeff):
    return (standard_basis(n) * ATT) @ coeff  # radiance coefficients: irradiance needs Â_l


def to_dpr_frame(n):
    """testNetwork_demo_512.py: x right, z up, y = −√(1−x²−z²) faces the viewer."""
    return np.column_stack([n[:, 0], -n[:, 2], n[:, 1]])


SHADERS = {
    "deca": lambda n, c: deca_shading(n, c),
    "dpr": lambda n, c: dpr_shading(to_dpr_frame(n), c),
    "standard": lambda n, c: standard_shading(n, c),
    "bj": lambda n, c: sh.sh_basis(n) @ c,
}


@pytest.mark.parametrize("name", sorted(SHADERS))
def test_conversion_gives_same_irradiance(name):
    rng = np.random.default_rng(11)
    n = unit(rng, 300)
    ell = sh.directional_ell(unit(rng, 4), rng.uniform(0.2, 1, 4), sum=True) + sh.ambient_ell(0.3)
    ours = sh.sh_basis(n) @ ell
    theirs = sh_convert.convert_ell(ell, "bj", name)
    assert np.allclose(SHADERS[name](n, theirs), ours, atol=1e-12)
    assert np.allclose(sh_convert.convention_basis(n, name) @ theirs, ours, atol=1e-12)
    assert np.allclose(sh_convert.conversion_matrix(name, "bj") @ theirs, ell, atol=1e-12)


def test_conversion_round_trips_and_identity():
    names = sorted(sh.CONVENTIONS)
    assert set(names) >= {"bj", "standard", "deca", "dpr"}
    assert np.array_equal(sh_convert.conversion_matrix("bj", "bj"), np.eye(9))
    ell = np.random.default_rng(12).normal(size=(5, 9))
    for a in names:
        for b in names:
            m = sh_convert.conversion_matrix(a, b)
            off = sh.BAND_OF_TERM[:, None] != sh.BAND_OF_TERM[None, :]
            assert np.all(m[off] == 0)
            back = sh_convert.convert_ell(sh_convert.convert_ell(ell, a, b), b, a)
            assert np.allclose(back, ell, atol=1e-12)
    assert sh_convert.convert_ell(ell[:, :4], "bj", "dpr").shape == (5, 4)


def test_known_entries_of_conversions():
    # our ℓ_0 = π L_0 (standard); DECA keeps ℓ_0 itself (no π in its band-0 constant)
    amb = sh.ambient_ell(1.0)
    assert sh_convert.convert_ell(amb, "bj", "standard")[0] == pytest.approx(math.sqrt(4 * PI) / PI)
    assert sh_convert.convert_ell(amb, "bj", "deca")[0] == pytest.approx(math.sqrt(4 * PI))
    # a light toward the camera (+z ours) is along −y in DPR's frame: DPR term 1 (y) < 0
    dpr = sh_convert.convert_ell(sh.directional_ell([0, 0, 1.0]), "bj", "dpr")
    assert dpr[1] < 0 and abs(dpr[2]) < 1e-12 and abs(dpr[3]) < 1e-12


# --------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    ("call", "word"),
    [
        (lambda: sh.sh_basis(np.zeros((5, 2))), "normals"),
        (lambda: sh.sh_basis(np.zeros(3)), "normals"),
        (lambda: sh.sh_basis(np.zeros((5, 3)), order=3), "order"),
        (lambda: sh.sh_basis(np.zeros((5, 3)), order=True), "order"),
        (lambda: sh.sh_basis(np.zeros((5, 3)), albedo=np.ones(4)), "albedo"),
        (lambda: sh.n_terms(3), "order"),
        (lambda: sh.kernel_factors(5), "order"),
        (lambda: sh.lambertian_kernel(-1), "l"),
        (lambda: sh.lambertian_kernel(1.5), "l"),
        (lambda: sh.directional_ell([[0, 0, 2.0]]), "directions"),
        (lambda: sh.directional_ell([[0, 0, 1.0]] * 2, [1, 2, 3]), "intensities"),
        (lambda: sh.clamped_cosine(np.zeros((2, 3)), np.zeros((1, 2))), "directions"),
        (lambda: sh.radiance_to_ell(np.zeros(5)), "L"),
        (lambda: sh.ell_to_radiance(np.zeros((2, 3))), "ell"),
        (lambda: sh.sh_rotation(np.eye(2)), "R"),
        (lambda: sh.sh_rotation(2 * np.eye(3)), "R"),
        (lambda: sh_convert.conversion_matrix("bj", "sfs"), "dst"),
        (lambda: sh_convert.conversion_matrix("nope", "bj"), "src"),
        (lambda: sh_convert.convert_ell(np.zeros(9), "bj", "Deca"), "dst"),
        (lambda: sh_convert.convention_basis(np.zeros((1, 3)), "x"), "convention"),
    ],
)
def test_bad_input_names_the_argument(call, word):
    with pytest.raises(ValueError, match=rf"^{word}\b"):
        call()
