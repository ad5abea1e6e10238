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
matching time per probe. :func:`shbmm.evaluation.modelorder_report.write_model_order` writes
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

import copy
import dataclasses
import hashlib
import json
import os
from pathlib import Path

import numpy as np
import pandas as pd

from shbmm._util.io import check_output
from shbmm._util.provenance import cache_root
from shbmm._util.validation import (
    ConfigError,
    check_float,
    check_int,
    check_list,
    check_str,
    check_table,
    fail,
    load_toml,
)
from shbmm.evaluation.experiment import Experiment, _dataclass, load_experiment, model_and_fit
from shbmm.evaluation.intervals import bootstrap_ci
from shbmm.evaluation.protocol import protocol_rig
from shbmm.fitting.settings import FitSettings
from shbmm.geometry.sh import n_terms
from shbmm.model import model_provenance
from shbmm.scene.render import RenderOptions

__all__ = [
    "AUTO_AXES",
    "AXES",
    "ModelSweep",
    "Setting",
    "auto_axes",
    "choose",
    "load_model_sweep",
    "parameters",
    "parse_auto",
    "resolve_auto",
    "scene_pinned",
    "sweep_table",
]

#: Axis -> the experiment-file keys (``table.key``) its value sets.
AXES = {
    "order": ("model.order", "fit.order"),
    "n_beta": ("fit.n_beta",),
    "n_alpha": ("fit.n_alpha",),
    "resolution": ("model.resolution",),
    "image": ("render.image_size",),
}
#: The axes whose settings ``[model] auto`` always chooses from (:func:`auto_axes`).
AUTO_AXES = ("order", "n_beta", "n_alpha")
#: What ``[model] auto`` holds, and what the fit may then not set itself.
_AUTO = ("sweep", "tolerance", "recognizer")
_SIZED = ("order", "n_beta", "n_alpha")


def auto_axes(pinned: bool) -> tuple[str, ...]:
    """The axes ``[model] auto`` chooses from: :data:`AUTO_AXES`, and ``resolution`` when the
    sweep's scene mesh is ``pinned`` (``[render] mesh`` set: the mesh axis then varies only the
    model; unpinned, each model's faces are rendered on its own mesh, a coarser model gets
    coarser, easier images, and its accuracy is another scene's). Never ``image``: the image
    size is the scene's, not the model's."""
    return AUTO_AXES + (("resolution",) if pinned else ())


@dataclasses.dataclass(frozen=True)
class Setting:
    """One point of a sweep: the base experiment with one axis set to ``value``.

    Attributes
    ----------
    axis : str
    value : int
    model : dict
        :func:`shbmm.model.build_model` keywords.
    fit : FitSettings
        Component counts equal to the model's stored as None (the fit key of the full model).
    render : RenderOptions
        ``image_size`` equal to the rig's own stored as None (the same images).
    default : bool
        The setting is the sweep's base.
    """

    axis: str
    value: int
    model: dict
    fit: FitSettings
    render: RenderOptions
    default: bool

    @property
    def key(self) -> str:
        """Identity of the (model, fit, render): the same for equal settings of two axes."""
        doc = {
            "model": model_provenance(**self.model),
            "fit": dataclasses.asdict(self.fit),
            "render": dataclasses.asdict(self.render),
        }
        return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()


@dataclasses.dataclass(frozen=True)
class ModelSweep:
    """A parsed sweep file: its base :class:`Experiment` and its settings in file order."""

    experiment: Experiment
    settings: tuple[Setting, ...]

    @property
    def path(self) -> Path:
        return self.experiment.path


def _full(model: dict, fit: FitSettings) -> FitSettings:
    """``fit`` with component counts equal to the model's as None (the full model's key)."""
    prov = model_provenance(**model)
    return dataclasses.replace(
        fit,
        n_beta=None if fit.n_beta == prov["n_shb"] else fit.n_beta,
        n_alpha=None if fit.n_alpha == prov["n_shape"] else fit.n_alpha,
    )


def _render(render: RenderOptions, rig) -> RenderOptions:
    """``render`` with an image size equal to the rig's own as None (the same images)."""
    same = render.sized(rig) is rig
    return dataclasses.replace(render, image_size=None) if same else render


def _setting(path, doc: dict, axis: str, value, key: str, base: str, rig) -> Setting:
    """The setting ``axis = value`` of sweep document ``doc`` (errors name ``key``)."""
    changed = copy.deepcopy({k: doc.get(k, {}) for k in ("model", "fit", "render")})
    for dotted in AXES[axis]:
        table, name = dotted.split(".")
        if not isinstance(changed[table], dict):
            fail(path, table, f"expected a table, got {changed[table]!r}")
        changed[table][name] = value
    try:
        model, fit = model_and_fit(path, {**doc, **changed})
        render = _render(_dataclass(path, changed, "render", RenderOptions), rig)
    except ConfigError as exc:
        raise ConfigError(str(path), key, exc.problem, exc.allowed) from None
    s = Setting(axis, int(value), model, _full(model, fit), render, False)
    return dataclasses.replace(s, default=s.key == base)


def load_model_sweep(path: str | os.PathLike) -> ModelSweep:
    """Read and validate a sweep file (module docstring).

    Raises
    ------
    ValueError
        One line ``<file>: <key>: <problem>`` for the first problem (``sweep.<axis>[i]`` for a
        value the experiment-file checks refuse, e.g. ``n_beta`` above the model's ``n_shb``).
    """
    path = Path(path)
    doc, _ = load_toml(path)
    model = doc.get("model") if isinstance(doc.get("model"), dict) else {}
    if "auto" in model:
        fail(path, "model.auto", "a sweep is made of fixed models; give its base model")
    if "bfm" in model:
        fail(path, "model.bfm", "a sweep varies the synthetic model (order, mesh); not a BFM's")
    exp = load_experiment(path, extra=("sweep",))
    axes = check_table(path, "sweep", doc.get("sweep", {}), AXES)
    if not axes:
        fail(path, "sweep", "expected at least one axis", list(AXES))
    if "image" in axes and exp.protocol.data is not None:
        fail(
            path,
            "sweep.image",
            "sets how synthetic faces are rendered; the protocol's "
            f"dataset {exp.protocol.dataset!r} is images on disk",
        )
    rig = protocol_rig(exp.protocol)
    base = Setting("", 0, exp.model, _full(exp.model, exp.fit), _render(exp.render, rig), True).key
    settings = []
    for axis, values in axes.items():
        values = check_list(
            path,
            f"sweep.{axis}",
            values,
            min_len=1,
            unique=True,
            item=lambda s, k, v: check_int(s, k, v, low=0),
        )
        settings += [
            _setting(path, doc, axis, v, f"sweep.{axis}[{j}]", base, rig)
            for j, v in enumerate(values)
        ]
    return ModelSweep(exp, tuple(settings))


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
    return f"order {fit.order}, beta {kb}, alpha {ka}, mesh {model.resolution}{image}"


def _fit_ms(table, model_path, s: Setting, exp: Experiment, subjects: int) -> float:
    """Median fit time per image (ms) of the first ``subjects`` subjects' images, fitted now in
    this process on one thread without the cache, so that every setting is timed alike."""
    from shbmm.evaluation.runner import compute_features

    first = table[table["seed"].isin(exp.protocol.subjects[:subjects])]
    feats = compute_features(first, model_path, settings=s.fit, options=s.render)
    return 1e3 * float(np.median(feats.fit_seconds))


def _measure(
    exp: Experiment, s: Setting, table, sp, cache: Path, workers, progress, time_subjects: int
) -> list:
    """Rows (one per recognizer) of one setting: size, accuracy with interval, times."""
    from shbmm.evaluation.results import recognise
    from shbmm.evaluation.runner import _model, compute_features
    from shbmm.model import cached_model_path

    e = dataclasses.replace(exp, model=s.model, fit=s.fit, render=s.render)
    model_path = cached_model_path(cache, **s.model)
    model = _model(str(model_path))
    feats = compute_features(
        table,
        model_path,
        settings=s.fit,
        options=s.render,
        cache=cache,
        workers=workers or exp.workers,
        progress=progress(len(table)) if progress else None,
    )
    per_probe = recognise(e, sp, table, feats, model)
    size, label = parameters(model, s.fit), _label(model, s.fit, s.render)
    scene = {
        "image_size": s.render.sized(protocol_rig(exp.protocol)).shape[1],
        "scene_mesh": s.render.mesh or model.resolution,
    }  # what the images are
    fit_ms = 1e3 * float(np.median(feats.fit_seconds))
    if time_subjects:
        fit_ms = _fit_ms(table, model_path, s, exp, time_subjects)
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
        As :func:`shbmm.evaluation.runner.run_experiment`.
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
    from shbmm.evaluation.splitting import image_table, splits

    exp = sweep.experiment
    fit_cache = check_output(cache_root(cache), key="cache")
    table = image_table(exp.protocol)
    sp = splits(exp.protocol, table)
    done: dict[str, list] = {}
    rows = []
    for s in sweep.settings:
        if s.key not in done:
            done[s.key] = _measure(exp, s, table, sp, fit_cache, workers, progress, time_subjects)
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


def parse_auto(path, doc: dict, fit: FitSettings, render, protocol) -> tuple[dict, dict]:
    """``[model] auto`` of experiment file ``path``, checked against its sweep.

    Returns
    -------
    auto : dict
        ``sweep`` (the sweep file's Path), ``tolerance`` [0.01], ``recognizer`` [the sweep's
        first].
    model : dict
        The sweep's base model (build_model keywords), until the run chooses.

    Raises
    ------
    ValueError
        One line naming ``path`` and the key: other ``[model]`` keys beside ``auto``, an
        unknown key, a missing sweep file (or one that fails :func:`load_model_sweep`, named), a
        tolerance outside [0, 1], a recognizer the sweep did not run, ``fit.order`` /
        ``n_beta`` / ``n_alpha`` (the choice sets them), other ``[fit]`` or ``[render]`` values
        than the sweep's, or test subjects that the sweep also holds out.
    """
    from shbmm.evaluation.experiment import _recognizer

    for k in doc["model"] if isinstance(doc["model"], dict) else ():
        if k != "auto":
            fail(path, f"model.{k}", "set by model.auto (the sweep's choice); remove it")
    model = check_table(path, "model", doc["model"], ("auto",))
    auto = check_table(path, "model.auto", model["auto"], _AUTO, required=("sweep",))
    file = Path(path).parent / check_str(
        path, "model.auto.sweep", auto["sweep"], what="a path to a sweep file"
    )
    if not file.is_file():
        fail(path, "model.auto.sweep", f"no sweep file {str(file)!r}")
    sweep = load_model_sweep(file)
    axes = auto_axes(sweep.experiment.render.mesh is not None)
    if not any(s.axis in axes for s in sweep.settings):
        fail(path, "model.auto.sweep", f"{file} sweeps none of the axes auto chooses from", axes)
    names = sweep.experiment.recognizers
    tol = check_float(path, "model.auto.tolerance", auto.get("tolerance", 0.01), low=0, high=1)
    rec = _recognizer(path, "model.auto.recognizer", auto.get("recognizer", names[0]))
    if rec not in names:
        fail(path, "model.auto.recognizer", f"{rec!r} is not a recognizer of {file}", names)
    for k in _SIZED:
        if k in doc.get("fit", {}):
            fail(path, f"fit.{k}", "set by model.auto (the sweep's choice); remove it")
    sized = {"order": 2, "n_beta": None, "n_alpha": None}
    if dataclasses.replace(fit, **sized) != dataclasses.replace(sweep.experiment.fit, **sized):
        fail(path, "fit", f"differs from the [fit] of {file}, under which the sweep chooses")
    if render != sweep.experiment.render:
        fail(path, "render", f"differs from the [render] of {file}, under which the sweep chooses")
    both = sorted(set(protocol.subjects) & set(sweep.experiment.protocol.subjects))
    if both:
        fail(
            path,
            "model.auto.sweep",
            f"{len(both)} subjects (e.g. {both[:3]}) of "
            f"{sweep.experiment.protocol.source} are test subjects of {protocol.source}: the "
            "choice must be made on held-out subjects",
        )
    return {"sweep": file, "tolerance": tol, "recognizer": rec}, dict(sweep.experiment.model)


def resolve_auto(exp: Experiment, *, cache=None, workers=None, progress=None):
    """The experiment with its ``[model] auto`` chosen, and the choice for provenance.

    Runs the sweep (:func:`sweep_table`; cached fits), takes :func:`choose`'s setting and
    returns ``(experiment, choice)``: the model and the fit's component counts and order of
    the choice, every other field of ``exp`` as it was; ``choice`` as :func:`choose` returns
    it, with ``sweep`` (file), ``sweep_sha256`` and ``held_out_subjects``. Only the sweep's
    protocol is read: the experiment's own images play no part.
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
    return dataclasses.replace(exp, model=dict(s.model), fit=fit), choice
