"""Experiment runner: images → fits (cached) → features, in parallel, and whole experiments.

One work item is one (subject, pose) of a protocol's image table: the single-light images it
needs are rendered (one raster, many shadings), its multi-light images composed from them (ambient
counted once), every image fitted and its recognition features computed.

**Fit cache** (``<cache>/fits/<key[:2]>/<key>.arrays``). A synthetic image is named by its recipe
(rig, subject seed, pose, illumination or multi-light parents and weights, render options, mesh
resolution), and a fit's key is the SHA-256 of the recipe, the model hash, the fit settings and
the version of every stage of :data:`CODE` (rendering, fit, de-lighting, features): a warm run
renders nothing, and a change of that code refits. An entry holds β, α, ℓ, the de-lit vertices,
the image (for raw-pixel recognizers), the image value and inlier flag at each vertex (for the
harmonic-subspace recognizer), the three alignment anchors (for 2-D baselines), the convergence
flag and reason, the fit time and its key, with their CRC-32
(:class:`shbmm._util.store.EntryStore`); it is checked whenever read, and a damaged one is reported
once (``shbmm.cache`` logger, ``provenance.cache_repaired``), removed and refitted. An item's
fits are computed under a lock, so concurrent runs compute each fit once.

Each image's noise is seeded from its names, so the features, and every number computed from
them, are identical for any number of joblib ``workers``. :func:`run_experiment` runs an
experiment file end to end: model, features, per-probe results, the reports, results.json last.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import platform
import time
from functools import lru_cache, partial
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from shbmm import __version__
from shbmm._util.io import atomic_write, check_output, tune_worker
from shbmm._util.provenance import cache_root, git_revision, machine
from shbmm._util.store import EntryStore
from shbmm._util.validation import check_int, check_name
from shbmm.data.multilight import combine
from shbmm.data.synthetic import detected_landmarks, render_subject
from shbmm.evaluation import cluster, diskrun, fitcache
from shbmm.evaluation.featuretable import FeatureRows, Features
from shbmm.evaluation.oraclefit import oracle_compute
from shbmm.evaluation.protocol import protocol_rig
from shbmm.evaluation.results import recognise, unused_arrays
from shbmm.evaluation.scores import ScoreBlocks, keep_scores
from shbmm.evaluation.splitting import image_table, splits
from shbmm.evaluation.stages import StageClock, peak_rss_mb
from shbmm.evaluation.stages import tick as _tick  # the name _entries and _compute call
from shbmm.evaluation.summary import summarise
from shbmm.evaluation.world import fit_world, select_features, world_summary, world_table
from shbmm.fitting.anchors import anchor_points
from shbmm.fitting.fit import FitSettings, fit_images
from shbmm.fitting.lighting import delight, vertex_terms_batch
from shbmm.model import cached_model_path, load_model
from shbmm.recognize.baselines import crop_provenance
from shbmm.scene.render import RenderOptions
from shbmm.scene.rigs import get_rig

if TYPE_CHECKING:
    from shbmm.evaluation.experiment import Experiment

__all__ = ["compute_features", "run_experiment", "work_items"]

_LOG = logging.getLogger("shbmm.cache")


@lru_cache(maxsize=2)
def _model(path: str):
    return load_model(path)


def _entries(images, landmarks, model, settings, clock: dict) -> list[dict]:
    """Fit the images of one (subject, pose) together (:func:`shbmm.fitting.fit.fit_images`,
    one pose fit and one sampled basis for all) and de-light them; the arrays of their cache
    entries (without ``meta``), ``seconds`` being the batch's fit time per image. The fit and
    de-lighting times are added to ``clock`` (:func:`_tick`).

    A fit whose β, α or ℓ is not finite is stored as failed (zeros, de-lit NaN, ``converged``
    False), as the fit stores its own failures.
    """
    t = time.perf_counter()
    fits = fit_images(images, landmarks, model, settings=settings, conditions=False)  # not kept
    seconds = (time.perf_counter() - t) / max(len(images), 1)
    _tick(clock, "fit", t, len(images))
    t = time.perf_counter()
    out = _fill(fits, images, model, seconds)
    _tick(clock, "de-light", t, len(out))
    return out


def _fill(fits, images, model, seconds: float, terms=None) -> list[dict]:
    """The cache entries (without ``meta``) of fitted images, de-lit; ``terms(fits)`` gives
    the usable fits' vertex terms (default :func:`~shbmm.fitting.lighting.vertex_terms_batch`,
    one product over the basis for all; the oracle fit's own basis passes its own)."""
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
                "samples": _vertex_values(
                    fit.samples if ok else None, model.n_vertices, np.float32
                ),
                "inliers": _vertex_values(fit.inliers if ok else None, model.n_vertices, np.bool_),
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


def _vertex_values(values, n: int, dtype) -> np.ndarray:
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


def _compose(row: dict, by_name: dict, ambient: str) -> np.ndarray:
    """The float32 image of a table row from the renders of its item (multi-light: ambient plus
    the weighted flashes)."""
    if row["kind"] == "multi":
        singles = np.stack([by_name[p].image for p in row["parents"]])
        img = combine(singles, by_name[ambient].image, row["weights"])
    else:
        img = by_name[row["illumination"]].image
    return np.asarray(img, dtype=np.float32)


def _compute(item, todo, model, settings, options, rig, store, clock) -> dict:
    """Render what the rows ``todo`` (``(index, row, key)``) need, one raster for all, fit them
    together and store their entries; returns index -> entry. Stage times go to ``clock``."""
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
        item["seed"],
        rig,
        item["pose"],
        names,
        options=options,
        resolution=options.mesh or model.resolution,
    )  # the scene's mesh
    by_name = dict(zip(names, renders, strict=True))
    landmarks = detected_landmarks(
        renders[0].landmarks, options, rig.name, item["seed"], item["pose"]
    )  # the same under every light
    images = [_compose(row, by_name, rig.ambient) for _, row, _ in todo]
    _tick(clock, "render", t, len(images))
    entries = _entries(images, landmarks, model, settings, clock)
    t = time.perf_counter()
    out = {}
    for (i, _, key), entry in zip(todo, entries, strict=True):
        out[i] = entry
        if store is not None:
            store.write(key, entry)
    _tick(clock, "store", t, len(out) if store is not None else 0)
    return out


def _work(
    item: dict,
    model_path: str,
    settings: FitSettings,
    options: RenderOptions,
    cache,
    code: dict,
    have=(),
    oracles=None,
):
    """Features of the images of one (subject, pose) but rows ``have`` (read already): from the
    cache, else rendered and fitted (with ``oracles``: the oracle fit), under the item's lock.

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
        model = _model(model_path)
        rows, disk = item["rows"], diskrun.is_disk(item)
        rig = None if disk else options.sized(get_rig(item["rig"]))  # [render] image_size
        keys, store = diskrun.lookup_item(item, model, settings, options, cache, code, oracles)
        found, repaired, computed, todo = {}, [], {}, []
        with store.lock(keys) if store is not None else contextlib.nullcontext():
            for i in (i for i in range(len(rows)) if i not in have):
                entry, problem = store.read(keys[i], remove=True) if store else (None, None)
                repaired += [problem] if problem else []
                if entry is not None:  # written meanwhile by a concurrent run
                    found[i] = entry
                else:
                    todo.append((i, rows[i], keys[i]))
            if todo and disk:  # images read from their files here, in the worker
                computed = diskrun.disk_compute(item, todo, model, settings, store, _entries, clock)
            elif todo and oracles is not None and oracles.active:
                computed = oracle_compute(
                    item,
                    todo,
                    model,
                    settings,
                    options,
                    oracles,
                    rig,
                    store,
                    clock,
                    compose=_compose,
                    fill=_fill,
                )
            elif todo:
                computed = _compute(item, todo, model, settings, options, rig, store, clock)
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


def work_items(table: pd.DataFrame) -> list[dict]:
    """Group an image table into (subject, pose) work items, in a fixed order."""
    items = []
    for (seed, pose), grp in table.groupby(["seed", "pose"], sort=True):
        rows = grp.to_dict("records")
        singles = sorted({p for r in rows for p in r.get("parents", (r["illumination"],))})
        items.append(
            {
                "seed": int(seed),
                "pose": str(pose),
                "rig": str(grp["rig"].iloc[0]),
                "singles": singles,
                "rows": rows,
            }
        )
    return items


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
        From :func:`shbmm.evaluation.splitting.image_table` (columns image_id, seed, pose, rig,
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
        Gets the time of each stage (:mod:`shbmm.evaluation.stages`).
    scheduler : str or distributed.Client, optional
        Run the items not cached on a Dask cluster (:mod:`shbmm.evaluation.cluster`).
    oracles : shbmm.fitting.oracle.Oracles, optional
        Fit with these stages given the truth (:mod:`shbmm.evaluation.oraclefit`).
    skip : iterable of str
        Large entry arrays (:data:`~shbmm.evaluation.featuretable.LARGE`) no recognizer of the
        run needs (:func:`shbmm.evaluation.results.unused_arrays`): not read from the cache, not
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
    model = _model(str(model_path))
    rows = FeatureRows(list(table["image_id"]), cache_dir, skip)
    repaired, pending = [], []
    with clock.stage("cache reads"):
        for it in items:  # read here what is cached: a warm run starts no worker, waits for none
            keys, store = diskrun.lookup_item(
                it, model, settings, options, cache_dir, code, oracles
            )
            have = {
                i: e
                for i, k in enumerate(keys)
                if store and (e := store.read(k, skip=skip)[0]) is not None
            }
            for i, e in have.items():
                rows.put(it["rows"][i]["image_id"], e, True, keys[i])
            if len(have) < len(keys):
                pending.append((it, tuple(have)))
        clock.counts["cache reads"] = rows.done
    if progress is not None and rows.done:
        progress(rows.done)
    args = (str(model_path), settings, options, cache_dir, code)
    jobs = [(it, *args, have, oracles) for it, have in pending]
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


def _provenance(
    exp: Experiment, model, feats: Features, workers: int, seconds: dict, repaired: int
) -> dict:
    """The ``provenance`` of results.json: versions, hashes, seeds, machine, counts, times."""
    protocol = exp.protocol
    return {
        "shbmm": __version__,
        "git": git_revision(),
        "config_sha256": exp.sha256,
        "protocol_sha256": protocol.sha256,
        "model_sha256": model.hash,
        "experiment_file": str(exp.path),
        "seeds": {
            "bootstrap": exp.report["seed"],
            "subjects": list(protocol.subjects),
            "multilight": protocol.multilight.seed if protocol.multilight else None,
            "gallery": protocol.gallery_seed,
        },
        "machine": machine(),
        "python": platform.python_version(),
        "workers": workers,
        "images": len(feats.image_ids),
        "fits_cached": int(feats.cached.sum()),
        "cache_repaired": repaired,
        "code_sha256": fitcache.code_versions(),
        "seconds": seconds,
        **({"oracle": exp.oracle.document()} if exp.oracle.active else {}),
    }


def _auto_note(choice) -> str:
    from shbmm.evaluation.modelorder_report import auto_note

    return "" if choice is None else auto_note(choice)


def run_experiment(
    exp: Experiment,
    out: str | os.PathLike,
    *,
    cache: str | os.PathLike | None = None,
    workers: int | None = None,
    progress=None,
    clock: StageClock | None = None,
    scheduler=None,
) -> dict:
    """Run an experiment end to end and write its results under ``out``.

    Builds or loads the model (cached), renders and fits every image of the protocol (fits
    cached, :func:`compute_features`), recognises every split's probes with every recognizer
    (:func:`shbmm.evaluation.results.recognise`), and writes ``per_probe.csv``, the tables and
    figures of :mod:`shbmm.evaluation.report` and, last, ``results.json`` (schema 1,
    ``results.schema.json``), so a folder with a results.json holds a finished run. ``out`` and
    the cache must be folders (or not exist yet); that is checked before any work.

    Parameters
    ----------
    exp : Experiment
        From :func:`shbmm.evaluation.experiment.load_experiment` (validated there).
    out : path-like
        Output folder.
    cache : path-like, optional
        Cache folder (:func:`shbmm._util.provenance.cache_root`).
    workers : int, optional
        Overrides ``exp.workers``.
    progress : callable, optional
        ``progress(n_images)`` returns the callable that :func:`compute_features` reports to.
    clock : StageClock, optional
        Gets each stage's time (:mod:`shbmm.evaluation.stages`); also kept in results.json as
        ``provenance.stages``.
    scheduler : str or distributed.Client, optional
        As for :func:`compute_features`.

    Returns
    -------
    dict
        The results.json document.
    """
    from shbmm.evaluation.report import start_figure_worker, write_tables

    workers = check_int(None, "workers", workers, low=1, none=True)
    cluster.check_scheduler(scheduler)  # before any work
    out = check_output(out, key="out")
    fit_cache = check_output(cache_root(cache), key="cache")
    check_name(None, "name", exp.name)  # the stem of the report files
    t0 = time.perf_counter()
    if (workers or exp.workers) > 1:  # its start-up beside the run's: warm at report time
        start_figure_worker()
    choice = None
    if exp.auto is not None:  # [model] auto: chosen first, on the sweep's held-out subjects
        from shbmm.evaluation.modelorder import resolve_auto

        exp, choice = resolve_auto(exp, cache=fit_cache, workers=workers, progress=progress)
    protocol = exp.protocol
    table = image_table(protocol)
    world = world_table(protocol)  # fitted with the test images, never gallery or probe
    everything = table if world is None else pd.concat([table, world], ignore_index=True)
    repairs: list = []
    count = lambda record: repairs.append(record) or True  # noqa: E731
    _LOG.addFilter(count)  # every repair this run reports (model and fits)
    clock = clock if clock is not None else StageClock()
    try:
        n_workers = workers or exp.workers
        with clock.stage("model", 1):  # a new model's exemplar faces made on the run's workers
            build = partial(cached_model_path, workers=n_workers if scheduler is None else 1)
            model_path = diskrun.model_file(fit_cache, exp.model, synthetic=build)
            model = _model(str(model_path))  # checked here, and shared with compute_features
        report = progress(len(everything)) if progress else None
        feats = compute_features(
            everything,
            model_path,
            settings=exp.fit,
            options=exp.render,
            cache=fit_cache,
            workers=n_workers,
            clock=clock,
            progress=report,
            scheduler=scheduler,
            oracles=exp.oracle,
            skip=unused_arrays(exp.recognizers),
        )
    finally:
        _LOG.removeFilter(count)
    t_fit = time.perf_counter() - t0
    blocks = ScoreBlocks(fit_cache / "scratch")  # kept scores: in files past 256 MB
    with clock.stage("distances", len(exp.recognizers)):
        learned = fit_world(exp.recognizers, world, feats, model, poses=protocol.gallery_poses)
        test_feats = select_features(feats, list(table["image_id"])) if world is not None else feats
        per_probe = recognise(
            exp,
            splits(protocol, table),
            table,
            test_feats,
            model,
            cache=fit_cache,
            scores=blocks,
            learned=learned,
        )
    with clock.stage("metrics"):
        results = summarise(exp, protocol, per_probe, test_feats)
        keep_scores(results, blocks, table, per_probe, protocol, out)  # scores.npz, verification
        clock.counts["metrics"] = sum(len(r["cells"]) for r in results["recognizers"].values())
    seconds = {"images_and_fits": t_fit, "total": time.perf_counter() - t0}
    results["provenance"] = _provenance(exp, model, feats, n_workers, seconds, len(repairs))
    diskrun.annotate(results, table, protocol, scheduler)  # files left out, the scheduler
    if world is not None:
        results["provenance"]["world"] = world_summary(protocol, world, feats, learned)
    if choice is not None:
        results["provenance"]["model_choice"] = choice
    if (crop := crop_provenance(exp.recognizers)) is not None:  # the 2-D baselines' crops
        results["provenance"]["crop"] = crop
    # results.json marks a finished run: an old one goes first, the new one is written last
    (out / "results.json").unlink(missing_ok=True)
    with clock.stage("report"):
        atomic_write(out / "per_probe.csv", per_probe.to_csv(index=False))
        files = write_tables(
            results,
            per_probe,
            out,
            stem=exp.name,
            paper=exp.report["paper"],
            cmc_rank=exp.report["cmc_rank"],
            bootstrap=exp.report["bootstrap"],
            notes=_auto_note(choice),
            workers=1 if n_workers == 1 else None,
            order=list(protocol_rig(protocol).illuminations),
        )
        if world is not None:  # who the learned recognizers learned on (Bob's train_world)
            cols = [
                c
                for c in ("image_id", "subject", "pose", "illumination", "kind", "subset")
                if c in world
            ]
            atomic_write(out / "world.csv", world[cols].to_csv(index=False))
        clock.counts["report"] = 2 + len(files)  # per_probe.csv, results.json and the tables
    seconds["total"] = time.perf_counter() - t0
    results["provenance"]["stages"] = clock.document()
    atomic_write(out / "results.json", json.dumps(results, indent=1, sort_keys=False))
    return results
