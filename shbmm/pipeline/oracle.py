"""Fits of synthetic images given part of the truth: the runner's oracle path.

An experiment's ``[oracle]`` table (:class:`shbmm.fitting.oracle.Oracles`) makes the runner fit
each (subject, pose) item with :func:`oracle_compute` instead of the plain fit: the render
already knows the truth (camera, face, each image's SH lighting), so it is read off the
renders (:func:`render_truth`) and handed to :func:`shbmm.fitting.oracle.fit_images_oracle`.
Oracle fits are cached under keys that also hold the oracle fields and this code's version
(:func:`shbmm.pipeline.fitcache.recipe_key`), so they never mix with plain fits, and a run
without ``[oracle]`` never comes here (its keys and fits are the plain ones).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from shbmm._util.provenance import code_version
from shbmm._util.validation import fail
from shbmm.data.multilight import combine
from shbmm.fitting.fit import Fit
from shbmm.fitting.oracle import Oracles, Truth, fit_images_oracle
from shbmm.fitting.settings import FitSettings
from shbmm.geometry import sh
from shbmm.pipeline import fitcache
from shbmm.pipeline.entries import fill_entries, store_entries
from shbmm.pipeline.items import WorkItem
from shbmm.pipeline.stages import tick
from shbmm.pipeline.synthetic import compose, render_item
from shbmm.scene.render import RenderOptions
from shbmm.scene.rigs import get_rig

__all__ = [
    "OracleImages",
    "oracle_code",
    "oracle_compute",
    "oracle_doc",
    "oracle_entries",
    "render_truth",
]


def oracle_code() -> str:
    """The version of the oracle path (this module and :mod:`shbmm.fitting.oracle`, with what
    they import): part of every oracle fit's key."""
    return code_version("shbmm.pipeline.oracle", "shbmm.fitting.oracle")


def oracle_doc(oracles: Oracles | None) -> dict | None:
    """What an oracle fit's key adds: the :class:`~shbmm.fitting.oracle.Oracles` fields that
    differ from the default and the oracle code's version; None for no oracle."""
    if oracles is None or not oracles.active:
        return None
    return {"fields": oracles.document(), "code": oracle_code()}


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
    images, landmarks, model, settings, truth: Truth, oracles: Oracles, clock: dict
) -> list[dict]:
    """The cache entries of an item's images fitted with ``oracles``
    (:func:`shbmm.pipeline.entries.fill_entries`, as a plain fit's); with ``own_basis`` the
    de-lit values (Eq. 13) come from the own basis."""
    t = time.perf_counter()
    fits = fit_images_oracle(images, landmarks, model, truth, oracles=oracles, settings=settings)
    seconds = (time.perf_counter() - t) / max(len(images), 1)
    tick(clock, "fit", t, len(images))
    t = time.perf_counter()
    own = (lambda fs: [_own_terms(f, truth.basis) for f in fs]) if oracles.own_basis else None
    out = fill_entries(fits, images, model, seconds, own)
    tick(clock, "de-light", t, len(out))
    return out


def oracle_compute(
    item: WorkItem, todo, model, settings, options, oracles: Oracles, store, clock
) -> dict:
    """:func:`shbmm.pipeline.synthetic.compute` with the oracle fit: render the rows ``todo``
    (``(index, row, key)``) need, read their truth, fit them with ``oracles`` and store their
    entries; returns index -> entry."""
    if options.mesh not in (None, model.resolution):
        fail(
            None,
            "render.mesh",
            f"oracle fits take the truth on the model's own mesh "
            f"({model.resolution} columns), got {options.mesh}",
        )
    rig = options.sized(get_rig(item.rig))
    t = time.perf_counter()
    rows = [row for _, row, _ in todo]
    renders, by_name, landmarks = render_item(item, rows, options, rig, model.resolution)
    images = [compose(row, by_name, rig.ambient) for row in rows]
    truth = render_truth(renders, rows, by_name, rig.ambient, model.order)
    tick(clock, "render", t, len(images))
    entries = oracle_entries(images, landmarks, model, settings, truth, oracles, clock)
    return store_entries(todo, entries, store, clock)


@dataclasses.dataclass(frozen=True)
class OracleImages:
    """Synthetic images fitted with some stages given the truth (``oracles``); the interface
    of :class:`shbmm.pipeline.synthetic.SyntheticImages`."""

    settings: FitSettings
    options: RenderOptions
    oracles: Oracles

    def keys(self, item: WorkItem, model, cache, code: dict):
        """The fit-cache keys of an item's rows (the oracle's fields and code in each) and its
        store (None without a cache)."""
        extra = oracle_doc(self.oracles)
        return fitcache.lookup(item, model, self.settings, self.options, cache, code, extra)

    def compute(self, item: WorkItem, todo, model, store, clock: dict) -> dict:
        """Index -> entry of the rows ``todo`` (``(index, row, key)``), stored in ``store``."""
        return oracle_compute(
            item, todo, model, self.settings, self.options, self.oracles, store, clock
        )
