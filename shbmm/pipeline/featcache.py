"""The feature cache: feature rows that cost more than the fit, kept between runs.

Most feature matrices are read off the fits (β, de-lit values, crops of the image) in
milliseconds; a deep descriptor costs ~100 ms an image on a CPU (:mod:`shbmm.recognize.deep`),
more than the image's fit, and a rerun would pay it again although its distances are cached.
A row is a pure function of the feature kind, the code that builds it
(:data:`FEATURE_CODE` with its imports, and the installed dlib and model versions) and the
image's fit (named by its fit-cache key, :mod:`shbmm.pipeline.fitcache`), so it is kept under
``<cache>/features/<key[:2]>/<key>.arrays`` (:class:`shbmm._util.store.EntryStore`, checked
when read) with the seconds it took, which the run reports as the row's cost either way.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

import numpy as np

from shbmm._util.provenance import code_version, json_sha256
from shbmm._util.store import EntryStore, check_arrays
from shbmm._util.validation import fail
from shbmm.data.detect import dlib_versions

__all__ = ["FEATURE_CODE", "FEATURE_FORMAT", "cached_rows", "feature_key"]

#: Layout of a feature entry; part of every key.
FEATURE_FORMAT = 1
#: The code a cached feature row is a function of, besides the fit (with its imports).
FEATURE_CODE = ("shbmm.recognize.deep",)


def feature_key(kind: str, fit_key: str) -> str:
    """SHA-256 of a feature kind, :data:`FEATURE_CODE`'s version, dlib's and its models'
    versions and the fit key of the image the row is of."""
    doc = {
        "format": FEATURE_FORMAT,
        "kind": kind,
        "code": code_version(*FEATURE_CODE),
        "versions": dlib_versions(),
        "fit": fit_key,
    }
    return json_sha256(doc)


def _store(cache, width: int) -> EntryStore:
    def check(path, arrays, skipped=frozenset()):  # always read whole
        spec = {"x": ("float32", (width,)), "seconds": ("float64", ()), "meta": ("U", ())}
        check_arrays(path, arrays, spec, no_inf=("x",))
        if arrays["seconds"] < 0:
            fail(path, "seconds", f"expected a time >= 0, got {arrays['seconds']}")

    return EntryStore(cache, "features", FEATURE_FORMAT, check)


def cached_rows(
    kind: str,
    compute: Callable[[np.ndarray], np.ndarray],
    fit_keys: Sequence[str],
    width: int,
    cache,
) -> tuple[np.ndarray, np.ndarray]:
    """The feature rows of ``kind`` for images with these fit keys, from the cache where kept,
    the others by ``compute(rows)`` (one call) and stored.

    Parameters
    ----------
    compute : callable
        ``compute(rows)`` -> ``(len(rows), width)`` feature rows of those images (indices).
    fit_keys : sequence of str
        One per image.
    width : int
        Row length.
    cache : path-like
        The cache folder.

    Returns
    -------
    x : (m, width) float32 ndarray
    seconds : (m,) ndarray
        What each row took to compute (when it was computed, for a cached one).
    """
    store = _store(cache, width)
    keys = [feature_key(kind, k) for k in fit_keys]
    x = np.empty((len(keys), width), np.float32)
    seconds = np.zeros(len(keys))
    todo = []
    for i, key in enumerate(keys):
        got, _ = store.read(key, remove=True)  # a damaged entry: computed again
        if got is None:
            todo.append(i)
        else:
            x[i], seconds[i] = got["x"], float(got["seconds"])
    if todo:
        t = time.perf_counter()
        x[todo] = compute(np.asarray(todo))
        seconds[todo] = (time.perf_counter() - t) / len(todo)
        with store.lock([keys[i] for i in todo]):
            for i in todo:
                store.write(keys[i], {"x": x[i], "seconds": np.float64(seconds[i])})
    return x, seconds
