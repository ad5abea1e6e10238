"""The engine's one entry point: :func:`evaluate` an experiment, get an :class:`Evaluation`.

An evaluation builds or loads the experiment's model (cached), renders or reads and fits every
image of its protocol, the world set's too (fits cached,
:func:`shbmm.pipeline.runner.compute_features`), learns the learned recognizers on the world set
(:func:`shbmm.pipeline.world.fit_world`) and recognises every split's probes with every recognizer
(:func:`shbmm.pipeline.recognition.recognise`). Every study and ``shbmm run`` start here;
:func:`recognise_with` runs other recognizers, or learns on part of the world, on the same
features without fitting anything again.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import time
from pathlib import Path

import pandas as pd

from shbmm._util.io import check_output
from shbmm._util.provenance import cache_root
from shbmm._util.validation import check_int
from shbmm.experiment.config import Experiment
from shbmm.experiment.splitting import Split, image_table, splits, world_table
from shbmm.model import SHBMM
from shbmm.pipeline import cluster
from shbmm.pipeline.featuretable import Features
from shbmm.pipeline.models import model_file, shared_model
from shbmm.pipeline.recognition import recognise, unused_arrays
from shbmm.pipeline.runner import compute_features
from shbmm.pipeline.stages import StageClock
from shbmm.pipeline.world import fit_world, select_features
from shbmm.scoring.scores import ScoreBlocks

__all__ = ["Evaluation", "evaluate", "recognise_with"]

_LOG = logging.getLogger("shbmm.cache")


@dataclasses.dataclass
class Evaluation:
    """What :func:`evaluate` computed for one experiment.

    Attributes
    ----------
    experiment : Experiment
    table : pandas.DataFrame
        The test images (:func:`shbmm.experiment.splitting.image_table`).
    world : pandas.DataFrame or None
        The world set's images (:func:`~shbmm.experiment.splitting.world_table`), when fitted.
    splits : list of Split
    model_path : Path
    model : SHBMM
    features : Features
        Of every image fitted, test and world.
    test_features : Features
        Of the test images, in ``table``'s order.
    learned : dict
        ``(name, pose) -> WorldRecognizer`` learned on the world set.
    per_probe : pandas.DataFrame or None
        :func:`~shbmm.pipeline.recognition.recognise`'s rows (None with ``recognise=False``).
    scores : ScoreBlocks or None
        The similarity scores kept (with ``keep_scores``).
    cache : Path
        The cache folder.
    repaired : int
        Damaged cache entries (model and fits) found, removed and computed again.
    clock : StageClock
        Time and memory per stage.
    fit_seconds : float
        Wall time of the model and the fits.
    """

    experiment: Experiment
    table: pd.DataFrame
    world: pd.DataFrame | None
    splits: list[Split]
    model_path: Path
    model: SHBMM
    features: Features
    test_features: Features
    learned: dict
    per_probe: pd.DataFrame | None
    scores: ScoreBlocks | None
    cache: Path
    repaired: int
    clock: StageClock
    fit_seconds: float


def evaluate(
    exp: Experiment,
    *,
    cache: str | os.PathLike | None = None,
    workers: int | None = None,
    scheduler=None,
    progress=None,
    clock: StageClock | None = None,
    world: bool = True,
    recognise: bool = True,
    keep_scores: bool = False,
) -> Evaluation:
    """Fit, learn and recognise one experiment (its ``[model]`` fixed: ``[model] auto`` is
    resolved first, by :func:`shbmm.studies.modelorder.resolve_auto`).

    Parameters
    ----------
    exp : Experiment
        From :func:`shbmm.experiment.config.load_experiment`.
    cache : path-like, optional
        Cache folder (:func:`shbmm._util.provenance.cache_root`); checked before any work.
    workers : int, optional
        joblib processes; default ``exp.workers``.
    scheduler : str or distributed.Client, optional
        Fit the images not cached on a Dask cluster (:mod:`shbmm.pipeline.cluster`).
    progress : callable, optional
        ``progress(n_images)`` returns the callable the fits report their count to.
    clock : StageClock, optional
        Gets each stage's time (:mod:`shbmm.pipeline.stages`).
    world : bool
        Fit the protocol's world set (if it has one) and learn on it.
    recognise : bool
        Recognise the probes (else ``per_probe`` is None: fits and features only).
    keep_scores : bool
        Keep every similarity score (:class:`~shbmm.scoring.scores.ScoreBlocks`, in scratch
        files past 256 MB).

    Returns
    -------
    Evaluation
    """
    if exp.auto is not None:
        raise ValueError(f"{exp.path}: model.auto: resolve the model first (resolve_auto)")
    workers = check_int(None, "workers", workers, low=1, none=True) or exp.workers
    cluster.check_scheduler(scheduler)  # before any work
    fit_cache = check_output(cache_root(cache), key="cache")
    clock = clock if clock is not None else StageClock()
    t0 = time.perf_counter()
    protocol = exp.protocol
    table = image_table(protocol, cache=fit_cache)
    world_images = (
        world_table(protocol, cache=fit_cache) if world else None
    )  # never gallery or probe
    everything = (
        table if world_images is None else pd.concat([table, world_images], ignore_index=True)
    )
    # the splits before the model and the fits: a protocol whose splits cannot be made (no
    # gallery image, no probe, probes that are only the gallery) is refused before any work
    cut = splits(protocol, table)
    repairs: list = []
    count = lambda record: repairs.append(record) or True  # noqa: E731
    _LOG.addFilter(count)  # every repair this evaluation reports (model and fits)
    try:
        with clock.stage("model", 1):  # a new model's exemplar faces made on the run's workers
            model_path = model_file(
                fit_cache, exp.model, workers=workers if scheduler is None else 1
            )
            model = shared_model(str(model_path))  # checked here, shared with the fits
        feats = compute_features(
            everything,
            model_path,
            settings=exp.fit,
            options=exp.render,
            cache=fit_cache,
            workers=workers,
            clock=clock,
            progress=progress(len(everything)) if progress else None,
            scheduler=scheduler,
            oracles=exp.oracle,
            skip=unused_arrays(exp.recognizers),
        )
    finally:
        _LOG.removeFilter(count)
    test_feats = (
        select_features(feats, list(table["image_id"])) if world_images is not None else feats
    )
    ev = Evaluation(
        experiment=exp,
        table=table,
        world=world_images,
        splits=cut,
        model_path=Path(model_path),
        model=model,
        features=feats,
        test_features=test_feats,
        learned={},
        per_probe=None,
        scores=ScoreBlocks(fit_cache / "scratch") if keep_scores else None,
        cache=fit_cache,
        repaired=len(repairs),
        clock=clock,
        fit_seconds=time.perf_counter() - t0,
    )
    if recognise:
        with clock.stage("distances", len(exp.recognizers)):
            ev.per_probe, ev.learned = recognise_with(ev, scores=ev.scores)
    return ev


def recognise_with(
    ev: Evaluation, *, recognizers=None, world: pd.DataFrame | None = None, scores=None
) -> tuple[pd.DataFrame, dict]:
    """Per-probe rows of an evaluation's features with other recognizers or another world.

    Parameters
    ----------
    ev : Evaluation
    recognizers : sequence of str, optional
        ``"<preset>/<metric>"``; default the experiment's.
    world : pandas.DataFrame, optional
        Rows of ``ev.world`` the learned recognizers learn on (a smaller world); default all.
    scores : list, optional
        Receives the :class:`~shbmm.scoring.scores.ScoreBlock` of every recognizer and split.

    Returns
    -------
    (pandas.DataFrame, dict)
        :func:`~shbmm.pipeline.recognition.recognise`'s rows and the learned recognizers.
    """
    exp = ev.experiment
    if recognizers is not None:
        exp = dataclasses.replace(exp, recognizers=tuple(recognizers))
    world = ev.world if world is None else world
    learned = fit_world(
        exp.recognizers,
        world,
        ev.features,
        ev.model,
        poses=exp.protocol.gallery_poses,
        cache=ev.cache,
    )
    per_probe = recognise(
        exp,
        ev.splits,
        ev.table,
        ev.test_features,
        ev.model,
        cache=ev.cache,
        scores=scores,
        learned=learned,
    )
    return per_probe, learned
