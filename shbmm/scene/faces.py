"""Synthetic face identities: shape and albedo in dense correspondence.

A face is the canonical grid mesh of :func:`shbmm.geometry.mesh.face_mesh` with its vertices moved
and coloured by one identity. Shape varies the way faces vary:

* **Proportions** (in the image plane): a thin-plate-spline warp takes the canonical landmarks to
  the identity's, drawn from anthropometric means and spreads (REFERENCE.md): intercanthal,
  biocular, nasal, mouth, bizygomatic and bigonial widths; nasal, lower-face and upper-lip heights;
  brow height; forehead height. A face belongs to one of several population groups whose means
  differ (up to about 20 %), and within a group every measure varies with its published CV, partly
  through a shared size factor.
* **Relief** (depth): head depth and curvature, nose protrusion, bridge height and hump, tip
  bulb, alae, eye-socket depth, eyeball, brow ridge, cheekbones, cheek hollows, lips, mouth
  protrusion, chin and jaw angle, each with an amplitude drawn per identity; plus a smooth random
  deformation (a few broad Gaussian bumps of random sign).

Albedo (linear reflectance in [0, 1], one channel) varies per identity: skin tone by group,
smooth blotches, eyebrows (shape, thickness, darkness), lips, the eye region (dark iris of random
brightness, pupil, bright sclera, lash line), nostrils, and fine identity-specific texture:
freckle-like spots, a few moles and per-vertex grain.

``make_face(seed)`` is a pure function of ``(seed, resolution)``: one seed always gives the same
identity. Seeds of test subjects and of model exemplars live in different name spaces
(:data:`SUBJECT`, :data:`EXEMPLAR`), so they can never coincide.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.interpolate import RBFInterpolator

from shbmm._util.rng import identity_rngs
from shbmm._util.validation import check_int
from shbmm.geometry.mesh import (
    CANONICAL_LANDMARKS,
    FaceMesh,
    face_mesh,
    lateral_axis,
    vertex_normals,
)

__all__ = [
    "EXEMPLAR",
    "GROUPS",
    "MEASURES",
    "SUBJECT",
    "Face",
    "make_face",
    "measure_face",
]

SUBJECT = 0x5B1EC7
"""Seed name space of test subjects (the scene's people)."""
EXEMPLAR = 0xE8E3A1
"""Seed name space of the exemplars a model is built from; disjoint from :data:`SUBJECT`."""

#: Measures used to place the landmarks: name -> (landmark a, landmark b, within-group CV).
#: CVs from Virdi, Wertheim & Naini (2019), first group of their Table 9 (REFERENCE.md).
MEASURES: dict[str, tuple[str, str, float]] = {
    "en-en": ("en_r", "en_l", 0.059),
    "ex-ex": ("ex_r", "ex_l", 0.036),
    "al-al": ("al_r", "al_l", 0.088),
    "ch-ch": ("ch_r", "ch_l", 0.059),
    "zy-zy": ("zy_r", "zy_l", 0.034),
    "go-go": ("go_r", "go_l", 0.055),
    "n-sn": ("n", "sn", 0.037),
    "sn-me": ("sn", "me", 0.047),
    "sn-sto": ("sn", "sto", 0.051),
}

#: Population groups: (name, share, skin reflectance, means of the measures in mm).
#: Group "a" is the Kenyan-African adult sample of REFERENCE.md; the others shift the means the
#: way published group differences go (narrower nose and mouth, wider or narrower face).
GROUPS: tuple[tuple[str, float, float, dict[str, float]], ...] = (
    (
        "a",
        0.25,
        0.28,
        {
            "en-en": 32.2,
            "ex-ex": 98.2,
            "al-al": 43.2,
            "ch-ch": 55.9,
            "zy-zy": 133.8,
            "go-go": 106.6,
            "n-sn": 51.0,
            "sn-me": 76.4,
            "sn-sto": 25.5,
        },
    ),
    (
        "b",
        0.35,
        0.52,
        {
            "en-en": 31.4,
            "ex-ex": 91.0,
            "al-al": 35.0,
            "ch-ch": 51.0,
            "zy-zy": 130.0,
            "go-go": 100.0,
            "n-sn": 53.0,
            "sn-me": 71.0,
            "sn-sto": 21.5,
        },
    ),
    (
        "c",
        0.25,
        0.45,
        {
            "en-en": 36.4,
            "ex-ex": 95.0,
            "al-al": 38.5,
            "ch-ch": 49.5,
            "zy-zy": 139.0,
            "go-go": 108.0,
            "n-sn": 50.0,
            "sn-me": 70.0,
            "sn-sto": 21.0,
        },
    ),
    (
        "d",
        0.15,
        0.38,
        {
            "en-en": 32.3,
            "ex-ex": 93.0,
            "al-al": 37.5,
            "ch-ch": 52.0,
            "zy-zy": 134.0,
            "go-go": 104.0,
            "n-sn": 52.0,
            "sn-me": 73.0,
            "sn-sto": 23.0,
        },
    ),
)

_SEX_SIZE = 0.02  # +-2 % overall size between the sexes
_SIZE_CV = 0.015  # shared size factor within a sex and group


@dataclass(frozen=True)
class Face:
    """One synthetic identity.

    Attributes
    ----------
    seed, namespace : int
        What generated it: ``make_face(seed, namespace=namespace)``.
    mesh : FaceMesh
        Shared topology.
    vertices : (n, 3) ndarray
        Model-frame positions, mm.
    normals : (n, 3) ndarray
        Unit vertex normals, model frame.
    albedo : (n,) ndarray
        Linear reflectance in [0, 1].
    specular : (2,) ndarray
        Blinn–Phong strength and exponent of the skin.
    params : dict
        Every drawn parameter (group, measures, relief amplitudes, albedo settings).
    """

    seed: int
    namespace: int
    mesh: FaceMesh
    vertices: np.ndarray
    normals: np.ndarray
    albedo: np.ndarray
    specular: np.ndarray
    params: dict = field(repr=False)

    @property
    def landmarks3d(self) -> np.ndarray:
        """(L, 3) model-frame positions of all landmarks (``mesh.landmark_names`` order)."""
        return self.vertices[self.mesh.landmark_vertices]


def _gauss(x, y, cx, cy, sx, sy):
    return np.exp(-0.5 * (((x - cx) / sx) ** 2 + ((y - cy) / sy) ** 2))


def _smoothstep(t):
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _draw_measures(rng: np.random.Generator) -> tuple[str, int, dict[str, float]]:
    shares = np.array([g[1] for g in GROUPS])
    gi = int(rng.choice(len(GROUPS), p=shares / shares.sum()))
    sex = int(rng.integers(2))
    size = (1.0 + _SEX_SIZE * (2 * sex - 1)) * (1.0 + _SIZE_CV * rng.standard_normal())
    means = GROUPS[gi][3]
    out = {}
    for name, (_, _, cv) in MEASURES.items():
        # Sex and the shared size factor carry part of the published variance (the samples mix
        # sexes); the rest is individual to the measure.
        own = np.sqrt(max(cv**2 - _SIZE_CV**2 - _SEX_SIZE**2, (0.4 * cv) ** 2))
        out[name] = float(means[name] * size * (1.0 + own * rng.standard_normal()))
    return GROUPS[gi][0], sex, out


def _targets(m: dict[str, float], p: dict[str, float]) -> dict[str, tuple[float, float]]:
    """Identity positions (x, y) of the warp's control landmarks."""
    nsn, snme, snsto = m["n-sn"], m["sn-me"], m["sn-sto"]
    eye_y = nsn - 7.0 + p["eye_height"]
    t = {
        "en_l": (m["en-en"] / 2, eye_y),
        "ex_l": (m["ex-ex"] / 2, eye_y + 1.5 + p["canthal_tilt"]),
        "ps_l": ((m["en-en"] + m["ex-ex"]) / 4, eye_y + 0.5),
        "br_in_l": (m["en-en"] / 2 + 0.5, eye_y + p["brow_height"]),
        "br_mid_l": (m["ex-ex"] * 0.37, eye_y + p["brow_height"] + 5.0 + p["brow_arch"]),
        "br_out_l": (m["ex-ex"] * 0.57, eye_y + p["brow_height"]),
        "al_l": (m["al-al"] / 2, 5.0 * nsn / 51.0),
        "ch_l": (m["ch-ch"] / 2, -snsto - 0.5 + p["mouth_curve"]),
        "zy_l": (m["zy-zy"] / 2, 36.0 * nsn / 51.0),
        "go_l": (m["go-go"] / 2, -42.0 * snme / 74.0),
        "n": (0.0, nsn),
        "prn": (0.0, 13.0 * nsn / 51.0 + p["tip_height"]),
        "sn": (0.0, 0.0),
        "ls": (0.0, -0.54 * snsto),
        "sto": (0.0, -snsto),
        "li": (0.0, -snsto - 9.0 * snme / 74.0),
        "sl": (0.0, -0.6 * snme),
        "pg": (0.0, -0.81 * snme),
        "me": (0.0, -snme),
        "tr": (0.0, 108.0 + p["forehead"]),
    }
    for k in [k for k in t if k.endswith("_l")]:
        x, y = t[k]
        t[k[:-2] + "_r"] = (-x, y)
    return t


def _warp(base: np.ndarray, targets: dict[str, tuple[float, float]], rng) -> np.ndarray:
    """Thin-plate-spline warp of the frontal positions ``base`` (n, 2) of the mean face onto the
    identity's landmarks."""
    names = sorted(targets)
    src = np.array([CANONICAL_LANDMARKS[k] for k in names])
    dst = np.array([targets[k] for k in names]) + 0.4 * rng.standard_normal((len(names), 2))
    tps = RBFInterpolator(src, dst - src, kernel="thin_plate_spline", smoothing=1.0)
    return base + tps(base)


def _relief_params(rng) -> dict[str, float]:
    n = rng.standard_normal
    return {
        "head_depth": 72.0 * (1 + 0.08 * n()),
        "forehead_slope": 0.12 * (1 + 0.4 * n()),
        "forehead_curve": 75.0 * (1 + 0.15 * n()),
        "chin_curve": 11.0 * (1 + 0.15 * n()),
        "nose_protrusion": 17.0 * (1 + 0.13 * n()),
        "nasion_height": 2.5 + 1.2 * n(),
        "bridge_hump": 1.0 + 1.2 * n(),
        "bridge_width": 10.0 * (1 + 0.12 * n()),
        "tip_width": 17.0 * (1 + 0.1 * n()),
        "tip_bulb": 2.0 * (1 + 0.3 * n()),
        "ala": 4.5 * (1 + 0.2 * n()),
        "socket_depth": 9.0 * (1 + 0.15 * n()),
        "eyeball": 4.0 * (1 + 0.15 * n()),
        "brow_ridge": 5.0 * (1 + 0.25 * n()),
        "cheekbone": 4.0 * (1 + 0.3 * n()),
        "cheek_hollow": 2.0 * (1 + 0.4 * n()),
        "muzzle": 8.0 * (1 + 0.2 * n()),
        "upper_lip": 4.0 * (1 + 0.2 * n()),
        "lower_lip": 4.5 * (1 + 0.2 * n()),
        "chin": 6.0 * (1 + 0.25 * n()),
        "jaw_angle": 3.0 * (1 + 0.3 * n()),
        # proportions not in MEASURES, in mm
        "eye_height": 1.0 * n(),
        "canthal_tilt": 1.2 * n(),
        "brow_height": 14.0 + 1.8 * n(),
        "brow_arch": 1.5 * n(),
        "mouth_curve": 0.8 * n(),
        "tip_height": 1.5 * n(),
        "forehead": 6.0 * n(),
    }


def _relief(x, y, phi, p: dict[str, float], rng) -> np.ndarray:
    """Depth z (mm) at canonical positions ``x, y`` (wrap angle ``phi``); the nose tip stands at
    about +20 mm, the cheeks near 0 and the head sides wrap back to about -100 mm."""
    z = -p["head_depth"] * (1.0 - np.cos(phi))
    up = np.maximum(0.0, y - 60.0)
    z -= up**2 / (2 * p["forehead_curve"]) + p["forehead_slope"] * up
    z -= np.maximum(0.0, -62.0 - y) ** 2 / (2 * p["chin_curve"])
    ax_ = np.abs(x)
    # nose: ridge from the nasion (y=51) to the tip (y=13), columella down to the subnasale
    t = np.clip((51.0 - y) / 38.0, 0.0, 1.0)
    prof = p["nasion_height"] + (p["nose_protrusion"] - p["nasion_height"]) * t**1.15
    prof += p["bridge_hump"] * np.sin(np.pi * t) * (y > 13)
    s = np.clip((13.0 - y) / 15.0, 0.0, 1.0)
    prof = np.where(y < 13.0, p["nose_protrusion"] * (1 - s**1.6) + 3.0 * s**1.6, prof)
    prof *= _smoothstep((y + 6.0) / 8.0) * _smoothstep((58.0 - y) / 6.0)
    width = p["bridge_width"] + (p["tip_width"] - p["bridge_width"]) * np.clip((48 - y) / 38, 0, 1)
    z += prof * np.exp(-0.5 * (x / (0.5 * width)) ** 2)
    z += p["tip_bulb"] * _gauss(x, y, 0.0, 13.0, 5.5, 5.0)
    z += p["ala"] * _gauss(ax_, y, 17.0, 6.0, 5.0, 4.5)
    # eyes and brows
    z -= p["socket_depth"] * _gauss(ax_, y, 31.0, 45.0, 14.0, 9.0)
    z += p["eyeball"] * _gauss(ax_, y, 32.0, 44.5, 10.0, 5.0)
    z += p["brow_ridge"] * (_gauss(ax_, y, 32.0, 58.0, 17.0, 5.5) + 0.8 * _gauss(x, y, 0, 57, 9, 7))
    # cheeks
    z += p["cheekbone"] * _gauss(ax_, y, 49.0, 28.0, 15.0, 11.0)
    z -= p["cheek_hollow"] * _gauss(ax_, y, 46.0, -12.0, 12.0, 13.0)
    # mouth and chin
    z += p["muzzle"] * _gauss(x, y, 0.0, -20.0, 28.0, 22.0)
    z += p["upper_lip"] * _gauss(x, y, 0.0, -17.0, 17.0, 4.0)
    z += p["lower_lip"] * _gauss(x, y, 0.0, -30.0, 15.0, 4.5)
    z -= 1.6 * _gauss(x, y, 0.0, -24.0, 22.0, 1.3)  # mouth line
    z -= 0.9 * _gauss(x, y, 0.0, -7.0, 2.5, 5.0)  # philtrum
    z -= 2.0 * _gauss(x, y, 0.0, -45.0, 14.0, 4.0)  # mentolabial sulcus
    z += p["chin"] * _gauss(x, y, 0.0, -62.0, 14.0, 9.0)
    z += p["jaw_angle"] * _gauss(ax_, y, 52.0, -44.0, 9.0, 10.0)
    # smooth random deformation
    for _ in range(10):
        cx, cy = rng.uniform(-70, 70), rng.uniform(-80, 115)
        sig = rng.uniform(14.0, 35.0)
        z += 1.2 * rng.standard_normal() * _gauss(x, y, cx, cy, sig, sig)
    return z


def _albedo(x, y, p: dict, lm: dict[str, tuple[float, float]], rng) -> np.ndarray:
    """Linear reflectance (n,) at canonical positions ``x, y``."""
    n = len(x)
    ax_ = np.abs(x)
    a = np.full(n, p["skin"])
    for _ in range(8):  # smooth blotches
        cx, cy, sig = rng.uniform(-70, 70), rng.uniform(-80, 115), rng.uniform(8, 30)
        a *= 1.0 + 0.06 * rng.standard_normal() * _gauss(x, y, cx, cy, sig, sig)
    a *= 1.0 - p["cheek_tint"] * _gauss(ax_, y, 42.0, 15.0, 14.0, 12.0)
    # eyebrows: a band along a parabola through the three brow landmarks
    bx = np.clip((ax_ - 17.0) / 38.0, 0.0, 1.0)
    centre = 58.0 + (p["brow_peak"] * 4.0) * bx * (1.6 - bx) + 2.0 * bx
    thick = p["brow_thick"] * (1.0 - 0.55 * bx)
    along = _smoothstep((ax_ - 14.0) / 4.0) * _smoothstep((60.0 - ax_) / 5.0)
    brow = along * _smoothstep(1.0 - np.abs(y - centre) / thick)
    a *= 1.0 - p["brow_dark"] * brow
    # lips
    lip_top = np.where(y > -24.0, (y + 24.0) / p["lip_upper"], (-24.0 - y) / p["lip_lower"])
    lips = _smoothstep(1.0 - (x / 26.0) ** 2 - lip_top**2)
    a *= 1.0 - p["lip_dark"] * _smoothstep(lips * 3.0)
    # eyes: aperture (almond), sclera, iris, pupil, lash line
    ex, ey = 32.0, 44.7
    u, v = (ax_ - ex) / 15.5, (y - ey) / p["eye_open"]
    aperture = u**2 + v**2 < 1.0
    r = np.hypot(ax_ - ex - 0.3, y - ey)
    eye = np.where(r < 2.0, 0.02, np.where(r < 5.8, p["iris"], p["sclera"]))
    a = np.where(aperture, eye, a)
    lash = np.abs(u**2 + v**2 - 1.0) < 0.35
    a = np.where(lash & (v > -0.2), a * 0.45, a)
    a *= 1.0 - 0.7 * _gauss(ax_, y, 7.5, 1.0, 2.5, 1.6)  # nostrils
    # freckle-like spots, moles and grain: identity texture
    k = rng.poisson(p["n_spots"])
    cx, cy = rng.uniform(-62, 62, k), rng.uniform(-30, 95, k)
    rad, dark = rng.uniform(1.0, 2.4, k), rng.uniform(0.05, 0.22, k)
    for i in range(0, k, 64):  # chunks of spots, vectorised over vertices
        sl = slice(i, i + 64)
        d2 = (x[:, None] - cx[None, sl]) ** 2 + (y[:, None] - cy[None, sl]) ** 2
        a *= np.prod(1.0 - dark[None, sl] * np.exp(-0.5 * d2 / rad[None, sl] ** 2), axis=1)
    for _ in range(rng.poisson(1.5)):
        mx, my = rng.uniform(-60, 60), rng.uniform(-60, 90)
        a *= 1.0 - rng.uniform(0.35, 0.6) * _gauss(x, y, mx, my, 2.0, 2.0)
    a *= 1.0 + p["grain"] * rng.standard_normal(n)
    return np.clip(a, 0.01, 0.95)


def _albedo_params(rng, skin: float) -> dict[str, float]:
    n = rng.standard_normal
    return {
        "skin": float(np.clip(skin * (1 + 0.12 * n()), 0.08, 0.75)),
        "cheek_tint": 0.08 * (1 + 0.5 * n()),
        "brow_peak": 1.0 + 0.4 * n(),
        "brow_thick": 5.5 * (1 + 0.2 * n()),
        "brow_dark": float(np.clip(0.55 + 0.15 * n(), 0.15, 0.85)),
        "lip_upper": 6.5 * (1 + 0.15 * n()),
        "lip_lower": 8.5 * (1 + 0.15 * n()),
        "lip_dark": float(np.clip(0.25 + 0.08 * n(), 0.05, 0.5)),
        "eye_open": 5.0 * (1 + 0.12 * n()),
        "iris": float(rng.uniform(0.06, 0.35)),
        "sclera": float(np.clip(0.72 + 0.05 * n(), 0.55, 0.85)),
        "n_spots": float(rng.lognormal(np.log(14.0), 0.9)),
        "grain": 0.01,
    }


def make_face(seed: int, *, namespace: int = SUBJECT, resolution: int = 113) -> Face:
    """Generate one face identity.

    Parameters
    ----------
    seed : int
        Identity number, >= 0. The same ``(seed, namespace, resolution)`` always gives the same
        face; a different resolution samples the same identity on a finer or coarser grid.
    namespace : int
        :data:`SUBJECT` for the scene's people, :data:`EXEMPLAR` for model exemplars.
    resolution : int
        Mesh resolution (see :func:`shbmm.geometry.mesh.face_mesh`).

    Returns
    -------
    Face
    """
    seed = check_int(None, "seed", seed, low=0)
    mesh = face_mesh(resolution)
    r_meas, r_warp, r_rel, r_def, r_alb, r_tex = identity_rngs(namespace, seed, 6)
    group, sex, meas = _draw_measures(r_meas)
    relief = _relief_params(r_rel)
    targets = _targets(meas, relief)
    x, y = mesh.uv[:, 0], mesh.uv[:, 1]
    base = np.column_stack([lateral_axis(y) * np.sin(mesh.phi), y])
    xy = _warp(base, targets, r_warp)
    z = _relief(x, y, mesh.phi, relief, r_def)
    vertices = np.column_stack([xy, z])
    skin = next(g[2] for g in GROUPS if g[0] == group)
    alb_p = _albedo_params(r_alb, skin)
    albedo = _albedo(x, y, alb_p, CANONICAL_LANDMARKS, r_tex)
    spec = np.array([r_alb.uniform(0.05, 0.25), r_alb.uniform(12.0, 40.0)])
    params = {"group": group, "sex": sex, "measures": meas, "relief": relief, "albedo": alb_p}
    return Face(
        seed=int(seed),
        namespace=int(namespace),
        mesh=mesh,
        vertices=vertices,
        normals=vertex_normals(vertices, mesh.triangles),
        albedo=albedo,
        specular=spec,
        params=params,
    )


def measure_face(face: Face) -> dict[str, float]:
    """3D distances (mm) between the landmark pairs of :data:`MEASURES` on a generated face."""
    lm = face.mesh.landmarks
    v = face.vertices
    return {k: float(np.linalg.norm(v[lm[a]] - v[lm[b]])) for k, (a, b, _) in MEASURES.items()}
