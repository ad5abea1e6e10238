"""One experiment end to end: ``shbmm run`` and the notebook's :func:`run`.

:func:`run_experiment` resolves ``[model] auto`` (:func:`shbmm.studies.modelorder.resolve_auto`),
evaluates the experiment (:func:`shbmm.pipeline.evaluate`: model, fits, learning, per-probe
rows), scores it (:func:`shbmm.scoring.summary.summarise`, the kept scores and their
verification metrics) and writes ``per_probe.csv``, the tables and figures of
:mod:`shbmm.reporting.report` and, last, ``results.json`` (schema 1), so a folder with a
results.json holds a finished run. :func:`run` does the same for a notebook and returns the run's
DataFrames (:class:`shbmm.reporting.frames.Run`), its output folder optional.

>>> from shbmm.studies import run                        # doctest: +SKIP
>>> r = run("eval/quick.toml")                           # doctest: +SKIP
>>> r.cells.pivot(index="recognizer", columns="probe_pose", values="eer")  # doctest: +SKIP
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import tempfile
import time
from collections import Counter

from shbmm import __version__
from shbmm._util.io import atomic_write, check_output
from shbmm._util.progress import Progress
from shbmm._util.provenance import cache_root, git_revision, machine
from shbmm._util.validation import check_int, check_name
from shbmm.experiment.config import Experiment, experiment_from, load_experiment
from shbmm.experiment.protocol import protocol_rig
from shbmm.pipeline import cluster
from shbmm.pipeline.engine import evaluate
from shbmm.pipeline.featuretable import Features
from shbmm.pipeline.fitcache import code_versions
from shbmm.pipeline.stages import StageClock
from shbmm.pipeline.world import world_summary
from shbmm.recognize.baselines import crop_provenance
from shbmm.reporting import report
from shbmm.reporting.frames import Run, load_run
from shbmm.scoring.scores import keep_scores
from shbmm.scoring.summary import summarise
from shbmm.studies.modelorder import resolve_auto
from shbmm.studies.modelorder_report import auto_note

__all__ = ["NO_SCHEDULER", "data_provenance", "run", "run_experiment", "run_provenance"]

#: ``provenance.scheduler`` of a run given a scheduler that had nothing to fit.
NO_SCHEDULER = "none: every fit from the cache"


def run_provenance(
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
        "fits_computed": len(feats.image_ids) - int(feats.cached.sum()),
        "cache_repaired": repaired,
        "code_sha256": code_versions(),
        "seconds": seconds,
        **({"oracle": exp.oracle.document()} if exp.oracle.active else {}),
    }


def data_provenance(results: dict, table, protocol, scheduler=None, world=None) -> None:
    """Add to a run's results.json document the files of a disk data set left out
    (``attrs["skipped"]`` of the test and the ``world`` table, first in ``skipped``, with their
    ``stage``), ``provenance.data`` (with the landmark counts, ``attrs["landmarks"]``) and,
    for a run given a ``scheduler``, what it did.

    ``provenance.scheduler_asked`` is the scheduler the run was given (``local:N``, an
    address, or a client's address); ``provenance.scheduler`` is what fitted the images: the
    same, or :data:`NO_SCHEDULER` when ``provenance.fits_computed`` is 0 (every fit came from
    the cache, so the cluster was never started or sent a task: :func:`shbmm.pipeline.cluster.
    run_items` sends only the work items the cache does not hold).
    """
    tables = [t for t in (table, world) if t is not None]
    files, seen = [], set()
    for d in (d for t in tables for d in t.attrs.get("skipped", [])):
        if (str(d["image"]), str(d["reason"])) not in seen:  # a name that does not parse: twice
            seen.add((str(d["image"]), str(d["reason"])))
            files.append(
                {
                    "image": str(d["image"]),
                    "reason": str(d["reason"]),
                    "stage": d.get("stage", "read"),
                }
            )
    results["skipped"] = files + results["skipped"]
    if scheduler is not None:
        prov = results["provenance"]
        asked = (
            scheduler
            if isinstance(scheduler, str)
            else str(getattr(getattr(scheduler, "scheduler", None), "address", "client"))
        )
        computed = prov.get("fits_computed", prov["images"] - prov["fits_cached"])
        prov["scheduler_asked"] = asked
        prov["scheduler"] = asked if computed else NO_SCHEDULER
    if protocol.data is not None:
        results["provenance"]["data"] = {
            "kind": protocol.data.kind,
            "path": str(protocol.data.path),
            "files_skipped": sum(f["stage"] == "read" for f in files),
        }
        counts = Counter()
        for t in tables:
            counts.update(t.attrs.get("landmarks", {}))
        if protocol.data.landmarks == "detect":
            results["provenance"]["data"]["landmarks"] = {
                "detector": protocol.data.detector.describe(),
                "pooling": protocol.data.pooling,
                **{k: int(counts[k]) for k in ("detected", "not_found", "pooled", "outliers")},
            }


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

    ``out`` and the cache must be folders (or not exist yet); that is checked before any work.

    Parameters
    ----------
    exp : Experiment
        From :func:`shbmm.experiment.config.load_experiment` (validated there).
    out : path-like
        Output folder.
    cache : path-like, optional
        Cache folder (:func:`shbmm._util.provenance.cache_root`).
    workers : int, optional
        Overrides ``exp.workers``.
    progress : callable, optional
        ``progress(n_images)`` returns the callable that the fits report to.
    clock : StageClock, optional
        Gets each stage's time (:mod:`shbmm.pipeline.stages`); also kept in results.json as
        ``provenance.stages``.
    scheduler : str or distributed.Client, optional
        Fit on a Dask cluster (:mod:`shbmm.pipeline.cluster`).

    Returns
    -------
    dict
        The results.json document.
    """
    workers = check_int(None, "workers", workers, low=1, none=True)
    cluster.check_scheduler(scheduler)  # before any work
    out = check_output(out, key="out")
    fit_cache = check_output(cache_root(cache), key="cache")
    check_name(None, "name", exp.name)  # the stem of the report files
    t0 = time.perf_counter()
    n_workers = workers or exp.workers
    if n_workers > 1:  # its start-up beside the run's: warm at report time
        report.start_figure_worker()
    choice = None
    if exp.auto is not None:  # [model] auto: chosen first, on the sweep's held-out subjects
        exp, choice = resolve_auto(exp, cache=fit_cache, workers=workers, progress=progress)
    clock = clock if clock is not None else StageClock()
    ev = evaluate(
        exp,
        cache=fit_cache,
        workers=n_workers,
        scheduler=scheduler,
        progress=progress,
        clock=clock,
        keep_scores=True,
    )
    protocol, table, per_probe = exp.protocol, ev.table, ev.per_probe
    with clock.stage("metrics"):
        results = summarise(exp, protocol, per_probe, ev.test_features, ev.splits)
        keep_scores(results, ev.scores, table, per_probe, protocol, out)  # verification too
        clock.counts["metrics"] = sum(len(r["cells"]) for r in results["recognizers"].values())
    seconds = {"images_and_fits": ev.fit_seconds, "total": time.perf_counter() - t0}
    results["provenance"] = run_provenance(
        exp, ev.model, ev.features, n_workers, seconds, ev.repaired
    )
    data_provenance(results, table, protocol, scheduler, ev.world)  # files left out
    if ev.world is not None:
        results["provenance"]["world"] = world_summary(protocol, ev.world, ev.features, ev.learned)
    if choice is not None:
        results["provenance"]["model_choice"] = choice
    if (crop := crop_provenance(exp.recognizers)) is not None:  # the 2-D baselines' crops
        results["provenance"]["crop"] = crop
    # results.json marks a finished run: an old one goes first, the new one is written last
    (out / "results.json").unlink(missing_ok=True)
    with clock.stage("report"):
        atomic_write(out / "per_probe.csv", per_probe.to_csv(index=False))
        files = report.write_tables(
            results,
            per_probe,
            out,
            stem=exp.name,
            description=exp.description,
            paper=exp.report["paper"],
            cmc_rank=exp.report["cmc_rank"],
            bootstrap=exp.report["bootstrap"],
            notes="" if choice is None else auto_note(choice),
            workers=1 if n_workers == 1 else None,
            order=list(protocol_rig(protocol).illuminations),
        )
        if ev.world is not None:  # who the learned recognizers learned on (Bob's train_world)
            cols = [
                c
                for c in ("image_id", "subject", "pose", "illumination", "kind", "subset")
                if c in ev.world
            ]
            atomic_write(out / "world.csv", ev.world[cols].to_csv(index=False))
        clock.counts["report"] = 2 + len(files)  # per_probe.csv, results.json and the tables
    seconds["total"] = time.perf_counter() - t0
    results["provenance"]["stages"] = clock.document()
    atomic_write(out / "results.json", json.dumps(results, indent=1, sort_keys=False))
    return results


def run(
    experiment,
    out: str | os.PathLike | None = None,
    *,
    cache: str | os.PathLike | None = None,
    workers: int | None = None,
    progress=None,
) -> Run:
    """Run an experiment and return its tables.

    Parameters
    ----------
    experiment : path-like, str, dict or Experiment
        An experiment file (``eval/*.toml``) or a shipped one's name (``"quick"``); its TOML
        text (a string with a line break) or a dict of its tables, relative paths from the
        working directory (:func:`~shbmm.experiment.config.experiment_from`); or a loaded
        :class:`~shbmm.experiment.config.Experiment`.
    out : path-like, optional
        Keep the run's files (reports, results.json, scores.npz) in this folder; without it
        nothing is kept but the fit cache.
    cache : path-like, optional
        The fit cache (default ``$SHBMM_CACHE``, else ``$XDG_CACHE_HOME/shbmm``, else
        ``~/.cache/shbmm``).
    workers : int, optional
        Overrides the experiment's ``[run] workers``.
    progress : bool or callable, optional
        True: a bar per stage of images (``tqdm.auto`` where installed: a widget in Jupyter),
        else the CLI's progress line (:class:`shbmm._util.progress.Progress`: a log line now
        and then on the ``shbmm.progress`` logger); a callable:
        ``progress(n_images)`` returns the callable the fits report their count to.

    Returns
    -------
    Run
    """
    if isinstance(experiment, dict) or (isinstance(experiment, str) and "\n" in experiment):
        exp = experiment_from(experiment)
    elif isinstance(experiment, Experiment):
        exp = experiment
    else:
        exp = load_experiment(experiment)
    progress = _reporter(progress)
    if out is not None:
        run_experiment(exp, out, cache=cache, workers=workers, progress=progress)
        return load_run(out)
    with tempfile.TemporaryDirectory(prefix="shbmm-run-") as tmp:
        run_experiment(exp, tmp, cache=cache, workers=workers, progress=progress)
        done = load_run(tmp)
    return dataclasses.replace(done, path=None)


def _reporter(progress):
    """``run``'s ``progress`` as :func:`run_experiment` takes it (None: silent)."""
    if progress is None or progress is False:
        return None
    if callable(progress):
        return progress
    try:
        from tqdm.auto import tqdm
    except ImportError:
        tqdm = None

    def start(n: int):
        if tqdm is None:
            return Progress(n, "images")  # the CLI's line: a log line now and then
        bar = tqdm(total=n, desc="images", unit="img")

        def report(done: int) -> None:
            bar.update(done - bar.n)
            if done >= n:
                bar.close()

        return report

    return start
