"""Real spherical harmonics of order 0, 1 and 2 for Lambertian lighting.

Conventions
-----------
Frame
    Unit normals ``(x, y, z)`` in the model/camera frame: x image right, y up, z out of the face
    toward the camera. Normals used for lighting must be in the camera frame (rotate them with the
    pose) so that the light stays fixed when the head turns.
Canonical order (Basri & Jacobs [1]_)
    ``b00, b10, b11e, b11o, b20, b21e, b21o, b22e, b22o`` =
    ``1, z, x, y, 2z²−x²−y², xz, yz, x²−y², xy`` times the real orthonormal constants
    ``√(1/4π), √(3/4π) (×3), ½√(5/4π), 3√(5/12π) (×2), (3/2)√(5/12π), 3√(5/12π)``.
    Order 0 is the first term, order 1 the first 4, order 2 all 9.
Lighting vector ℓ
    The image is ``I(n) = albedo · Σ_k ℓ_k Y_k(n)``: ℓ absorbs the Lambertian kernel factors
    ``Â_l`` (π, 2π/3, π/4 for l = 0, 1, 2 [2]_), so ``ℓ_k = Â_l(k) · L_k`` where L are the radiance
    (environment) coefficients. A directional light of irradiance E from unit direction d (surface
    toward light) has ``ℓ_k = E · Â_l(k) · Y_k(d)``.
Rotation
    ``D = sh_rotation(R)`` satisfies ``Y(R n) = D Y(n)`` (column vectors), i.e.
    ``sh_basis(normals @ R.T) == sh_basis(normals) @ D.T``.
Other tools
    :mod:`shbmm.geometry.sh_convert` exchanges lighting with the "standard" (l, m) order, DECA
    ("deca") and Deep Portrait Relighting ("dpr"); each is described as data in `CONVENTIONS`.

References
----------
.. [1] R. Basri and D. W. Jacobs, "Lambertian reflectance and linear subspaces," IEEE TPAMI 25(2),
   218–233, 2003. doi:10.1109/TPAMI.2003.1177153
.. [2] R. Ramamoorthi and P. Hanrahan, "An efficient representation for irradiance environment
   maps," Proc. SIGGRAPH 2001, 497–500. doi:10.1145/383259.383317
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from types import MappingProxyType

import numpy as np

__all__ = [
    "BAND_OF_TERM",
    "CONVENTIONS",
    "N_TERMS",
    "TERM_NAMES",
    "SHConvention",
    "ambient_ell",
    "clamped_cosine",
    "directional_ell",
    "ell_to_radiance",
    "kernel_factors",
    "lambertian_kernel",
    "n_terms",
    "radiance_to_ell",
    "sh_basis",
    "sh_rotation",
]

N_TERMS = {0: 1, 1: 4, 2: 9}
TERM_NAMES = ("b00", "b10", "b11e", "b11o", "b20", "b21e", "b21o", "b22e", "b22o")
BAND_OF_TERM = np.array([0, 1, 1, 1, 2, 2, 2, 2, 2])
BAND_OF_TERM.setflags(write=False)

_PI = math.pi
_K0 = math.sqrt(1 / (4 * _PI))  # 0.282095
_K1 = math.sqrt(3 / (4 * _PI))  # 0.488603
_K20 = 0.5 * math.sqrt(5 / (4 * _PI))  # 0.315392
_K21 = 3 * math.sqrt(5 / (12 * _PI))  # 1.092548
_K22 = 1.5 * math.sqrt(5 / (12 * _PI))  # 0.546274

# Basis polynomials by label, as functions of a normal's components in a convention's own axes.
_POLYS = {
    "1": lambda x, y, z: np.ones_like(x),
    "x": lambda x, y, z: x,
    "y": lambda x, y, z: y,
    "z": lambda x, y, z: z,
    "xy": lambda x, y, z: x * y,
    "xz": lambda x, y, z: x * z,
    "yz": lambda x, y, z: y * z,
    "x2-y2": lambda x, y, z: x * x - y * y,
    "2z2-x2-y2": lambda x, y, z: 2 * z * z - x * x - y * y,
    "3z2-1": lambda x, y, z: 3 * z * z - 1,  # equals 2z²−x²−y² for unit normals only
}


@dataclass(frozen=True)
class SHConvention:
    """An SH lighting convention as data: shading of a unit normal n (our frame) is
    ``Σ_k c_k · kernel[k] · constants[k] · poly[terms[k]](F n)`` for coefficients c.

    ``terms`` are polynomial labels in the convention's own axes; ``kernel`` is 1 per term if the
    coefficients are ℓ (kernel absorbed) and ``Â_l`` if they are radiance; ``frame`` gives the
    convention's x, y, z as signed axes of ours (``("x", "-z", "y")``: F n = (x, −z, y)).
    """

    name: str
    terms: tuple[str, ...]
    constants: tuple[float, ...]
    kernel: tuple[float, ...]
    frame: tuple[str, str, str]
    source: str


_A = (_PI, 2 * _PI / 3, _PI / 4)
_A_PER_TERM = tuple(_A[b] for b in BAND_OF_TERM)
_STD_TERMS = ("1", "y", "z", "x", "xy", "yz", "3z2-1", "xz", "x2-y2")
_STD_CONST = (_K0, _K1, _K1, _K1, _K21, _K21, _K20, _K21, _K22)

CONVENTIONS = MappingProxyType(
    {
        "bj": SHConvention(
            "bj",
            ("1", "z", "x", "y", "2z2-x2-y2", "xz", "yz", "x2-y2", "xy"),
            (_K0, _K1, _K1, _K1, _K20, _K21, _K21, _K22, _K21),
            (1.0,) * 9,
            ("x", "y", "z"),
            "Basri & Jacobs 2003; ours (coefficients are ℓ).",
        ),
        "standard": SHConvention(
            "standard",
            _STD_TERMS,
            _STD_CONST,
            _A_PER_TERM,
            ("x", "y", "z"),
            "Real orthonormal SH in (l, m = −l..l) order, no Condon–Shortley sign; radiance L.",
        ),
        "deca": SHConvention(
            "deca",
            ("1", "x", "y", "z", "xy", "xz", "yz", "x2-y2", "3z2-1"),
            (_K0, _K1, _K1, _K1, _K21, _K21, _K21, _K22, _K20),
            (1.0, *(2 * _PI / 3,) * 3, *(_PI / 4,) * 5),  # band 0 without π, as in the code
            ("x", "y", "z"),
            "yfeng95/DECA decalib/utils/renderer.py, SRenderY.constant_factor and add_SHlight.",
        ),
        "dpr": SHConvention(
            "dpr",
            _STD_TERMS,
            _STD_CONST,
            _A_PER_TERM,
            ("x", "-z", "y"),
            "zhhoper/DPR utils/utils_SH.py SH_basis (att folded in); frame of "
            "testNetwork_demo_512.py (x right, z up, −y to viewer); training frame unconfirmed.",
        ),
    }
)


def n_terms(order):
    """Number of SH terms of an order: 1, 4 or 9.

    Parameters
    ----------
    order : {0, 1, 2}

    Returns
    -------
    int
    """
    return N_TERMS[_check_order(order)]


def _check_order(order, name="order"):
    if isinstance(order, bool) or order not in N_TERMS:
        raise ValueError(f"{name}: expected 0, 1 or 2, got {order!r}")
    return int(order)


def as_vectors(a, name, dtype=None):
    a = np.asarray(a)
    if dtype is None:
        dtype = np.float32 if a.dtype == np.float32 else np.float64
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"{name}: expected shape (n, 3), got {a.shape}")
    return a.astype(dtype, copy=False)


def order_of(coeffs, name):
    c = np.asarray(coeffs, dtype=np.float64)
    orders = {v: k for k, v in N_TERMS.items()}
    if c.ndim == 0 or c.shape[-1] not in orders:
        raise ValueError(f"{name}: expected shape (..., 1|4|9), got {c.shape}")
    return c, orders[c.shape[-1]]


def eval_real_sh(conv, normals, m):
    """Evaluate the first m basis functions of ``conv`` (with kernel) at normals in our frame."""
    axes = []
    for spec in conv.frame:
        comp = normals[:, "xyz".index(spec[-1])]
        axes.append(-comp if spec.startswith("-") else comp)
    out = np.empty((normals.shape[0], m), dtype=normals.dtype)
    for k in range(m):
        out[:, k] = _POLYS[conv.terms[k]](*axes) * (conv.constants[k] * conv.kernel[k])
    return out


def sh_basis(normals, *, order=2, albedo=None):
    """Harmonic images: the canonical real SH basis evaluated at normals, times albedo.

    Parameters
    ----------
    normals : (n, 3) array_like
        Normals in the camera frame. They are used as given, without normalisation: pass unit
        vectors (a zero normal gives the constant term only).
    order : {0, 1, 2}, optional
        SH order; 1, 4 or 9 terms in the canonical order.
    albedo : (n,) array_like, optional
        Multiplies each row.

    Returns
    -------
    (n, 1|4|9) ndarray
        float32 if ``normals`` is float32, else float64.

    Examples
    --------
    >>> import numpy as np
    >>> float(sh_basis(np.array([[0.0, 0.0, 1.0]]))[0, 1])  # b10 = z·√(3/4π)
    0.4886025119029199
    """
    m = n_terms(order)
    n = as_vectors(normals, "normals")
    out = eval_real_sh(CONVENTIONS["bj"], n, m)
    if albedo is not None:
        a = np.asarray(albedo)
        if a.shape != (n.shape[0],):
            raise ValueError(f"albedo: expected shape ({n.shape[0]},), got {a.shape}")
        out *= a.astype(out.dtype, copy=False)[:, None]
    return out


def lambertian_kernel(l):  # noqa: E741
    """Lambertian (clamped-cosine) kernel factor Â_l of band l.

    ``Â_0 = π``, ``Â_1 = 2π/3``, ``Â_l = 0`` for odd l > 1 and, for even l,
    ``Â_l = 2π (−1)^(l/2−1) / ((l+2)(l−1)) · l! / (2^l ((l/2)!)²)``
    (Ramamoorthi & Hanrahan 2001; Basri & Jacobs 2003).

    Parameters
    ----------
    l : int
        Band, ≥ 0.

    Returns
    -------
    float
    """
    if isinstance(l, bool) or not isinstance(l, int | np.integer) or l < 0:
        raise ValueError(f"l: expected an integer >= 0, got {l!r}")
    b = int(l)
    if b == 1:
        return 2 * _PI / 3
    if b % 2:
        return 0.0
    h = b // 2
    sign = -1.0 if h % 2 == 0 else 1.0  # (−1)^(h−1)
    return 2 * _PI * sign / ((b + 2) * (b - 1)) * (math.comb(b, h) / 2**b)  # l!/(h!)² = C(l, h)


def kernel_factors(order=2):
    """Per-term kernel factors ``Â_l(k)`` in the canonical order.

    Parameters
    ----------
    order : {0, 1, 2}

    Returns
    -------
    (1|4|9,) ndarray
        ``π``, then ``2π/3`` (×3), then ``π/4`` (×5).
    """
    m = n_terms(order)
    return np.array([lambertian_kernel(int(b)) for b in BAND_OF_TERM[:m]])


def radiance_to_ell(L):
    """Lighting vector ℓ from radiance coefficients: ``ℓ_k = Â_l(k) L_k``.

    Parameters
    ----------
    L : (..., 1|4|9) array_like

    Returns
    -------
    ell : (..., 1|4|9) ndarray
    """
    L, order = order_of(L, "L")
    return L * kernel_factors(order)


def ell_to_radiance(ell):
    """Radiance coefficients from a lighting vector: ``L_k = ℓ_k / Â_l(k)``.

    Parameters
    ----------
    ell : (..., 1|4|9) array_like

    Returns
    -------
    (..., 1|4|9) ndarray
    """
    ell, order = order_of(ell, "ell")
    return ell / kernel_factors(order)


def _directions(directions, name="directions"):
    d = np.asarray(directions, dtype=np.float64)
    single = d.shape == (3,)
    if not single and (d.ndim != 2 or d.shape[1] != 3):
        raise ValueError(f"{name}: expected shape (k, 3) or (3,), got {d.shape}")
    d = d.reshape(-1, 3)
    if not np.allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-6):
        raise ValueError(f"{name}: expected unit vectors")
    return d, single


def directional_ell(directions, intensities=1.0, *, order=2, sum=False):
    """Lighting vector of distant directional lights: ``ℓ_k = E · Â_l(k) · Y_k(d)``.

    Parameters
    ----------
    directions : (k, 3) or (3,) array_like
        Unit vectors from the surface toward each light, camera frame.
    intensities : float or (k,) array_like, optional
        Irradiance E of each light on a surface facing it.
    order : {0, 1, 2}, optional
    sum : bool, optional
        Return the sum over lights (one lighting vector) instead of one row per light.

    Returns
    -------
    (k, 1|4|9) or (1|4|9,) ndarray
        Per-light rows, or one vector if ``sum`` or ``directions`` has shape (3,).
    """
    d, single = _directions(directions)
    try:
        e = np.broadcast_to(np.asarray(intensities, dtype=np.float64), (d.shape[0],))
    except ValueError:
        raise ValueError(
            f"intensities must be a scalar or shape ({d.shape[0]},), got {np.shape(intensities)}"
        ) from None
    ell = e[:, None] * sh_basis(d, order=order) * kernel_factors(order)
    if sum:
        return ell.sum(axis=0)
    return ell[0] if single else ell


def ambient_ell(intensity=1.0, *, order=2):
    """Lighting vector of a uniform environment whose irradiance is ``intensity`` everywhere.

    Only ``ℓ_0 = intensity / Y_00 = intensity · √(4π)`` is non-zero.

    Parameters
    ----------
    intensity : float
    order : {0, 1, 2}, optional

    Returns
    -------
    (1|4|9,) ndarray
    """
    ell = np.zeros(n_terms(order))
    ell[0] = float(intensity) / _K0
    return ell


def clamped_cosine(normals, directions):
    """Exact Lambertian irradiance ``max(0, n·d)`` of unit directional lights.

    Parameters
    ----------
    normals : (n, 3) array_like
    directions : (k, 3) or (3,) array_like
        Unit vectors toward the lights.

    Returns
    -------
    (n, k) ndarray
    """
    n = as_vectors(normals, "normals", np.float64)
    d, _ = _directions(directions)
    return np.maximum(n @ d.T, 0.0)


@lru_cache(maxsize=1)
def quadrature():
    """Gauss–Legendre (cos θ, 8 nodes) × uniform φ (16) rule; exact for degree ≤ 15 products."""
    mu, wmu = np.polynomial.legendre.leggauss(8)
    phi = np.arange(16) * (2 * _PI / 16)
    mu, phi = np.meshgrid(mu, phi, indexing="ij")
    s = np.sqrt(1 - mu**2)
    pts = np.stack([s * np.cos(phi), s * np.sin(phi), mu], axis=-1).reshape(-1, 3)
    w = np.repeat(wmu * (2 * _PI / 16), 16)
    pts.setflags(write=False)
    w.setflags(write=False)
    return pts, w


def sh_rotation(R, *, order=2):
    """SH rotation matrix D with ``Y(R n) = D Y(n)`` for column vectors.

    Equivalently ``sh_basis(normals @ R.T) == sh_basis(normals) @ D.T``. D is orthogonal, block
    diagonal by band, and ``sh_rotation(R1 @ R2) == sh_rotation(R1) @ sh_rotation(R2)``.

    How lighting transforms:

    - Lights rotated by R, head fixed: ``directional_ell(d @ R.T) == directional_ell(d) @ D.T``,
      i.e. ``ℓ' = D ℓ``.
    - Head (normals) rotated by R under fixed camera-frame lights ℓ:
      ``I = ℓᵀ Y(R n) = (Dᵀ ℓ)ᵀ Y(n)``, so the unrotated head under ``ℓ_model = Dᵀ ℓ``
      (= ``sh_rotation(R.T) @ ℓ``) gives the same image.

    Parameters
    ----------
    R : (3, 3) array_like
        Orthogonal matrix (acting on column vectors). Rounding error up to 1e-6 is removed by
        projecting onto the nearest orthogonal matrix; improper rotations are accepted.
    order : {0, 1, 2}, optional

    Returns
    -------
    (1|4|9, 1|4|9) ndarray

    Notes
    -----
    Computed by projecting ``Y_i(R n)`` onto ``Y_j(n)`` with a quadrature rule that is exact for
    these polynomials; each band is closed under rotation, so the result is exact up to rounding.
    """
    m = n_terms(order)
    R = np.asarray(R, dtype=np.float64)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        raise ValueError(f"R: expected a finite (3, 3) array, got shape {R.shape}")
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6):
        raise ValueError("R: expected an orthogonal matrix (R.T @ R == I within 1e-6)")
    u, _, vt = np.linalg.svd(R)
    R = u @ vt
    pts, w = quadrature()
    D = sh_basis(pts @ R.T).T @ (w[:, None] * sh_basis(pts))
    D[BAND_OF_TERM[:, None] != BAND_OF_TERM[None, :]] = 0.0
    return D[:m, :m]
