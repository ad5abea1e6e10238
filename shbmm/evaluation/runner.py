"""Experiment runner: images → fits (cached) → features, in parallel, and whole experiments.

One work item is one (subject, pose) of a protocol's image table: its single-light images are
rendered (one raster, many shadings), its multi-light images composed from them (ambient counted
once), every image fitted and its recognition features computed. A fit is a pure function of
(image bytes, landmarks, model hash, fit settings) and is cached under the SHA-256 of those
(``<cache>/fits/<key[:2]>/<key>.npz``, written atomically), so a rerun that changes only a
recognizer or a distance metric refits nothing, and an interrupted run resumes.

Work items run under joblib (``workers``); each image's noise is seeded from its names, so the
features, and every number computed from them, are identical for any number of workers.
:func:`run_experiment` runs an experiment file end to end: model, features, per-probe results
(:mod:`shbmm.evaluation.results`), results.json and the reports.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import platform
import time
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from shbmm import __version__
from shbmm._util.io import atomic_write
from shbmm._util.provenance import cache_root, git_revision, machine
from shbmm._util.validation import check_int
from shbmm.data.multilight import combine
from shbmm.data.synthetic import render_subject
from shbmm.evaluation.results import recognise, summarise
from shbmm.evaluation.splitting import image_table, splits
from shbmm.fitting.fit import FitSettings, fit_image, prepare_sampling
from shbmm.fitting.lighting import delight
from shbmm.model import cached_model_path, load_model
from shbmm.scene.render import RenderOptions
from shbmm.scene.rigs import get_rig

if TYPE_CHECKING:
    from shbmm.evaluation.experiment import Experiment

__all__ = ["Features", "compute_features", "fit_key", "run_experiment", "work_items"]


@dataclasses.dataclass
class Features:
    """Recognition features of every image of a table, row-aligned with ``image_ids``.

    Attributes
    ----------
    image_ids : list of str
    beta, alpha : (m, kb), (m, ks) ndarray
    delit : (m, n) float32 ndarray
        De-lit value (Eq. 13) per model vertex, NaN where the vertex was not seen.
    raw : (m, H*W) float32 ndarray
        The image itself (for raw-pixel baselines).
    converged : (m,) bool ndarray
    reasons : list of str
    fit_seconds : (m,) ndarray
        Time the fit took when it was computed (also for fits now read from the cache).
    cached : (m,) bool ndarray
    """

    image_ids: list[str]
    beta: np.ndarray
    alpha: np.ndarray
    delit: np.ndarray
    raw: np.ndarray
    converged: np.ndarray
    reasons: list[str]
    fit_seconds: np.ndarray
    cached: np.ndarray

    def index(self) -> dict[str, int]:
        """image_id -> row."""
        return {k: i for i, k in enumerate(self.image_ids)}


def fit_key(
    image: np.ndarray, landmarks: np.ndarray, model_hash: str, settings: FitSettings
) -> str:
    """The cache key of a fit: SHA-256 of everything the fit depends on."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(image, dtype=np.float32).tobytes())
    h.update(np.ascontiguousarray(landmarks, dtype=np.float64).tobytes())
    h.update(model_hash.encode())
    h.update(json.dumps(dataclasses.asdict(settings), sort_keys=True).encode())
    return h.hexdigest()


@lru_cache(maxsize=2)
def _model(path: str):
    return load_model(path)


def _fit_features(image, landmarks, model, settings, cache: Path | None, sampling=None):
    """Fit one image (or load the cached fit); returns a dict of its features.

    ``sampling`` is a callable giving the :class:`shbmm.fitting.fit.Sampling` these landmarks share
    (prepared only when a fit is actually run).
    """
    key = fit_key(image, landmarks, model.hash, settings)
    path = cache / "fits" / key[:2] / f"{key}.npz" if cache is not None else None
    if path is not None and path.is_file():
        try:
            with np.load(path, allow_pickle=False) as z:
                return {k: z[k] for k in z.files} | {"cached": True}
        except (OSError, ValueError):
            path.unlink(missing_ok=True)  # a damaged entry is refitted
    t = time.perf_counter()
    shared = sampling() if sampling is not None else None
    fit = fit_image(image, landmarks, model, settings=settings, sampling=shared)
    seconds = time.perf_counter() - t
    ok = fit.pose is not None and np.isfinite(fit.residual_rms)
    n = model.n_vertices
    out = {
        "beta": fit.beta.astype(np.float32),
        "alpha": np.asarray(fit.alpha, dtype=np.float32),
        "delit": (delight(fit, model) if ok else np.full(n, np.nan)).astype(np.float32),
        "converged": np.bool_(fit.converged),
        "reason": np.array(fit.reason),
        "seconds": np.float64(seconds),
    }
    if path is not None:
        atomic_write(path, lambda fh: np.savez(fh, **out))
    return out | {"cached": False}


def _work(item: dict, model_path: str, settings: FitSettings, options: RenderOptions, cache):
    """Render, fit and featurise the images of one (subject, pose)."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1):  # workers already use the cores: no BLAS threads on top
        model = _model(model_path)
        rig = get_rig(item["rig"])
        seed, pose = item["seed"], item["pose"]
        names = sorted(set(item["singles"]) | {rig.ambient})
        renders = render_subject(
            seed, rig, pose, names, options=options, resolution=model.resolution
        )
        by_name = dict(zip(names, renders, strict=True))
        landmarks = renders[0].landmarks
        shared: list = []  # one pose fit and one visibility raster for all images of the item

        def sampling():
            if not shared:
                shared.append(prepare_sampling(landmarks, model, renders[0].image.shape,
                                               settings=settings))  # fmt: skip
            return shared[0]

        out = []
        for row in item["rows"]:
            if row["kind"] == "multi":
                singles = np.stack([by_name[p].image for p in row["parents"]])
                img = combine(singles, by_name[rig.ambient].image, row["weights"])
            else:
                img = by_name[row["illumination"]].image
            img = np.asarray(img, dtype=np.float32)
            feats = _fit_features(img, landmarks, model, settings, cache, sampling)
            out.append((row["image_id"], feats, img.ravel()))
        return out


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
) -> Features:
    """Render, fit and featurise every image of a synthetic image table.

    Parameters
    ----------
    table : pandas.DataFrame
        From :func:`shbmm.evaluation.splitting.image_table` (columns image_id, seed, pose, rig,
        kind, illumination, and parents/weights for multi-light rows).
    model_path : path-like
        The model file (workers load it themselves).
    settings, options : FitSettings, RenderOptions
    cache : path-like, optional
        Fit cache folder.
    workers : int
        joblib processes (1 runs in this process).
    progress : callable, optional
        Called with the number of images done.
    """
    from joblib import Parallel, delayed

    settings = settings or FitSettings()
    options = options or RenderOptions()
    cache_dir = Path(cache) if cache is not None else None
    items = work_items(table)
    args = (str(model_path), settings, options, cache_dir)
    results: list = []
    done = 0
    if workers == 1:
        chunks = (_work(it, *args) for it in items)
    else:
        chunks = Parallel(n_jobs=workers, return_as="generator")(
            delayed(_work)(it, *args) for it in items
        )
    for chunk in chunks:
        results.extend(chunk)
        done += len(chunk)
        if progress is not None:
            progress(done)
    order = {k: i for i, k in enumerate(table["image_id"])}
    results.sort(key=lambda r: order[r[0]])
    feats = [r[1] for r in results]
    return Features(
        image_ids=[r[0] for r in results],
        beta=np.stack([f["beta"] for f in feats]),
        alpha=np.stack([f["alpha"] for f in feats]),
        delit=np.stack([f["delit"] for f in feats]),
        raw=np.stack([r[2] for r in results]),
        converged=np.array([bool(f["converged"]) for f in feats]),
        reasons=[str(f["reason"]) for f in feats],
        fit_seconds=np.array([float(f["seconds"]) for f in feats]),
        cached=np.array([bool(f["cached"]) for f in feats]),
    )


def _provenance(exp: Experiment, model, feats: Features, workers: int, seconds: dict) -> dict:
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
        "seconds": seconds,
    }


def run_experiment(
    exp: Experiment,
    out: str | os.PathLike,
    *,
    cache: str | os.PathLike | None = None,
    workers: int | None = None,
    progress=None,
) -> dict:
    """Run an experiment end to end and write its results under ``out``.

    Builds or loads the model (cached), renders and fits every image of the protocol (fits
    cached, :func:`compute_features`), recognises every split's probes with every recognizer
    (:func:`shbmm.evaluation.results.recognise`), and writes ``results.json`` (schema 1,
    ``results.schema.json``), ``per_probe.csv`` and the tables and figures of
    :mod:`shbmm.evaluation.report`.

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

    Returns
    -------
    dict
        The results.json document.
    """
    from shbmm.evaluation.report import PAPER_TABLE1, write_tables

    workers = check_int(None, "workers", workers, low=1, none=True)
    t0 = time.perf_counter()
    protocol = exp.protocol
    table = image_table(protocol)
    model_path = cached_model_path(cache, **exp.model)
    model = load_model(model_path)
    fit_cache = cache_root(cache)
    n_workers = workers or exp.workers
    feats = compute_features(
        table,
        model_path,
        settings=exp.fit,
        options=exp.render,
        cache=fit_cache,
        workers=n_workers,
        progress=progress(len(table)) if progress else None,
    )
    t_fit = time.perf_counter() - t0
    per_probe = recognise(exp, splits(protocol, table), table, feats, model)
    results = summarise(exp, protocol, per_probe, feats)
    seconds = {"images_and_fits": t_fit, "total": time.perf_counter() - t0}
    results["provenance"] = _provenance(exp, model, feats, n_workers, seconds)
    out = Path(out)
    atomic_write(out / "results.json", json.dumps(results, indent=1, sort_keys=False))
    atomic_write(out / "per_probe.csv", per_probe.to_csv(index=False))
    paper = PAPER_TABLE1 if exp.report["paper"] == "table1" else None
    write_tables(
        results, per_probe, out, stem=exp.name, paper=paper, cmc_rank=exp.report["cmc_rank"]
    )
    return results
