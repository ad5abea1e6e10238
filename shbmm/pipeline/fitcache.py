"""The fit cache: what a fit's key is made of, and the checked store its entries live in.

A synthetic image is named by its recipe (rig, subject seed, pose, illumination or multi-light
parents and weights, render options with the image size, the mesh it is rendered on), and a
fit's key is the SHA-256 of the recipe, the model hash, the fit settings and the version of
every stage of :data:`CODE` (rendering, fit, de-lighting, features): a warm run renders
nothing, and a change of that code refits. An image from disk is keyed by its pixels and
shape (:func:`fit_key`). Entries live in ``<cache>/fits/<key[:2]>/<key>.arrays``
(:class:`shbmm._util.io.EntryStore`), checked whenever read.
"""

from __future__ import annotations

import dataclasses
from functools import lru_cache
from pathlib import Path

import numpy as np

from shbmm._util.provenance import code_version, json_sha256
from shbmm._util.store import EntryStore, check_arrays
from shbmm._util.validation import fail
from shbmm.fitting.settings import FitSettings
from shbmm.geometry.sh import n_terms
from shbmm.scene.render import RenderOptions
from shbmm.scene.rigs import get_rig

__all__ = [
    "CODE",
    "ENTRY_FORMAT",
    "code_versions",
    "fit_key",
    "fit_store",
    "lookup",
    "recipe",
    "recipe_key",
]

#: Layout of a fit-cache entry (its keys and dtypes); part of every key.
ENTRY_FORMAT = 5

#: The code that makes a fit-cache entry, by stage: modules (with every shbmm module they import,
#: :func:`shbmm._util.provenance.code_version`) and the functions (``module:function``) that
#: render and compose the images, run the fits and fill the entries. Each stage's version is
#: part of every key.
CODE = {
    "render": (
        "shbmm.data.synthetic",
        "shbmm.data.multilight",
        "shbmm.pipeline.synthetic:compose",
        "shbmm.pipeline.synthetic:render_item",
    ),
    "fit": (
        "shbmm.fitting.fit",
        "shbmm.pipeline.synthetic:compute",
        "shbmm.pipeline.entries:fit_entries",
    ),
    "delight": ("shbmm.fitting.lighting",),
    "features": ("shbmm.pipeline.entries", "shbmm.fitting.anchors"),
}


def code_versions() -> dict[str, str]:
    """Stage -> SHA-256 of its code (:data:`CODE`; each computed once per process)."""
    return {stage: code_version(*modules) for stage, modules in CODE.items()}


def fit_key(
    image: np.ndarray,
    landmarks: np.ndarray,
    model_hash: str,
    settings: FitSettings,
    *,
    code: dict | None = None,
) -> str:
    """The cache key of a fit of a given image (one from disk): SHA-256 of its pixels (as
    float32) and shape, the landmarks, the model hash, the settings and the versions of the
    fit, de-lighting and feature code (``code``, default :data:`CODE`'s)."""
    code = code if code is not None else code_versions()
    img = np.ascontiguousarray(image, dtype=np.float32)
    lm = np.ascontiguousarray(landmarks, dtype=np.float64)
    doc = {
        "entry": ENTRY_FORMAT,
        "shape": img.shape,
        "landmarks": lm.shape,
        "model": model_hash,
        "fit": dataclasses.asdict(settings),
        "code": {k: code[k] for k in ("fit", "delight", "features")},
    }
    return json_sha256(doc, img.tobytes(), lm.tobytes())


def recipe(item, row: dict, ambient: str, options: RenderOptions, resolution: int) -> dict:
    """What the image of a table row of ``item`` is a pure function of, with the rendering code:
    a single-light image's render arguments (noise seed 0; the other lights rendered with it do
    not matter), or a multi-light image's parents, ambient image and weights. ``resolution`` is
    the mesh the face is rendered on (``options.mesh`` or the model's); ``options.image_size``
    enters only when it sizes the rig's images otherwise (the same images, the same key)."""
    own = options.sized(rig := get_rig(item.rig)) is rig  # not in the keys of the rig's size
    render = {
        k: v
        for k, v in settings_fields(options).items()
        if k != "mesh" and not (k == "image_size" and own)
    }

    def one(name):
        return {
            "rig": str(item.rig),
            "seed": int(item.seed),
            "pose": str(item.pose),
            "illumination": str(name),
            "render": render,
            "noise_seed": 0,
            "resolution": int(resolution),
        }

    if row["kind"] == "multi":
        return {
            "multi": {
                "parents": [one(p) for p in row["parents"]],
                "ambient": one(ambient),
                "weights": [float(w) for w in row["weights"]],
            }
        }
    return one(row["illumination"])


def recipe_key(
    recipe: dict, model_hash: str, settings: FitSettings, code: dict, oracle: dict | None = None
) -> str:
    """The cache key of a synthetic image's fit: SHA-256 of its recipe, the model hash, the
    fit settings and every stage's code version; an oracle fit's also of ``oracle`` (its
    fields and code version, :func:`oracle_doc`; None, the plain fit, adds nothing)."""
    doc = {
        "entry": ENTRY_FORMAT,
        "recipe": recipe,
        "model": model_hash,
        "fit": settings_fields(settings),
        "code": code,
    }
    return json_sha256(doc | ({"oracle": oracle} if oracle else {}))


@lru_cache(maxsize=16)
def settings_fields(settings) -> dict:
    """``dataclasses.asdict`` of frozen settings, once per value (read-only: keys only dump it)."""
    return dataclasses.asdict(settings)


def fit_store(cache: Path, model, settings: FitSettings, shape) -> EntryStore:
    """The fit cache of ``cache`` for this model, these settings and images of ``shape``: every
    entry holds these arrays (dtype, shape; alpha any 1-D), finite β, α, ℓ, image and time
    (>= 0), and de-lit values that are numbers or NaN (a partial read: those of its arrays)."""
    spec = {
        "beta": ("float32", (settings.n_beta or model.shb_basis.shape[1],)),
        "alpha": ("float32", None),
        "ell": ("float64", (n_terms(settings.order),)),
        "delit": ("float32", (model.n_vertices,)),
        "image": ("float32", tuple(shape)),
        "samples": ("float32", (model.n_vertices,)),
        "inliers": ("bool", (model.n_vertices,)),
        "anchors": ("float32", (3, 2)),
        "converged": ("bool", ()),
        "reason": ("U", ()),
        "seconds": ("float64", ()),
        "meta": ("U", ()),
    }

    def check(path, arrays, skipped=frozenset()):  # skipped: not read (EntryStore.read)
        want = {k: v for k, v in spec.items() if k not in skipped}
        check_arrays(
            path,
            arrays,
            want,
            finite=[k for k in ("beta", "alpha", "ell", "image", "seconds") if k in want],
            no_inf=[k for k in ("delit", "samples", "anchors") if k in want],
        )
        if "seconds" in want and arrays["seconds"] < 0:
            fail(path, "seconds", f"expected a time >= 0, got {arrays['seconds']}")

    return EntryStore(cache, "fits", ENTRY_FORMAT, check)


def lookup(
    item, model, settings, options, cache, code, extra: dict | None = None
) -> tuple[list, EntryStore | None]:
    """The keys of a work item's rows and its fit cache (None without a cache); ``extra`` (an
    oracle fit's fields and code, :func:`shbmm.pipeline.oracle.oracle_doc`) keys oracle fits
    apart."""
    rig = options.sized(get_rig(item.rig))  # the images' size
    mesh = options.mesh or model.resolution
    keys = [
        recipe_key(recipe(item, r, rig.ambient, options, mesh), model.hash, settings, code, extra)
        for r in item.rows
    ]
    return keys, fit_store(cache, model, settings, rig.shape) if cache is not None else None
