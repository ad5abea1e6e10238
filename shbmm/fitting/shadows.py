"""Cast-shadow detection from a fit: a geometric prior checked against photometric evidence.

The fit's lighting ``ℓ`` (order 2) is explained as one directional light plus ambient
(:func:`light_from_ell`). Rays from the fitted surface toward that light give the shadows the
fitted shape would cast (the *prior*). The fitted light decomposition also says what each pixel
would look like in full shadow: ``I ≈ λ_e · a`` (the ambient share), against ``S = b ℓ`` when lit,
so the *expected loss* ``S − λ_e a`` is known per pixel. :func:`cast_shadow_mask` then marks

* *seeds*: pixels within ``radius`` (1) pixel of the prior whose expected loss is above
  ``k_noise`` (3) residual SDs and that are *dark*, ``I < S − depth·loss`` (depth 0.7);
* pixels connected to a seed through dark pixels that are either in the prior with an expected
  loss below the noise (grazing light: no photometric test can tell them) or anywhere with a
  clearly measurable loss (``k_grow`` SDs: the shadow runs on where the prior stops short);
* the dark pixels of every connected piece of the prior in which fewer than ``faint_share`` of
  the pixels are detectable: there the image cannot confirm or refute the prior, so it stands.

The fitted mesh is the mean shape plus the landmark-driven α, so its nose and eye-socket depth
are off and the prior alone is a poor mask; the photometric test corrects it where the loss is
measurable, the prior decides only where it is not.

On the shadow report (PIE-like side flashes, subjects 0-2, frontal and side poses) this gives a
median IoU of 0.56 against the true cast shadows (0.59 over 12 subjects), against 0.31 (0.45)
for ``E_cast`` alone; the light direction is 1-4° off. With the true shape in the fitted pose
the same rule gives 0.63-0.64 and with the true shadow mask as the prior 0.80, so the fitted
shape is what limits it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from shbmm.fitting.fit import Fit
from shbmm.fitting.lighting import frame_of_fit, vertex_terms
from shbmm.geometry import sh
from shbmm.geometry.mesh import vertex_normals
from shbmm.geometry.occlusion import cast_shadow
from shbmm.model import SHBMM

__all__ = ["CastShadows", "Light", "cast_shadow_mask", "classify_shadows", "light_from_ell"]


@dataclass(frozen=True)
class Light:
    """One directional light plus ambient, the closest to an SH lighting on given normals.

    Attributes
    ----------
    direction : (3,) ndarray
        Unit vector toward the light, in the frame of the normals given.
    intensity, ambient : float
        Irradiance of the light on a surface facing it and the uniform ambient irradiance, in the
        units of ``ℓ`` (the model's albedo gauge).
    residual : float
        RMS irradiance difference on the normals (units of ``ℓ``).
    """

    direction: np.ndarray
    intensity: float
    ambient: float
    residual: float

    @property
    def azimuth_elevation(self) -> tuple[float, float]:
        """Degrees, as :func:`shbmm.scene.rigs.light_direction` takes them (camera frame:
        positive azimuth toward the image left, positive elevation up)."""
        x, y, z = np.asarray(self.direction, dtype=float)
        return float(np.degrees(np.arctan2(-x, z))), float(np.degrees(np.arcsin(np.clip(y, -1, 1))))


def _fibonacci(n: int) -> np.ndarray:
    """(n, 3) near-uniform unit vectors on the sphere."""
    i = np.arange(n) + 0.5
    polar = np.arccos(1.0 - 2.0 * i / n)
    azim = np.pi * (1.0 + 5.0**0.5) * i
    return np.column_stack(
        [np.cos(azim) * np.sin(polar), np.sin(azim) * np.sin(polar), np.cos(polar)]
    )


def _solve(ell: np.ndarray, gram: np.ndarray, dirs: np.ndarray):
    """Best ``(ambient, intensity)`` per candidate direction (closed form, 2×2 normal equations).

    ``ell`` (9,), ``gram`` (9, 9) the SH Gram matrix of the normals, ``dirs`` (k, 3). Returns
    (k,) arrays ambient, intensity and the squared residual (infinite where the light would be
    negative or the 2×2 system singular).
    """
    amb = sh.ambient_ell(1.0, order=2)
    lit = sh.directional_ell(dirs, order=2).reshape(-1, 9)
    aa, al = amb @ gram @ amb, lit @ gram @ amb
    ll = np.einsum("ki,ij,kj->k", lit, gram, lit)
    ba, bl = amb @ gram @ ell, lit @ gram @ ell
    det = aa * ll - al**2
    a = (ll * ba - al * bl) / det
    e = (aa * bl - al * ba) / det
    res = ell @ gram @ ell - a * ba - e * bl
    return a, e, np.where((e > 0) & (a >= 0) & (det > 0), res, np.inf)


def light_from_ell(ell: np.ndarray, normals: np.ndarray, *, n_directions: int = 4000) -> Light:
    """Directional light + ambient whose order-2 irradiance best matches ``ell`` on ``normals``.

    Least squares of the irradiance ``Y(n) (ℓ − a ℓ_amb − e ℓ_dir(d))`` over the normals: for each
    candidate direction ``d`` the amounts ``a, e`` are linear (closed form), so the direction is
    searched on a near-uniform grid of the sphere (``n_directions``) and refined on three finer
    local 7×7 grids (steps 0.05, 0.015, 0.004 rad), all vectorised.

    Parameters
    ----------
    ell : (9,) array_like
        Order-2 lighting (``Fit.ell`` in the camera frame, or ``Fit.ell_model``).
    normals : (m, 3) array_like
        Unit normals of the lit surface in the same frame (e.g. the fit's visible vertices).
    n_directions : int
        Size of the coarse grid.

    Returns
    -------
    Light
    """
    ell = np.asarray(ell, dtype=float)
    if ell.shape != (9,):
        raise ValueError(f"ell: expected an order-2 lighting of shape (9,), got {ell.shape}")
    normals = np.asarray(normals, dtype=float)
    if normals.ndim != 2 or normals.shape[1] != 3 or len(normals) < 9:
        raise ValueError(f"normals: expected (m, 3) unit normals with m >= 9, got {normals.shape}")
    if not (np.isfinite(ell).all() and np.isfinite(normals).all()):
        raise ValueError("ell, normals: expected finite values")
    if np.abs(np.linalg.norm(normals, axis=1) - 1.0).max() > 1e-3:
        raise ValueError("normals: expected unit vectors")
    if int(n_directions) < 1:
        raise ValueError(f"n_directions: expected a positive integer, got {n_directions!r}")
    y = sh.sh_basis(normals, order=2)
    gram = y.T @ y / len(y)
    dirs = _fibonacci(int(n_directions))
    with np.errstate(divide="ignore", invalid="ignore"):  # singular 2x2 systems give inf below
        a, e, res = _solve(ell, gram, dirs)
    if not np.isfinite(res).any():
        raise ValueError(
            "ell: no directional light with positive intensity plus non-negative ambient "
            "explains it on these normals (dark or inverted lighting, or normals all alike)"
        )
    i = int(np.argmin(res))
    d = dirs[i]
    g = np.linspace(-3.0, 3.0, 7)
    for step in (0.05, 0.015, 0.004):
        helper = np.array([0.0, 0.0, 1.0]) if abs(d[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        ex = np.cross(d, helper)
        ex /= np.linalg.norm(ex)
        ey = np.cross(d, ex)
        cand = (d + step * (g[:, None, None] * ex + g[None, :, None] * ey)).reshape(-1, 3)
        cand /= np.linalg.norm(cand, axis=1, keepdims=True)
        with np.errstate(divide="ignore", invalid="ignore"):
            a, e, res = _solve(ell, gram, cand)
        i = int(np.argmin(res))
        d = cand[i]
    return Light(d, float(e[i]), float(a[i]), float(np.sqrt(max(res[i], 0.0))))


@dataclass(frozen=True)
class CastShadows:
    """Result of :func:`cast_shadow_mask`; images are (H, W).

    Attributes
    ----------
    mask : ndarray of bool
        Detected cast shadows.
    predicted : ndarray of bool
        Shadows the fitted shape casts under ``light`` (the geometric prior).
    detectable : ndarray of bool
        Pixels whose expected loss if shadowed exceeds ``k_noise`` residual SDs.
    loss : ndarray of float
        Expected loss if shadowed, ``S − λ_e a`` (levels; NaN off the fitted face).
    light : Light
        Camera-frame light decomposition of ``fit.ell``.
    seconds : float
        Time taken.
    """

    mask: np.ndarray
    predicted: np.ndarray
    detectable: np.ndarray
    loss: np.ndarray
    light: Light
    seconds: float = field(default=0.0)

    def arrays(self) -> dict[str, np.ndarray]:
        """The detected mask and light as arrays, for ``fit.npz`` beside :meth:`Fit.arrays`."""
        return {
            "cast_shadow_mask": self.mask,
            "light_direction": self.light.direction,
            "light_intensity": np.float64(self.light.intensity),
            "light_ambient": np.float64(self.light.ambient),
        }


def _reconstruct(seeds: np.ndarray, allowed: np.ndarray) -> np.ndarray:
    """Pixels of ``allowed`` 8-connected to a seed (morphological reconstruction), (H, W) bool."""
    n, labels = cv2.connectedComponents(allowed.astype(np.uint8), connectivity=8)
    keep = np.zeros(n, dtype=bool)
    keep[np.unique(labels[seeds & allowed])] = True
    keep[0] = False
    return keep[labels]


def classify_shadows(
    image: np.ndarray,
    shading: np.ndarray,
    loss: np.ndarray,
    predicted: np.ndarray,
    noise_sd: float,
    *,
    depth: float = 0.7,
    k_noise: float = 3.0,
    radius: int = 1,
    k_grow: float | None = 4.0,
    faint_share: float = 0.2,
) -> tuple[np.ndarray, np.ndarray]:
    """The decision of :func:`cast_shadow_mask` on images.

    Parameters
    ----------
    image, shading, loss : (H, W) ndarray of float
        Input ``I``, lit model ``S`` and expected loss if shadowed (NaN off the face).
    predicted : (H, W) ndarray of bool
        Geometric prior.
    noise_sd : float
        SD of what the model does not explain (levels, > 0).
    depth, k_noise, radius, k_grow, faint_share
        As for :func:`cast_shadow_mask`.

    Returns
    -------
    mask, detectable : (H, W) ndarray of bool
    """
    img = np.asarray(image, dtype=float)
    predicted = np.asarray(predicted, dtype=bool)
    shading, loss = np.asarray(shading, dtype=float), np.asarray(loss, dtype=float)
    if img.ndim != 2 or not img.shape == shading.shape == loss.shape == predicted.shape:
        raise ValueError(
            f"image, shading, loss, predicted: expected one (H, W) shape, got {img.shape}, "
            f"{shading.shape}, {loss.shape}, {predicted.shape}"
        )
    if not np.isfinite(noise_sd) or noise_sd <= 0:
        raise ValueError(f"noise_sd: expected a positive number, got {noise_sd!r}")
    if int(radius) != radius or radius < 0:
        raise ValueError(f"radius: expected a non-negative integer, got {radius!r}")
    on = np.isfinite(loss) & np.isfinite(shading)
    with np.errstate(invalid="ignore"):
        detectable = on & (loss > k_noise * noise_sd)
        dark = on & (img < shading - depth * loss)
        clear = on & (loss > (np.inf if k_grow is None else k_grow) * noise_sd)
    size = 2 * int(radius) + 1
    zone = cv2.dilate(predicted.astype(np.uint8), np.ones((size, size), np.uint8)) > 0
    seeds = dark & detectable & zone
    mask = _reconstruct(seeds, seeds | (predicted & dark & ~detectable) | (dark & clear))
    n, pieces = cv2.connectedComponents(predicted.astype(np.uint8), connectivity=4)
    faint = np.bincount(pieces[detectable], minlength=n) < faint_share * np.bincount(
        pieces.ravel(), minlength=n
    )
    faint[0] = False
    return mask | (faint[pieces] & dark), detectable


def cast_shadow_mask(
    fit: Fit,
    model: SHBMM,
    image: np.ndarray,
    *,
    frame=None,
    light: Light | None = None,
    shape: np.ndarray | None = None,
    depth: float = 0.7,
    k_noise: float = 3.0,
    radius: int = 1,
    k_grow: float | None = 4.0,
    faint_share: float = 0.2,
) -> CastShadows:
    """Cast shadows of a fitted image: ray-cast prior, checked by the expected shadow loss.

    Parameters
    ----------
    fit : Fit
    model : SHBMM
    image : (H, W) array_like
        The fitted image.
    frame : shbmm.fitting.lighting.Frame, optional
        ``frame_of_fit(fit, model, image.shape)`` if already at hand.
    light : Light, optional
        Camera-frame light to cast the prior with; default :func:`light_from_ell` of ``fit.ell``
        on the fitted shape's visible normals.
    shape : (n, 3) array_like, optional
        Model-frame vertices to cast the prior from (e.g. a better shape estimate); default
        ``model.shape(fit.alpha)``. Drawn through ``frame``'s raster, in the fitted pose.
    depth : float
        A pixel is dark enough for a shadow when ``I < S − depth · loss`` (0: any darkening,
        1: down to the full-shadow level ``λ_e a``).
    k_noise : float
        Loss needed for the photometric test, in units of the fit's noise estimate
        ``thresholds[0] / settings.shadow_k`` (its robust residual SD, but never below
        ``settings.floor / settings.shadow_k``, 2 levels by default).
    radius : int
        Seeds may lie this many pixels outside the prior (its geometric error).
    k_grow : float or None
        From the seeds the mask grows, without the prior, through dark pixels whose expected loss
        exceeds ``k_grow`` SDs (None: no such growth).
    faint_share : float
        A 4-connected piece of the prior with fewer detectable pixels than this share is kept
        where dark, seeds or not.

    Returns
    -------
    CastShadows
    """
    t0 = time.perf_counter()
    img = np.asarray(image, dtype=float)
    if img.ndim != 2:
        raise ValueError(f"image: expected a 2-D grey image, got shape {img.shape}")
    if len(fit.ell) != 9 or fit.pose is None:
        raise ValueError("fit: expected a fit with a pose and an order-2 lighting (9 terms)")
    fr = frame if frame is not None else frame_of_fit(fit, model, img.shape)
    tris = model.triangles
    verts = model.shape(fit.alpha) if shape is None else shape
    vcam = np.asarray(verts, dtype=float) @ np.asarray(fit.rotation, float).T
    ncam = vertex_normals(vcam, tris)
    if light is None:
        light = light_from_ell(fit.ell, ncam[fit.visible])
    terms = vertex_terms(fit, model)
    shading = fr.draw(terms["shading"], tris)
    loss = shading - fr.draw(terms["albedo"], tris) * light.ambient
    points, normals = fr.draw(vcam, tris), fr.draw(ncam, tris)
    on = np.isfinite(points).all(-1) & np.isfinite(normals).all(-1) & np.isfinite(loss)
    predicted = np.zeros(img.shape, dtype=bool)
    predicted[on] = cast_shadow(points[on], normals[on], vcam, tris, light.direction)[:, 0]
    mask, detectable = classify_shadows(
        img,
        shading,
        loss,
        predicted,
        fit.thresholds[0] / fit.settings.shadow_k,
        depth=depth,
        k_noise=k_noise,
        radius=radius,
        k_grow=k_grow,
        faint_share=faint_share,
    )
    return CastShadows(mask, predicted, detectable, loss, light, time.perf_counter() - t0)
