"""Model order: accuracy and time against model size, one axis at a time, on held-out subjects;
and ``[model] auto``, the smallest model within a tolerance of the best.

A sweep file (``eval/model_order.toml``) is an experiment file (:mod:`.experiment`: its
protocol should hold subjects that no test protocol uses, its ``[model]`` and ``[fit]`` are the
base every axis varies around) with a ``[sweep]`` table of axes::

    [render]
    mesh = 113                      # the scene's mesh, pinned (else: each model's own)
    [sweep]
    order = [0, 1, 2]               # SH order of the model and the fit (model.order, fit.order)
    n_beta = [5, 10, 20, 40, 99]    # beta components the fit uses (fit.n_beta)
    n_alpha = [0, 10, 40, 99]       # alpha components the fit uses (fit.n_alpha)
    resolution = [41, 77, 113]      # the model's mesh columns (model.resolution)
    image = [32, 64, 128]           # image side, pixels (render.image_size: the scene's)

Each value is one setting: the base with that one key changed, validated as the experiment
file's own keys are (errors name ``sweep.<axis>[i]``); an image side equal to the rig's own is
the base's setting. :func:`sweep_table` fits the protocol's
images with every distinct setting (the runner's fit cache: a second sweep fits nothing) and
measures, per setting and recognizer, the model's size in parameters (:func:`parameters`),
pooled rank-1 accuracy over all the recognizer's probes with its subject-bootstrap interval,
the median fit time per image (the time it took when computed, for cached fits) and the
matching time per probe. :func:`shbmm.studies.modelorder_report.write_model_order` writes
the table (CSV, Markdown) and the figures (``shbmm model-order SWEEP --out DIR``).

``[model] auto = { sweep = "model_order.toml", tolerance = 0.01, recognizer = "beta-nn/cosine" }``
in an experiment file (:func:`parse_auto`) makes :func:`resolve_auto` run that sweep when the
experiment runs and take :func:`choose`'s setting: the fewest parameters among those whose
held-out accuracy is within ``tolerance`` (a fraction) of the best, among the settings of
:func:`auto_axes`: order, β and α, and the model's mesh only when ``[render] mesh`` pins the
scene's (otherwise the runner renders each face on the model's own mesh, and a coarser model
gets coarser, easier images: another scene's accuracy). The image axis is never chosen: it is
the scene, not the model. The choice sees only the sweep's protocol; an experiment whose test
subjects overlap the sweep's is refused.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pandas as pd

from shbmm._util.io import check_output
from shbmm._util.provenance import cache_root
from shbmm._util.validation import (
    check_float,
    check_int,
    fail,
)
from shbmm.experiment.config import Experiment, ModelSweep, Setting, auto_axes, load_model_sweep
from shbmm.experiment.protocol import protocol_rig
from shbmm.fitting.settings import FitSettings
from shbmm.geometry.sh import n_terms
from shbmm.pipeline.engine import evaluate
from shbmm.pipeline.runner import compute_features
from shbmm.scene.render import RenderOptions
from shbmm.scoring.intervals import bootstrap_ci

__all__ = [
    "choose",
    "parameters",
    "resolve_auto",
    "scene_pinned",
    "sweep_table",
]


def parameters(model, fit: FitSettings) -> int:
    """Numbers of the model that a fit with ``fit`` uses.

    Mean shape and the ``n_alpha`` shape components (``3n`` each) with their SDs, mean SH
    basis and the ``n_beta`` basis components (``T n`` each, ``T`` = 1, 4, 9 for the fit's SH
    order) with their SDs, for ``n`` model vertices.
    """
    n, t = model.n_vertices, n_terms(fit.order)
    kb = model.shb_basis.shape[1] if fit.n_beta is None else fit.n_beta
    ka = model.shape_basis.shape[1] if fit.n_alpha is None else fit.n_alpha
    return int(3 * n * (1 + ka) + ka + t * n * (1 + kb) + kb)


def _label(model, fit: FitSettings, render: RenderOptions) -> str:
    kb = model.shb_basis.shape[1] if fit.n_beta is None else fit.n_beta
    ka = model.shape_basis.shape[1] if fit.n_alpha is None else fit.n_alpha
    image = "" if render.image_size is None else f", image {render.image_size}"
    count = model.provenance.get("exemplars", {}).get("count", 100)
    exemplars = "" if count == 100 else f", exemplars {count}"
    return f"order {fit.order}, beta {kb}, alpha {ka}{exemplars}, mesh {model.resolution}{image}"


def _fit_ms(table, model_path, s: Setting, exp: Experiment, subjects: int) -> float:
    """Median fit time per image (ms) of the first ``subjects`` subjects' images, fitted now in
    this process on one thread without the cache, so that every setting is timed alike."""
    first = table[table["seed"].isin(exp.protocol.subjects[:subjects])]
    feats = compute_features(first, model_path, settings=s.fit, options=s.render)
    return 1e3 * float(np.median(feats.fit_seconds))


def _measure(
    exp: Experiment, s: Setting, cache: Path, workers, progress, time_subjects: int
) -> list:
    """Rows (one per recognizer) of one setting: size, accuracy with interval, times."""
    e = dataclasses.replace(exp, model=s.model, fit=s.fit, render=s.render)
    ev = evaluate(e, cache=cache, workers=workers, progress=progress, world=False)
    model, feats, per_probe, table = ev.model, ev.features, ev.per_probe, ev.table
    size, label = parameters(model, s.fit), _label(model, s.fit, s.render)
    scene = {
        "image_size": s.render.sized(protocol_rig(exp.protocol)).shape[1],
        "scene_mesh": s.render.mesh or model.resolution,
    }  # what the images are
    fit_ms = 1e3 * float(np.median(feats.fit_seconds))
    if time_subjects:
        fit_ms = _fit_ms(table, ev.model_path, s, exp, time_subjects)
    rows = []
    for name, g in per_probe.groupby("recognizer", sort=False):
        lo, hi = bootstrap_ci(g, n_boot=exp.report["bootstrap"], seed=exp.report["seed"])
        rows.append(
            {
                "setting": label,
                "parameters": size,
                "megabytes": 4e-6 * size,
                "recognizer": name,
                "accuracy": float(g["correct"].mean()),
                "ci_low": float(lo),
                "ci_high": float(hi),
                "n_probes": len(g),
                "fit_ms_per_image": fit_ms,
                "ms_per_probe": float(g["ms_per_probe"].mean()),
                "converged": float(np.mean(feats.converged)),
                **scene,
            }
        )
    return rows


def sweep_table(
    sweep: ModelSweep, *, cache=None, workers=None, progress=None, time_subjects: int = 0
) -> pd.DataFrame:
    """Measure every setting of a sweep (each distinct one once).

    Parameters
    ----------
    sweep : ModelSweep
    cache, workers, progress
        As :func:`shbmm.pipeline.runner.run_experiment`.
    time_subjects : int
        0: ``fit_ms_per_image`` is the median time the fits took when computed (cached fits:
        whenever that was). k > 0: the images of the protocol's first k subjects are fitted
        again for each setting, one after the other in this process on one thread, without
        the cache, and their median is taken: times measured side by side.

    Returns
    -------
    pandas.DataFrame
        One row per (axis value, recognizer): ``axis, value, default, setting, parameters,
        megabytes`` (4 bytes a parameter, the model's float32), ``recognizer, accuracy,
        ci_low, ci_high`` (fractions; 95 % subject bootstrap), ``n_probes, fit_ms_per_image,
        ms_per_probe, converged`` (share of the fits), ``image_size, scene_mesh`` (the images'
        side in pixels and the mesh columns their faces were rendered on).
    """
    time_subjects = check_int(None, "time_subjects", time_subjects, low=0)
    exp = sweep.experiment
    fit_cache = check_output(cache_root(cache), key="cache")
    done: dict[str, list] = {}
    rows = []
    for s in sweep.settings:
        if s.key not in done:
            done[s.key] = _measure(exp, s, fit_cache, workers, progress, time_subjects)
        rows += [{"axis": s.axis, "value": s.value, "default": s.default, **r} for r in done[s.key]]
    return pd.DataFrame(rows)


def choose(table: pd.DataFrame, *, recognizer: str, tolerance: float, axes=None) -> dict:
    """The smallest setting of ``axes`` whose accuracy is within ``tolerance`` of their best.

    Parameters
    ----------
    table : pandas.DataFrame
        From :func:`sweep_table`.
    recognizer : str
        ``"<preset>/<metric>"``, one of the table's.
    tolerance : float
        Accuracy (a fraction, >= 0) a setting may lose against the best.
    axes : sequence of str, optional
        The axes whose settings compete; default :func:`auto_axes`, the mesh among them when
        every setting's images were rendered on one mesh (``scene_mesh``), never the image.

    Returns
    -------
    dict
        ``axis, value, setting, parameters, accuracy, ci95`` of the choice; ``best``
        (``setting, parameters, accuracy``), ``margin`` (best minus chosen accuracy, <=
        ``tolerance``), ``default`` (the base setting's ``parameters, accuracy`` when swept),
        ``recognizer, tolerance``. Ties in size go to the higher accuracy (times play no part).
    """
    tolerance = check_float(None, "tolerance", tolerance, low=0, high=1)
    axes = auto_axes(scene_pinned(table)) if axes is None else axes
    t = table[(table["recognizer"] == recognizer) & table["axis"].isin(list(axes))]
    t = t.drop_duplicates("setting")
    if recognizer not in set(table["recognizer"]):
        fail(
            None,
            "recognizer",
            f"{recognizer!r} is not in the sweep",
            list(pd.unique(table["recognizer"])),
        )
    if t.empty:
        fail(
            None,
            "axes",
            f"the sweep has no setting of {list(axes)}",
            list(pd.unique(table["axis"])),
        )
    best = t.loc[t["accuracy"].idxmax()]
    ok = t[t["accuracy"] >= best["accuracy"] - tolerance - 1e-12]
    pick = ok.sort_values(["parameters", "accuracy"], ascending=[True, False], kind="stable").iloc[
        0
    ]
    default = t[t["default"]]
    return {
        "recognizer": recognizer,
        "tolerance": tolerance,
        "axis": str(pick["axis"]),
        "value": int(pick["value"]),
        "setting": str(pick["setting"]),
        "parameters": int(pick["parameters"]),
        "accuracy": float(pick["accuracy"]),
        "ci95": [float(pick["ci_low"]), float(pick["ci_high"])],
        "best": {
            "setting": str(best["setting"]),
            "parameters": int(best["parameters"]),
            "accuracy": float(best["accuracy"]),
        },
        "margin": float(best["accuracy"] - pick["accuracy"]),
        "default": None
        if default.empty
        else {
            "parameters": int(default["parameters"].iloc[0]),
            "accuracy": float(default["accuracy"].iloc[0]),
        },
    }


def scene_pinned(table: pd.DataFrame) -> bool:
    """Whether every setting of a sweep table rendered its faces on one mesh."""
    return "scene_mesh" in table and table["scene_mesh"].nunique(dropna=False) == 1


def resolve_auto(exp: Experiment, *, cache=None, workers=None, progress=None):
    """The experiment with its ``[model] auto`` chosen, and the choice for provenance.

    Runs the sweep (:func:`sweep_table`; cached fits), takes :func:`choose`'s setting and
    returns ``(experiment, choice)``: the model and the fit's component counts and order of
    the choice (``auto`` None: the model is fixed), every other field of ``exp`` as it was;
    ``choice`` as :func:`choose` returns it, with ``sweep`` (file), ``sweep_sha256`` and
    ``held_out_subjects``. Only the sweep's protocol is read: the experiment's own images play
    no part.
    """
    sweep = load_model_sweep(exp.auto["sweep"])
    table = sweep_table(sweep, cache=cache, workers=workers, progress=progress)
    choice = choose(table, recognizer=exp.auto["recognizer"], tolerance=exp.auto["tolerance"])
    s = next(s for s in sweep.settings if (s.axis, s.value) == (choice["axis"], choice["value"]))
    fit = dataclasses.replace(
        exp.fit, order=s.fit.order, n_beta=s.fit.n_beta, n_alpha=s.fit.n_alpha
    )
    choice = {
        "sweep": str(sweep.path),
        "sweep_sha256": sweep.experiment.sha256,
        "held_out_subjects": list(sweep.experiment.protocol.subjects),
        **choice,
    }
    return dataclasses.replace(exp, model=dict(s.model), fit=fit, auto=None), choice
