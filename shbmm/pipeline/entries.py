"""Fit-cache entries: what every image backend stores of a fitted image.

An entry holds β, α, ℓ, the de-lit vertices, the image (for raw-pixel recognizers), the image
value and inlier flag at each vertex (for the harmonic-subspace recognizer), the three alignment
anchors (for 2-D baselines), the convergence flag and reason and the fit time. The synthetic,
disk and oracle backends fit their images in their own way and fill entries here, so the
entries' layout is written once (:data:`shbmm.pipeline.fitcache.ENTRY_FORMAT`).
"""

from __future__ import annotations

import time

import numpy as np

from shbmm.fitting.anchors import anchor_points
from shbmm.fitting.fit import fit_images
from shbmm.fitting.lighting import delight, vertex_terms_batch
from shbmm.pipeline.stages import tick

__all__ = ["fill_entries", "fit_entries", "store_entries", "vertex_values"]


def fit_entries(images, landmarks, model, settings, clock: dict) -> list[dict]:
    """Fit the images of one (subject, pose) together and de-light them.

    One pose fit and one sampled basis serve all (:func:`shbmm.fitting.fit.fit_images`). The
    fit and de-lighting times are added to ``clock`` (:func:`~shbmm.pipeline.stages.tick`).

    Parameters
    ----------
    images : list of ndarray
        (H, W) float32 images of one face in one pose.
    landmarks : ndarray
        (L, 2) their landmarks.
    model : SHBMM
    settings : FitSettings
    clock : dict
        A worker's stage clock.

    Returns
    -------
    list of dict
        The arrays of their cache entries (:func:`fill_entries`), ``seconds`` being the batch's
        fit time per image.
    """
    t = time.perf_counter()
    fits = fit_images(images, landmarks, model, settings=settings, conditions=False)  # not kept
    seconds = (time.perf_counter() - t) / max(len(images), 1)
    tick(clock, "fit", t, len(images))
    t = time.perf_counter()
    out = fill_entries(fits, images, model, seconds)
    tick(clock, "de-light", t, len(out))
    return out


def fill_entries(fits, images, model, seconds: float, terms=None) -> list[dict]:
    """The cache entries (without ``meta``) of fitted images, de-lit.

    A fit whose β, α or ℓ is not finite is stored as failed (zeros, de-lit NaN, ``converged``
    False), as the fit stores its own failures.

    Parameters
    ----------
    fits : list of Fit
    images : list of ndarray
        (H, W) the fitted images.
    model : SHBMM
    seconds : float
        Fit time per image.
    terms : callable, optional
        ``terms(fits)`` gives the usable fits' vertex terms; default
        :func:`~shbmm.fitting.lighting.vertex_terms_batch` (one product over the basis for
        all); the oracle fit's own basis passes its own.
    """
    out, usable, anchors = [], [], {}
    for fit, image in zip(fits, images, strict=True):
        beta, alpha, ell = (np.asarray(x, dtype=float) for x in (fit.beta, fit.alpha, fit.ell))
        ok = fit.pose is not None and np.isfinite(fit.residual_rms)
        converged, reason = fit.converged, fit.reason
        if not all(np.isfinite(x).all() for x in (beta, alpha, ell)):
            beta, ell, alpha = np.zeros_like(beta), np.zeros_like(ell), np.nan_to_num(alpha)
            ok, converged, reason = False, False, "fit: non-finite beta, alpha or ell"
        usable += [fit] if ok else []
        out.append(
            {
                "beta": beta.astype(np.float32),
                "alpha": alpha.astype(np.float32),
                "ell": ell.astype(np.float64),
                "delit": np.full(model.n_vertices, np.nan, np.float32),
                "image": np.asarray(image, dtype=np.float32),
                "samples": vertex_values(fit.samples if ok else None, model.n_vertices, np.float32),
                "inliers": vertex_values(fit.inliers if ok else None, model.n_vertices, np.bool_),
                "anchors": _anchors(fit.pose if ok else None, model, anchors),
                "converged": np.bool_(converged),
                "reason": np.array(reason),
                "seconds": np.float64(seconds),
                "_fit": fit if ok else None,
            }
        )
    terms = iter(terms(usable) if terms is not None else vertex_terms_batch(usable, model))
    for entry in out:
        fit = entry.pop("_fit")
        if fit is not None:
            entry["delit"] = delight(fit, model, terms=next(terms)).astype(np.float32)
    return out


def vertex_values(values, n: int, dtype) -> np.ndarray:
    """(n,) per-vertex array of a fit (``samples``: NaN where not sampled; ``inliers``), or its
    empty value (NaN, False) for a failed fit."""
    if values is None:
        return np.full(n, np.nan if dtype is np.float32 else False, dtype)
    return np.asarray(values, dtype=dtype)


def _anchors(pose, model, seen: dict) -> np.ndarray:
    """:func:`~shbmm.fitting.anchors.anchor_points` of a pose, once per pose object (a batch's
    images share theirs)."""
    if id(pose) not in seen:
        seen[id(pose)] = (pose, anchor_points(pose, model))  # the pose kept: its id stays its
    return seen[id(pose)][1]


def store_entries(todo, entries, store, clock: dict) -> dict:
    """Index -> entry of the rows ``todo`` (``(index, row, key)``), each written to ``store``
    (none: kept in memory only) under its key; the time goes to ``clock``'s ``store``."""
    t = time.perf_counter()
    out = {}
    for (i, _, key), entry in zip(todo, entries, strict=True):
        out[i] = entry
        if store is not None:
            store.write(key, entry)
    tick(clock, "store", t, len(out) if store is not None else 0)
    return out
