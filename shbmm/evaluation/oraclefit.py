"""Fits of synthetic images given part of the truth: the runner's oracle path.

An experiment's ``[oracle]`` table (:class:`shbmm.fitting.oracle.Oracles`) makes the runner fit
each (subject, pose) item with :func:`oracle_compute` instead of the plain fit: the render
already knows the truth (camera, face, each image's SH lighting), so it is read off the
renders (:func:`render_truth`) and handed to :func:`shbmm.fitting.oracle.fit_images_oracle`.
Oracle fits are cached under keys that also hold the oracle fields and this code's version
(:func:`shbmm.evaluation.fitcache.recipe_key`), so they never mix with plain fits, and a run
without ``[oracle]`` never comes here (its keys and fits are the plain ones).
"""

from __future__ import annotations

import time

import numpy as np

from shbmm._util.provenance import code_version
from shbmm._util.validation import fail
from shbmm.data.multilight import combine
from shbmm.data.synthetic import detected_landmarks, render_subject
from shbmm.evaluation.stages import tick
from shbmm.fitting.fit import Fit
from shbmm.fitting.oracle import Oracles, Truth, fit_images_oracle
from shbmm.geometry import sh

__all__ = ["oracle_code", "oracle_compute", "render_truth"]


def oracle_code() -> str:
    """The version of the oracle path (this module and :mod:`shbmm.fitting.oracle`, with what
    they import): part of every oracle fit's key."""
    return code_version("shbmm.evaluation.oraclefit", "shbmm.fitting.oracle")


def render_truth(renders, rows, by_name: dict, ambient: str, order: int) -> Truth:
    """The :class:`Truth` of one item from its renders (one subject and pose).

    Parameters
    ----------
    renders : list of Rendering
        Of the item's single-light images (one face, one camera).
    rows : list of dict
        The image-table rows fitted (``kind``, ``illumination`` or ``parents``/``weights``).
    by_name : dict
        Illumination -> Rendering.
    ambient : str
        The rig's ambient-only illumination (a multi-light image's ``A`` of
        ``A + Σ w (I_k − A)``: its light combines the same way).
    order : int
        SH order of the own basis.
    """
    geom = renders[0].geometry
    cam, face = geom.camera, geom.face
    ells = [
        combine(
            np.stack([by_name[p].ell for p in r["parents"]]), by_name[ambient].ell, r["weights"]
        )
        if r["kind"] == "multi"
        else by_name[r["illumination"]].ell
        for r in rows
    ]
    return Truth(
        scale=float(cam.scale),
        rotation=cam.rotation,
        t2d=cam.t2d,
        vertices=np.asarray(face.vertices, float),
        basis=sh.sh_basis(face.normals, order=order, albedo=face.albedo),
        ells=np.asarray(ells, float).reshape(len(rows), -1),
    )


def _own_terms(fit: Fit, basis: np.ndarray) -> dict:
    """:func:`shbmm.fitting.lighting.vertex_terms` of the own basis (n, T) under ``fit``'s ℓ."""
    b = np.asarray(basis, float)
    return {"basis": b, "albedo": np.sqrt(4 * np.pi) * b[:, 0], "shading": b @ fit.ell_model}


def oracle_entries(
    images, landmarks, model, settings, truth: Truth, oracles: Oracles, fill, clock: dict
) -> list[dict]:
    """The cache entries of an item's images fitted with ``oracles``, filled by ``fill`` (the
    runner's ``_fill``, the arrays of a plain fit's entries); with ``own_basis`` the de-lit
    values (Eq. 13) come from the own basis."""
    t = time.perf_counter()
    fits = fit_images_oracle(images, landmarks, model, truth, oracles=oracles, settings=settings)
    seconds = (time.perf_counter() - t) / max(len(images), 1)
    tick(clock, "fit", t, len(images))
    t = time.perf_counter()
    own = (lambda fs: [_own_terms(f, truth.basis) for f in fs]) if oracles.own_basis else None
    out = fill(fits, images, model, seconds, own)
    tick(clock, "de-light", t, len(out))
    return out


def oracle_compute(
    item, todo, model, settings, options, oracles: Oracles, rig, store, clock, *, compose, fill
) -> dict:
    """``shbmm.evaluation.runner._compute`` with the oracle fit: render the rows ``todo``
    (``(index, row, key)``) need, read their truth, fit them with ``oracles`` and store their
    entries; returns index -> entry. ``compose`` and ``fill`` are the runner's."""
    if options.mesh not in (None, model.resolution):
        fail(
            None,
            "render.mesh",
            f"oracle fits take the truth on the model's own mesh "
            f"({model.resolution} columns), got {options.mesh}",
        )
    t = time.perf_counter()
    names = sorted(
        {
            p
            for _, r, _ in todo
            for p in (
                (*r["parents"], rig.ambient) if r["kind"] == "multi" else (r["illumination"],)
            )
        }
    )
    renders = render_subject(
        item["seed"], rig, item["pose"], names, options=options, resolution=model.resolution
    )
    by_name = dict(zip(names, renders, strict=True))
    rows = [row for _, row, _ in todo]
    images = [compose(row, by_name, rig.ambient) for row in rows]
    truth = render_truth(renders, rows, by_name, rig.ambient, model.order)
    landmarks = detected_landmarks(
        renders[0].landmarks, options, rig.name, item["seed"], item["pose"]
    )
    tick(clock, "render", t, len(images))
    entries = oracle_entries(images, landmarks, model, settings, truth, oracles, fill, clock)
    t = time.perf_counter()
    out = {}
    for (i, _, key), entry in zip(todo, entries, strict=True):
        out[i] = entry
        if store is not None:
            store.write(key, entry)
    tick(clock, "store", t, len(out) if store is not None else 0)
    return out
