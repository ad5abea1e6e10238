"""De-lighting, re-lighting and cast-shadow error images (Sec. 4.1 of [1]_).

With a fit of image ``I_s`` (basis ``b_s = b̄ + Bβ_s``, lighting ``ℓ_s``) and the estimated
albedo ``λ_e = √(4π) b00`` (Eq. 8):

* error image ``E = I_s − b_s ℓ_s``; its cast-shadow part ``E_cast`` is ``E`` where the image falls
  below the model by more than the fit's shadow threshold and by a large share of the model's
  shading (see :func:`cast_error`);
* de-lit image, Eq. 9: ``I_d = I_s λ_e / (b_s ℓ_s)``;
  Eq. 13: ``I_d = (I_s − E_cast) λ_e / (b_s ℓ_s)``;
* re-lit image driven by a target's lighting ``ℓ_t``, Eq. 12:
  ``I_r = (b_s ℓ_t) I_s / (b_s ℓ_s)``; Eq. 14 with cast shadows:
  ``I_r = (b_s ℓ_t)(I_s − E_cast^s) / (b_s ℓ_s) + E_cast^t``.

Lighting moves between images in the model (head) frame (``Fit.ell_model``), so a target in
another pose lights the input as it lit the target's face; ``E_cast^t`` moves through the dense
vertex correspondence. Results exist per model vertex and as images, either in the input's
image frame (at full pixel resolution: the ratio is taken per pixel with the model terms
interpolated from the vertices) or in a canonical frontal frame. Where the model's shading
``b_s ℓ_s`` is too dark for a ratio (attached shadow) the ratio fades to 1, so the de-lit value
becomes the albedo estimate itself.

References
----------
.. [1] L. Zhang, S. Wang, D. Samaras, "Face Synthesis and Recognition from a Single Image under
   Arbitrary Unknown Lighting using a Spherical Harmonic Basis Morphable Model", CVPR 2005.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shbmm.fitting.fit import Fit
from shbmm.fitting.solver import fast_median
from shbmm.geometry.camera import Camera, to_screen
from shbmm.geometry.raster import interpolate, rasterize
from shbmm.model import SHBMM

__all__ = [
    "Frame",
    "cast_error",
    "delight",
    "frame_of_fit",
    "frontal_frame",
    "relight",
    "vertex_terms",
    "vertex_terms_batch",
]

#: Below this share of the model's median shading a ratio is unreliable and fades out.
DARK_SHARE = 0.3


def vertex_terms(fit: Fit, model: SHBMM) -> dict[str, np.ndarray]:
    """Model terms at every vertex (n,): ``albedo`` λ_e, ``shading`` b_s ℓ_s (model frame)."""
    t = len(fit.ell_model)
    k = len(fit.beta)
    b = model.mean_shb[:, :t] + (
        model.shb_basis.reshape(model.n_vertices, model.n_terms, -1)[:, :t, :k]
        @ fit.beta.astype(model.shb_basis.dtype)
    )
    return _terms(b, fit.ell_model)


def vertex_terms_batch(fits: list[Fit], model: SHBMM) -> list[dict[str, np.ndarray]]:
    """:func:`vertex_terms` of fits with the same SH order and β size, from one matrix product
    over the model's basis (instead of one pass over it per fit); equal to rounding."""
    if not fits:
        return []
    t, k = len(fits[0].ell_model), len(fits[0].beta)
    if any((len(f.ell_model), len(f.beta)) != (t, k) for f in fits):
        raise ValueError("fits: expected one SH order and one number of β components")
    n, mt = model.n_vertices, model.n_terms
    flat = model.shb_basis.reshape(n, mt, -1)[:, :t, :k].reshape(n * t, k)
    betas = np.stack([f.beta for f in fits]).astype(model.shb_basis.dtype)  # (m, k)
    u = (betas @ flat.T).reshape(len(fits), n, t)  # (m, n T) as made: no transposed copy
    return [_terms(model.mean_shb[:, :t] + ui, f.ell_model) for ui, f in zip(u, fits, strict=True)]


def _terms(b: np.ndarray, ell_model: np.ndarray) -> dict[str, np.ndarray]:
    b = b.astype(float)
    return {"basis": b, "albedo": np.sqrt(4 * np.pi) * b[:, 0], "shading": b @ ell_model}


def cast_error(error: np.ndarray, fit: Fit, shading: np.ndarray) -> np.ndarray:
    """``E_cast``: the error where the image is darker than the model by more than the fit's
    shadow threshold *and* by at least ``1 - settings.shadow_ratio`` of the model's shading, 0
    elsewhere (NaN stays NaN). The second test tells a cast shadow, which takes away a light,
    from dark texture the model does not hold (freckles, moles), which dims by a smaller share.

    Parameters
    ----------
    error, shading : ndarray
        ``E = I − b ℓ`` and ``b ℓ``, same shape (per vertex or per pixel).
    """
    e = np.asarray(error, dtype=float)
    cut = np.maximum(
        fit.thresholds[0], (1.0 - fit.settings.shadow_ratio) * np.asarray(shading, float)
    )
    return np.where(np.isnan(e), np.nan, np.where(e < -cut, e, 0.0))


def _shadow_free(img, shading, fit, cast_shadows, cast_mask):
    """``I − E_cast`` in the input frame: E_cast from ``cast_mask`` (E there, 0 elsewhere) when
    given, else from the threshold test of :func:`cast_error`; ``I`` without ``cast_shadows``."""
    if not cast_shadows:
        return img
    if cast_mask is not None:
        mask = np.asarray(cast_mask, dtype=bool)
        if mask.shape != img.shape:
            raise ValueError(f"cast_mask: expected the image's shape {img.shape}, got {mask.shape}")
        return np.where(mask, shading, img)
    return img - cast_error(img - shading, fit, shading)


def _ratio(num: np.ndarray, den: np.ndarray, dark: float) -> np.ndarray:
    """``num / den`` where ``den`` is well lit, fading to 1 as ``den`` falls below ``dark``."""
    w = np.clip(den / dark, 0.0, 1.0) if dark > 0 else np.ones_like(den)
    safe = np.where(den > 1e-6, den, 1.0)
    return w * num / safe + (1.0 - w)


@dataclass(frozen=True)
class Frame:
    """An image frame to draw per-vertex quantities in.

    Attributes
    ----------
    screen : (n, 3) ndarray
        Vertex (u, v, z).
    shape : (int, int)
    raster : shbmm.geometry.raster.Raster
    """

    screen: np.ndarray
    shape: tuple[int, int]
    raster: object

    def draw(self, values: np.ndarray, triangles: np.ndarray, *, fill=np.nan) -> np.ndarray:
        """Interpolate per-vertex ``values`` (n,) or (n, c) into the frame; ``fill`` elsewhere."""
        v = np.asarray(values, dtype=float)
        out = interpolate(self.raster, np.nan_to_num(v, nan=0.0), triangles, fill=fill)
        bad = interpolate(self.raster, np.isnan(v).astype(float), triangles, fill=1.0) > 0
        return np.where(bad, fill, out)


def frame_of_fit(fit: Fit, model: SHBMM, shape: tuple[int, int]) -> Frame:
    """The input image's frame: the fitted shape in the fitted pose."""
    screen = to_screen(model.shape(fit.alpha), scale=fit.scale, rotation=fit.rotation, t2d=fit.t2d)
    return Frame(screen, tuple(shape), rasterize(screen, model.triangles, shape))


def frontal_frame(model: SHBMM, camera: Camera | None = None) -> Frame:
    """A canonical frontal frame: the mean shape seen by a frontal camera."""
    cam = camera or Camera()
    screen = cam.screen(model.mean_shape.astype(float))
    return Frame(screen, cam.shape, rasterize(screen, model.triangles, cam.shape))


def delight(
    fit: Fit,
    model: SHBMM,
    *,
    cast_shadows: bool = True,
    image: np.ndarray | None = None,
    frame: Frame | None = None,
    cast_mask: np.ndarray | None = None,
    terms: dict | None = None,
) -> np.ndarray:
    """De-lit face: Eq. 13 (``cast_shadows=True``) or Eq. 9.

    Parameters
    ----------
    fit : Fit
    model : SHBMM
    cast_shadows : bool
        Remove ``E_cast`` first (Eq. 13).
    image : (H, W) ndarray, optional
        The fitted image. Given with ``frame=None``, the result is an image in the input frame at
        full pixel resolution.
    frame : Frame, optional
        Draw the per-vertex result into this frame (e.g. :func:`frontal_frame`).
    cast_mask : (H, W) ndarray of bool, optional
        With ``image`` (input frame) and ``cast_shadows``: the cast shadows to remove, e.g.
        ``shbmm.fitting.shadows.cast_shadow_mask(...).mask``; ``E_cast = E`` there and 0 elsewhere,
        instead of the threshold test of :func:`cast_error`.
    terms : dict, optional
        :func:`vertex_terms` of this fit, if already computed (e.g. by
        :func:`vertex_terms_batch` for many fits).

    Returns
    -------
    ndarray
        (n,) per vertex (NaN where not seen) when neither ``image`` nor ``frame`` is given; else an
        image, NaN off the fitted face (in the input frame every pixel the fitted shape covers
        has a value, hidden vertices included, since the ratio is taken per pixel). Values are
        reflectances in [0, 1] up to the model's gauge (the mean face's mean albedo); multiply by
        255 for an 8-bit picture.
    """
    terms = vertex_terms(fit, model) if terms is None else terms
    dark = DARK_SHARE * fast_median(terms["shading"][fit.visible])
    if image is not None and frame is None:
        fr = frame_of_fit(fit, model, np.shape(image))
        tris = model.triangles
        shading = fr.draw(terms["shading"], tris)
        albedo = fr.draw(terms["albedo"], tris)
        img = np.asarray(image, dtype=float)
        return albedo * _ratio(
            _shadow_free(img, shading, fit, cast_shadows, cast_mask), shading, dark
        )
    if cast_mask is not None:
        raise ValueError("cast_mask: an image-frame mask needs image= (and no frame=)")
    samples = fit.samples
    num = samples - cast_error(fit.error, fit, terms["shading"]) if cast_shadows else samples
    out = terms["albedo"] * _ratio(num, terms["shading"], dark)
    return out if frame is None else frame.draw(out, model.triangles)


def relight(
    fit: Fit,
    target: Fit,
    model: SHBMM,
    *,
    cast_shadows: bool = True,
    image: np.ndarray | None = None,
    frame: Frame | None = None,
    cast_mask: np.ndarray | None = None,
) -> np.ndarray:
    """Re-lit face: the input of ``fit`` under the lighting of ``target``, Eq. 14 or Eq. 12.

    Parameters are those of :func:`delight`; ``target`` is the fit of the target image (any
    subject, any pose). With ``cast_shadows`` the input's cast shadows are removed (``cast_mask``
    as in :func:`delight`) and the target's ``E_cast`` added (through the vertex
    correspondence; hidden target vertices add none).

    Returns
    -------
    ndarray
        Per vertex (n,), or an image as in :func:`delight`, in intensity levels.
    """
    terms = vertex_terms(fit, model)
    new = terms["basis"] @ target.ell_model
    dark = DARK_SHARE * fast_median(terms["shading"][fit.visible])
    e_t = (
        np.nan_to_num(
            cast_error(target.error, target, vertex_terms(target, model)["shading"]), nan=0.0
        )
        if cast_shadows
        else 0.0
    )
    if image is not None and frame is None:
        fr = frame_of_fit(fit, model, np.shape(image))
        tris = model.triangles
        shading, new_px = fr.draw(terms["shading"], tris), fr.draw(new, tris)
        img = np.asarray(image, dtype=float)
        num = _shadow_free(img, shading, fit, cast_shadows, cast_mask)
        add = fr.draw(np.broadcast_to(e_t, new.shape), tris) if cast_shadows else 0.0
        return new_px * _ratio(num, shading, dark) + add
    if cast_mask is not None:
        raise ValueError("cast_mask: an image-frame mask needs image= (and no frame=)")
    samples = fit.samples
    num = samples - cast_error(fit.error, fit, terms["shading"]) if cast_shadows else samples
    out = new * _ratio(num, terms["shading"], dark) + e_t
    return out if frame is None else frame.draw(out, model.triangles)
