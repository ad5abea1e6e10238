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
:data:`shbmm.pipeline.fitcache.CODE` plus this module's reading code: a renamed or moved file
keeps its fits, an edited one is refitted.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from shbmm._util.provenance import code_version, json_sha256
from shbmm.data.ibug import landmark_model
from shbmm.data.images import read_image
from shbmm.data.multilight import combine
from shbmm.fitting.settings import FitSettings
from shbmm.pipeline.entries import fit_entries, store_entries
from shbmm.pipeline.fitcache import ENTRY_FORMAT, fit_store, settings_fields
from shbmm.pipeline.items import WorkItem, lights_needed
from shbmm.pipeline.stages import tick

__all__ = ["DiskImages", "disk_compute", "disk_lookup", "read_version"]


def read_version() -> str:
    """SHA-256 of the code that reads and composes disk images (this module and its imports)."""
    return code_version("shbmm.pipeline.disk", "shbmm.data.images", "shbmm.data.multilight")


def _by_name(item: WorkItem) -> dict:
    return {r["illumination"]: r for r in item.rows if r["kind"] != "multi"}


def _ambient(item: WorkItem) -> dict | None:
    return next((r for r in item.rows if r["kind"] == "ambient"), None)


def _source(item: WorkItem, row: dict) -> tuple[dict, dict]:
    """``(recipe, landmark row)`` of a row: its file hash, or its parents' and ambient's."""
    if row["kind"] != "multi":
        return {"sha256": row["sha256"]}, row
    names, amb = _by_name(item), _ambient(item)
    return {
        "parents": [names[p]["sha256"] for p in row["parents"]],
        "ambient": amb["sha256"],
        "weights": [float(w) for w in row["weights"]],
    }, amb


def disk_lookup(item: WorkItem, model, settings, cache, code) -> tuple[list, object]:
    """The fit-cache keys of an item's rows and its store (None without a cache)."""
    read = read_version()
    keys = []
    for row in item.rows:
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
                    "fit": settings_fields(settings),
                    "code": code,
                    "read": read,
                },
                np.ascontiguousarray(lm).tobytes(),
            )
        )
    shape = (int(item.rows[0]["height"]), int(item.rows[0]["width"]))
    return keys, fit_store(cache, model, settings, shape) if cache is not None else None


def _image(row: dict) -> np.ndarray:
    gamma = float(row.get("gamma") or 0.0)
    return np.asarray(read_image(row["path"], gamma=gamma or None), dtype=np.float32)


def disk_compute(item: WorkItem, todo: list, model, settings, store, clock: dict) -> dict:
    """Read the files the rows ``todo`` (``(index, row, key)``) need, fit them
    (:func:`shbmm.pipeline.entries.fit_entries`) and store their entries; index -> entry. Stage
    times (reading as ``render``, ``store``; the fit's own from ``entries``) go to ``clock``."""
    t = time.perf_counter()
    names, amb = _by_name(item), _ambient(item)
    need = lights_needed([r for _, r, _ in todo], amb["illumination"] if amb else None)
    pixels = {n: _image(names[n]) for n in need}
    tick(clock, "render", t, len(pixels))  # the images' stage: read from their files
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
        done = fit_entries([m[2] for m in members], lm, variant, settings, clock)
        out |= store_entries([(i, None, key) for i, key, _ in members], done, store, clock)
    return out


@dataclasses.dataclass(frozen=True)
class DiskImages:
    """Images read from their files and fitted with ``settings``; the interface of
    :class:`shbmm.pipeline.synthetic.SyntheticImages`."""

    settings: FitSettings

    def keys(self, item: WorkItem, model, cache, code: dict):
        """The fit-cache keys of an item's rows (of the files' bytes) and its store (None
        without a cache)."""
        return disk_lookup(item, model, self.settings, cache, code)

    def compute(self, item: WorkItem, todo, model, store, clock: dict) -> dict:
        """Index -> entry of the rows ``todo`` (``(index, row, key)``), stored in ``store``."""
        return disk_compute(item, todo, model, self.settings, store, clock)
