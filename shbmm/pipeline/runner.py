"""The runner: an image table's images fitted (cached, in parallel) and featurised.

An image table is grouped into work items, one (subject, pose) each
(:func:`shbmm.pipeline.items.work_items`); an item's images come from one backend, chosen by
where they come from (:func:`backend_for`): rendered by the scene
(:class:`~shbmm.pipeline.synthetic.SyntheticImages`), fitted with part of the truth
(:class:`~shbmm.pipeline.oracle.OracleImages`) or read from files
(:class:`~shbmm.pipeline.disk.DiskImages`). Every backend has two methods: ``keys`` (the item's
fit-cache keys and store) and ``compute`` (the entries not cached, fitted and stored).

**Fit cache** (``<cache>/fits/<key[:2]>/<key>.arrays``). A fit's key covers everything its
entry depends on (:mod:`shbmm.pipeline.fitcache`): a warm run renders nothing, and a change of
the code that makes an entry refits. An entry (:mod:`shbmm.pipeline.entries`) is checked
whenever read, and a damaged one is reported once (``shbmm.cache`` logger,
``provenance.cache_repaired``), removed and refitted. An item's fits are computed under a lock,
so concurrent runs compute each fit once.

Each image's noise is seeded from its names, so the features, and every number computed from
them, are identical for any number of joblib ``workers``.
"""

from __future__ import annotations

import contextlib
import logging
import os
import time
from pathlib import Path

import pandas as pd

from shbmm._util.io import tune_worker
from shbmm._util.store import EntryStore
from shbmm.fitting.fit import FitSettings
from shbmm.pipeline import cluster, fitcache
from shbmm.pipeline.disk import DiskImages
from shbmm.pipeline.featuretable import FeatureRows, Features
from shbmm.pipeline.items import WorkItem, work_items
from shbmm.pipeline.models import shared_model
from shbmm.pipeline.oracle import OracleImages
from shbmm.pipeline.stages import StageClock, peak_rss_mb
from shbmm.pipeline.synthetic import SyntheticImages
from shbmm.scene.render import RenderOptions

__all__ = ["backend_for", "compute_features"]

_LOG = logging.getLogger("shbmm.cache")


def backend_for(item: WorkItem, settings: FitSettings, options: RenderOptions, oracles=None):
    """The backend of a work item's images: files on disk, oracle fits (``oracles`` active) or
    synthetic renders."""
    if item.on_disk:
        return DiskImages(settings)
    if oracles is not None and oracles.active:
        return OracleImages(settings, options, oracles)
    return SyntheticImages(settings, options)


def _work(item: WorkItem, model_path: str, backend, cache, code: dict, have=()):
    """Features of the images of one (subject, pose) but rows ``have`` (read already): from the
    cache, else computed by ``backend``, under the item's lock.

    Returns
    -------
    (list of (image_id, entry, cached, key), list of str, dict)
        In the item's row order; the problems of the damaged entries that were replaced; the
        worker's stage clock (seconds and counts per stage, peak memory).
    """
    from threadpoolctl import threadpool_limits

    tune_worker()  # fast first touches, freed pages reused, no restart for holding the model
    clock: dict = {"seconds": {}, "counts": {}}
    with threadpool_limits(1):  # workers already use the cores: no BLAS threads on top
        model = shared_model(model_path)
        rows = item.rows
        keys, store = backend.keys(item, model, cache, code)
        found, repaired, computed, todo = {}, [], {}, []
        with store.lock(keys) if store is not None else contextlib.nullcontext():
            for i in (i for i in range(len(rows)) if i not in have):
                entry, problem = store.read(keys[i], remove=True) if store else (None, None)
                repaired += [problem] if problem else []
                if entry is not None:  # written meanwhile by a concurrent run
                    found[i] = entry
                else:
                    todo.append((i, rows[i], keys[i]))
            if todo:
                computed = backend.compute(item, todo, model, store, clock)
        clock["peak_mb"] = peak_rss_mb()
        return (
            [
                (rows[i]["image_id"], computed.get(i, found.get(i)), i not in computed, keys[i])
                for i in range(len(rows))
                if i not in have
            ],
            repaired,
            clock,
        )


def compute_features(
    table: pd.DataFrame,
    model_path: str | os.PathLike,
    *,
    settings: FitSettings | None = None,
    options: RenderOptions | None = None,
    cache: str | os.PathLike | None = None,
    workers: int = 1,
    progress=None,
    clock: StageClock | None = None,
    scheduler=None,
    oracles=None,
    skip=(),
) -> Features:
    """Render (or read), fit and featurise every image of an image table.

    Parameters
    ----------
    table : pandas.DataFrame
        From :func:`shbmm.experiment.splitting.image_table` (columns image_id, seed, pose, rig,
        kind, illumination, and parents/weights for multi-light rows).
    model_path : path-like
        The model file (workers load it themselves).
    settings, options : FitSettings, RenderOptions
    cache : path-like, optional
        Fit cache folder (none: nothing is read or stored).
    workers : int
        joblib processes (1 runs in this process).
    progress : callable, optional
        Called with the number of images done.
    clock : StageClock, optional
        Gets the time of each stage (:mod:`shbmm.pipeline.stages`).
    scheduler : str or distributed.Client, optional
        Run the items not cached on a Dask cluster (:mod:`shbmm.pipeline.cluster`).
    oracles : shbmm.fitting.oracle.Oracles, optional
        Fit with these stages given the truth (:mod:`shbmm.pipeline.oracle`).
    skip : iterable of str
        Large entry arrays (:data:`~shbmm.pipeline.featuretable.LARGE`) no recognizer of the
        run needs (:func:`shbmm.pipeline.recognition.unused_arrays`): not read from the cache, not
        kept; their Features fields are None.
    """
    clock = clock if clock is not None else StageClock()
    settings = settings or FitSettings()
    options = options or RenderOptions()
    cache_dir = Path(cache) if cache is not None else None
    if cache_dir is not None:
        # temporary files of killed runs
        EntryStore(cache_dir, "fits", fitcache.ENTRY_FORMAT).clean()
    items, code = work_items(table), fitcache.code_versions()
    model = shared_model(str(model_path))
    rows = FeatureRows(list(table["image_id"]), cache_dir, skip)
    repaired, pending = [], []
    with clock.stage("cache reads"):
        for it in items:  # read here what is cached: a warm run starts no worker, waits for none
            keys, store = backend_for(it, settings, options, oracles).keys(
                it, model, cache_dir, code
            )
            have = {
                i: e
                for i, k in enumerate(keys)
                if store and (e := store.read(k, skip=skip)[0]) is not None
            }
            for i, e in have.items():
                rows.put(it.rows[i]["image_id"], e, True, keys[i])
            if len(have) < len(keys):
                pending.append((it, tuple(have)))
        clock.counts["cache reads"] = rows.done
    if progress is not None and rows.done:
        progress(rows.done)
    jobs = [
        (it, str(model_path), backend_for(it, settings, options, oracles), cache_dir, code, have)
        for it, have in pending
    ]
    chunks = cluster.run_items(
        _work, jobs, workers=workers, scheduler=scheduler
    )  # here, on joblib processes or on Dask
    t = time.perf_counter()
    for chunk, problems, worker in chunks:
        for image_id, entry, cached, key in chunk:
            rows.put(image_id, entry, cached, key)
        for problem in problems:  # reported here, once, also for entries read by workers
            _LOG.warning("shbmm: cache: %s; removed and refitted", problem)
        repaired += problems
        clock.merge(worker)
        if progress is not None:
            progress(rows.done)
    clock.parallel_wall += time.perf_counter() - t if pending else 0.0
    with clock.stage("features", len(rows.ids)):
        return rows.features(repaired)
