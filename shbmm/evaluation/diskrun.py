"""Fits of images read from disk: their cache keys (of the files' bytes) and their computation.

The runner's work item for a data set on disk (:mod:`shbmm.data.disk`) is one (subject, pose)
as for a synthetic one; its images are read from their files inside the worker that fits them,
one item at a time, so no process holds more than one item's images. Multi-light rows are
composed from the item's files (ambient counted once, :func:`shbmm.data.multilight.combine`).
Images of an item that share their landmarks (and landmark set) are fitted together
(:func:`shbmm.fitting.fit.fit_images`); an image with landmarks of its own alone.

**Keys.** A fit of a disk image is keyed by the SHA-256 of the file's bytes (a multi-light
image: its parents' and ambient's hashes and the weights), the display gamma undone, the
landmarks and their set, the model hash (of the landmark-set variant,
:func:`shbmm.data.ibug.landmark_model`), the fit settings and the code versions of
:data:`shbmm.evaluation.fitcache.CODE` plus this module's reading code: a renamed or moved file
keeps its fits, an edited one is refitted.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from shbmm._util.provenance import code_version, json_sha256
from shbmm.data.ibug import landmark_model
from shbmm.data.images import read_image
from shbmm.data.multilight import combine
from shbmm.evaluation import fitcache
from shbmm.evaluation.fitcache import ENTRY_FORMAT, _fields, fit_store
from shbmm.evaluation.stages import tick as _tick

__all__ = [
    "annotate",
    "disk_compute",
    "disk_lookup",
    "is_disk",
    "lookup_item",
    "model_file",
    "read_version",
]


def is_disk(item: dict) -> bool:
    """Whether a work item's images are files (rows with a ``path``)."""
    return "sha256" in item["rows"][0] and isinstance(item["rows"][0].get("path"), str)


def read_version() -> str:
    """SHA-256 of the code that reads and composes disk images (this module and its imports)."""
    return code_version("shbmm.evaluation.diskrun", "shbmm.data.images", "shbmm.data.multilight")


def _by_name(item: dict) -> dict:
    return {r["illumination"]: r for r in item["rows"] if r["kind"] != "multi"}


def _ambient(item: dict) -> dict | None:
    return next((r for r in item["rows"] if r["kind"] == "ambient"), None)


def _source(item: dict, row: dict) -> tuple[dict, dict]:
    """``(recipe, landmark row)`` of a row: its file hash, or its parents' and ambient's."""
    if row["kind"] != "multi":
        return {"sha256": row["sha256"]}, row
    names, amb = _by_name(item), _ambient(item)
    return {
        "parents": [names[p]["sha256"] for p in row["parents"]],
        "ambient": amb["sha256"],
        "weights": [float(w) for w in row["weights"]],
    }, amb


def disk_lookup(item: dict, model, settings, cache, code) -> tuple[list, object]:
    """The fit-cache keys of an item's rows and its store (None without a cache)."""
    read = read_version()
    keys = []
    for row in item["rows"]:
        recipe, lm_row = _source(item, row)
        lm = np.asarray(lm_row["landmarks"], dtype=float)
        variant = landmark_model(model, lm_row["landmark_set"])
        keys.append(
            json_sha256(
                {
                    "entry": ENTRY_FORMAT,
                    "disk": recipe,
                    "gamma": float(row.get("gamma") or 0.0),
                    "landmark_set": lm_row["landmark_set"],
                    "model": variant.hash,
                    "fit": _fields(settings),
                    "code": code,
                    "read": read,
                },
                np.ascontiguousarray(lm).tobytes(),
            )
        )
    shape = (int(item["rows"][0]["height"]), int(item["rows"][0]["width"]))
    return keys, fit_store(cache, model, settings, shape) if cache is not None else None


def _image(row: dict) -> np.ndarray:
    gamma = float(row.get("gamma") or 0.0)
    return np.asarray(read_image(row["path"], gamma=gamma or None), dtype=np.float32)


def model_file(cache, model: dict, *, synthetic) -> Path:
    """The cached model file of an experiment's ``[model]``: ``synthetic(cache, **model)``
    (:func:`shbmm.model.cached_model_path`, synthetic exemplars) or, with ``bfm`` given, a model
    of faces sampled from a Basel Face Model (:func:`shbmm.data.bfm.cached_bfm_model_path`)."""
    from shbmm.data.bfm import cached_bfm_model_path

    return (cached_bfm_model_path if "bfm" in model else synthetic)(cache, **model)


def lookup_item(
    item: dict, model, settings, options, cache, code, oracles=None
) -> tuple[list, object]:
    """An item's fit-cache keys and store: of its files' bytes (disk, :func:`disk_lookup`) or of its
    recipes (synthetic, :func:`shbmm.evaluation.fitcache.lookup`; ``oracles`` key oracle fits)."""
    if is_disk(item):
        return disk_lookup(item, model, settings, cache, code)
    return fitcache.lookup(item, model, settings, options, cache, code, oracles)


def annotate(results: dict, table, protocol, scheduler=None) -> None:
    """Add to a run's results.json document the files of a disk data set left out
    (``table.attrs["skipped"]``, first in ``skipped``, with their ``stage``), ``provenance.data``
    and ``provenance.scheduler`` (the run's ``local:N`` or address, or a client's address)."""
    files = [
        {"image": str(d["image"]), "reason": str(d["reason"]), "stage": d.get("stage", "read")}
        for d in table.attrs.get("skipped", [])
    ]
    results["skipped"] = files + results["skipped"]
    if scheduler is not None:
        results["provenance"]["scheduler"] = (
            scheduler
            if isinstance(scheduler, str)
            else str(getattr(getattr(scheduler, "scheduler", None), "address", "client"))
        )
    if protocol.data is not None:
        results["provenance"]["data"] = {
            "kind": protocol.data.kind,
            "path": str(protocol.data.path),
            "files_skipped": sum(f["stage"] == "read" for f in files),
        }


def disk_compute(item: dict, todo: list, model, settings, store, entries, clock: dict) -> dict:
    """Read the files the rows ``todo`` (``(index, row, key)``) need, fit them (``entries``:
    the runner's batch fit and de-lighting) and store their entries; index -> entry. Stage
    times (reading as ``render``, ``store``; the fit's own from ``entries``) go to ``clock``."""
    import time

    t = time.perf_counter()
    names, amb = _by_name(item), _ambient(item)
    need = sorted(
        {
            p
            for _, r, _ in todo
            for p in (
                (*r["parents"], amb["illumination"])
                if r["kind"] == "multi"
                else (r["illumination"],)
            )
        }
    )
    pixels = {n: _image(names[n]) for n in need}
    _tick(clock, "render", t, len(pixels))  # the images' stage: read from their files
    groups: dict = {}
    for i, row, key in todo:
        _, lm_row = _source(item, row)
        lm = np.asarray(lm_row["landmarks"], dtype=float)
        g = groups.setdefault((lm_row["landmark_set"], lm.tobytes()), (lm, []))
        if row["kind"] == "multi":
            img = combine(
                np.stack([pixels[p] for p in row["parents"]]),
                pixels[amb["illumination"]],
                row["weights"],
            )
        else:
            img = pixels[row["illumination"]]
        g[1].append((i, key, np.asarray(img, dtype=np.float32)))
    out = {}
    for (lm_set, _), (lm, members) in groups.items():
        variant = landmark_model(model, lm_set)
        done = entries([m[2] for m in members], lm, variant, settings, clock)
        t = time.perf_counter()
        for (i, key, _), entry in zip(members, done, strict=True):
            out[i] = entry
            if store is not None:
                store.write(key, entry)
        _tick(clock, "store", t, len(members) if store is not None else 0)
    return out
