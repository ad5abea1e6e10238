"""The distance cache: a recognizer's probe × gallery distances, kept between runs.

Distances are a pure function of the recognizer (preset, metric and parameters), the code
that builds features and compares them (:data:`DISTANCE_CODE`), and the features of the images,
named by their fit-cache keys (:mod:`shbmm.pipeline.fitcache`: recipe, model, settings, code).
So a rerun that changes only one recognizer recomputes only that recognizer's distances; a change
of an image, the model, the settings or the feature code changes the key. Entries live in
``<cache>/distances/<key[:2]>/<key>.arrays`` (:class:`shbmm._util.store.EntryStore`), checked
whenever read like fits: a damaged one is reported (``shbmm.cache`` logger), removed and
recomputed.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np

from shbmm._util.provenance import code_version, json_sha256
from shbmm._util.store import EntryStore, check_arrays
from shbmm._util.validation import fail

__all__ = ["DISTANCE_CODE", "DISTANCE_FORMAT", "cached_distances", "distance_key"]

#: Layout of a distance entry; part of every key.
DISTANCE_FORMAT = 1

#: The code distances are a function of, besides the features: the module that turns fits into
#: feature matrices and compares them, and the world set's learning, each with every shbmm
#: module it imports (:func:`shbmm._util.provenance.code_version`): every feature builder,
#: metric, recognizer and 2-D baseline of :mod:`shbmm.recognize` is among them, so an edit to
#: any of them is a new key.
DISTANCE_CODE = ("shbmm.pipeline.recognition", "shbmm.pipeline.world")

_LOG = logging.getLogger("shbmm.cache")


def distance_key(name: str, params: dict, probe_keys, gallery_keys) -> str:
    """SHA-256 of a recognizer (``"<preset>/<metric>"`` and its parameters), :data:`DISTANCE_CODE`'s
    version and the fit keys of its probes and gallery images, in order.

    Parameters
    ----------
    name : str
    params : dict
        JSON-able recognizer parameters (arrays as lists).
    probe_keys, gallery_keys : sequence of str
        Fit-cache keys of the probe rows / gallery columns.
    """
    doc = {
        "format": DISTANCE_FORMAT,
        "recognizer": name,
        "params": params,
        "code": code_version(*DISTANCE_CODE),
    }
    return json_sha256(doc, "\0".join(probe_keys).encode(), b"\1", "\0".join(gallery_keys).encode())


def _store(cache: Path, shape: tuple) -> EntryStore:
    def check(path, arrays, skipped=frozenset()):  # always read whole
        check_arrays(
            path,
            arrays,
            {"dist": ("float64", shape), "seconds": ("float64", ()), "meta": ("U", ())},
            no_inf=("dist",),
        )
        if arrays["seconds"] < 0:
            fail(path, "seconds", f"expected a time >= 0, got {arrays['seconds']}")

    return EntryStore(cache, "distances", DISTANCE_FORMAT, check)


def cached_distances(compute, key: str, shape: tuple, cache) -> tuple[np.ndarray, float, bool]:
    """The distances of ``key`` from the cache, else ``compute()`` them and store them.

    Parameters
    ----------
    compute : callable
        ``compute()`` -> (p, g) float64 distances (NaN allowed, no infinity).
    key : str
        From :func:`distance_key`.
    shape : (int, int)
        (p, g), checked on read.
    cache : path-like or None
        Cache folder; None computes without storing.

    Returns
    -------
    (dist, seconds, cached)
        ``seconds`` is the time the computation took when it was made.
    """
    store = _store(Path(cache), tuple(shape)) if cache is not None else None
    if store is not None:
        entry, problem = store.read(key, remove=True)
        if problem:
            _LOG.warning("shbmm: cache: %s; removed and recomputed", problem)
        if entry is not None:
            return entry["dist"], float(entry["seconds"]), True
    t = time.perf_counter()
    dist = np.asarray(compute(), dtype=np.float64)
    seconds = time.perf_counter() - t
    if store is not None:
        with store.lock([key]):
            store.write(key, {"dist": dist, "seconds": np.float64(seconds)})
    return dist, seconds, False
