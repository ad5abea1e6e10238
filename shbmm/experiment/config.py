"""Experiment files: protocol + model + fit settings + recognizers + report.

An experiment TOML (``eval/*.toml``)::

    name = "quick"                            # letters, digits, _-. (the report's file name)
    protocol = "../protocols/quick.toml"     # relative to the experiment file
    recognizers = ["beta-nn/cosine", "delit-nn/correlation", "raw-pixels/correlation"]
    [model]                                   # keywords of shbmm.model.build_model, or
                                              # auto = { sweep = "model_order.toml", ... }
                                              # (shbmm.studies.modelorder.parse_auto)
    exemplars = 100                           # (n_exemplars), resolution, order, n_shape, n_shb
                                              # or bfm = "file.mat|h5", bfm_landmarks, seed
                                              # (shbmm.data.bfm.bfm_model_args)
    [fit]                                     # fields of shbmm.fitting.fit.FitSettings
    [render]                                  # fields of shbmm.scene.render.RenderOptions
    [oracle]                                  # fields of shbmm.fitting.oracle.Oracles: stages
                                              # given the truth (synthetic data only)
    [report]
    paper = "table1"                          # published numbers beside ours: "table1", "lee2005"
                                              # (Yale B, Lee, Ho & Kriegman 2005) or "none"
    bootstrap = 1000                          # subject-bootstrap resamples per cell (1 to
                                              # MAX_BOOTSTRAP; x subjects <= MAX_BOOTSTRAP_DRAWS)
    seed = 0                                  # of the bootstrap (>= 0)
    cmc_rank = 10                             # (1 to MAX_CMC_RANK)
    [run]
    workers = 2                               # joblib processes (1 to MAX_WORKERS)

:func:`load_experiment` checks everything a run will need before any image is rendered: every
key and value above, each recognizer ``"<preset>[/<metric>]"`` (preset and metric from
:data:`shbmm.recognize.RECOGNIZERS` and :data:`~shbmm.recognize.METRICS`, no recognizer twice),
a learned recognizer against the protocol's ``[world]``, the ``[fit]`` and ``[render]``
values by the dataclasses' own checks, the ``[model]`` values by
:func:`shbmm.model.model_provenance`, the fit settings against that model (SH order and
component counts), and the protocol file itself (:func:`~shbmm.experiment.protocol.load_protocol`).
Every number is bounded then (integers to :data:`shbmm._util.validation.MAX_INT`, numbers finite
and to ``MAX_FLOAT``; counts that allocate memory tighter), so nothing overflows or runs out of
memory after the fits. An error is one ``ValueError`` line naming the file and dotted key
(``exp.toml: fit.floor: expected a number >= 0, got -1``; a protocol error names the protocol
file).
:func:`shbmm.pipeline.runner.run_experiment` runs it.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import os
import tomllib
from functools import partial
from pathlib import Path

from shbmm._util.validation import (
    ConfigError,
    check_choice,
    check_float,
    check_int,
    check_list,
    check_name,
    check_str,
    check_table,
    fail,
    load_toml,
)
from shbmm.data.detect import require_dlib
from shbmm.experiment.protocol import Protocol, load_protocol, protocol_rig
from shbmm.experiment.shipped import resolve_experiment
from shbmm.fitting.fit import FitSettings
from shbmm.fitting.oracle import Oracles
from shbmm.model import model_provenance
from shbmm.recognize import DEEP_KINDS, METRICS, RECOGNIZERS
from shbmm.scene.render import RenderOptions

__all__ = [
    "AUTO_AXES",
    "AXES",
    "MAX_BOOTSTRAP",
    "MAX_BOOTSTRAP_DRAWS",
    "MAX_CMC_RANK",
    "MAX_WORKERS",
    "REPORT_ENDINGS",
    "RUN_FILES",
    "Experiment",
    "ModelSweep",
    "Setting",
    "auto_axes",
    "experiment_from",
    "load_experiment",
    "load_model_sweep",
    "model_and_fit",
    "parse_auto",
    "parse_dataclass",
    "parse_experiment",
    "parse_recognizer",
]

#: The files a run writes under its own names, and the endings of those it names after the
#: experiment (``<name>.md``, ...): a name whose report file is one of the run's own is refused.
RUN_FILES = (
    "results.json",
    "per_probe.csv",
    "scores.npz",
    "world.csv",
    "report.html",
    *(
        f"{fig}.{ext}"
        for fig in ("cmc", "roc", "det", "per_illumination", "speed_accuracy")
        for ext in ("png", "svg")
    ),
)
REPORT_ENDINGS = (".md", ".csv", "_cells.csv", ".tex", "_lee2005.md", "_lee2005.csv")

_TOP = (
    "name",
    "description",
    "protocol",
    "recognizers",
    "model",
    "fit",
    "render",
    "report",
    "run",
    "sweep",
    "oracle",
)  # [sweep]: read by shbmm.studies.stability
_MODEL = {
    "exemplars": "n_exemplars",
    "resolution": "resolution",
    "order": "order",
    "n_shape": "n_shape",
    "n_shb": "n_shb",
}
#: Most subject-bootstrap resamples per cell (``[report] bootstrap``): 100 times the default;
#: the replicate accuracies of every cell are held at once.
MAX_BOOTSTRAP = 100_000

#: Most resamples x subjects (``[report] bootstrap`` x the protocol's subjects): the
#: multinomial draws of the bootstrap, which set its time (and, per chunk, its memory).
MAX_BOOTSTRAP_DRAWS = 10**8

#: Most ranks of the CMC curve (``[report] cmc_rank``).
MAX_CMC_RANK = 1_000

#: Most worker processes (``[run] workers``): each is a Python process holding the model.
MAX_WORKERS = 1_024

_REPORT = {
    "paper": (partial(check_choice, allowed=("table1", "lee2005", "none")), "table1"),
    "bootstrap": (partial(check_int, low=1, high=MAX_BOOTSTRAP), 1000),
    "seed": (partial(check_int, low=0), 0),
    "cmc_rank": (partial(check_int, low=1, high=MAX_CMC_RANK), 10),
}
_RUN = ("workers",)


@dataclasses.dataclass(frozen=True)
class Experiment:
    """A parsed, validated experiment file (see the module docstring).

    Attributes
    ----------
    name : str
    description : str
    path : Path
        The experiment file.
    protocol : Protocol
        The protocol it names, loaded and validated (``protocol.path`` is its file).
    recognizers : tuple of str
        ``"<preset>/<metric>"``, the metric filled in where the file left it out.
    model : dict
        Keywords of :func:`shbmm.model.build_model` (``exemplars`` as ``n_exemplars``).
    fit : FitSettings
    render : RenderOptions
    report : dict
        ``paper, bootstrap, seed, cmc_rank``, defaults filled in.
    workers : int
    sha256 : str
        Of the experiment file's bytes.
    auto : dict, optional
        ``[model] auto``: ``sweep`` (path), ``tolerance``, ``recognizer``; the model is chosen
        when the experiment runs (:mod:`shbmm.studies.modelorder`); ``model`` is then the
        sweep's base model.
    oracle : Oracles
        The stages the fit is given the truth of (``[oracle]``; default none).
    """

    name: str
    path: Path
    protocol: Protocol
    recognizers: tuple[str, ...]
    model: dict
    fit: FitSettings
    render: RenderOptions
    report: dict
    workers: int
    sha256: str
    description: str = ""
    auto: dict | None = None
    oracle: Oracles = dataclasses.field(default_factory=Oracles)


def parse_recognizer(source, key: str, spec) -> str:
    """``"<preset>[/<metric>]"`` -> ``"<preset>/<metric>"``."""
    check_str(source, key, spec, what="a string '<recognizer>' or '<recognizer>/<metric>'")
    base, slash, metric = spec.partition("/")
    if base not in RECOGNIZERS:
        fail(source, key, f"unknown recognizer {spec!r}", sorted(RECOGNIZERS))
    allowed = RECOGNIZERS[base].metrics or METRICS
    if slash and metric not in allowed:
        fail(source, key, f"unknown metric {metric!r} in {spec!r}", allowed)
    return f"{base}/{metric or RECOGNIZERS[base].metric}"


def parse_dataclass(path, doc, table: str, cls):
    """``cls(**doc[table])``, the dataclass's own error re-raised as the file's."""
    fields = [f.name for f in dataclasses.fields(cls)]
    values = check_table(path, table, doc.get(table, {}), fields)
    try:
        return cls(**values)
    except ConfigError as exc:
        raise exc.within(path, table) from None


def _model(path, doc, fit: FitSettings) -> dict:
    """``[model]`` as build_model keywords, validated, and ``fit`` checked against it."""
    if isinstance(doc.get("model"), dict) and "bfm" in doc["model"]:  # exemplars from a BFM
        from shbmm.data.bfm import bfm_model_args

        model = bfm_model_args(path, doc["model"])
        prov = {
            "order": model["order"],
            "n_shb": model["n_shb"] or model["n_exemplars"] - 1,
            "n_shape": model["n_shape"] or model["n_exemplars"] - 1,
        }
    else:
        table = check_table(path, "model", doc.get("model", {}), _MODEL)
        model = {_MODEL[k]: v for k, v in table.items()}
        try:
            prov = model_provenance(**model)
        except ConfigError as exc:
            raise exc.within(path, "model", rename={v: k for k, v in _MODEL.items()}) from None
    limits = (
        ("order", prov["order"], "SH order"),
        ("n_beta", prov["n_shb"], "n_shb"),
        ("n_alpha", prov["n_shape"], "n_shape"),
    )
    for field, most, what in limits:
        value = getattr(fit, field)
        if value is not None and value > most:
            fail(path, f"fit.{field}", f"expected at most the model's {what} {most}, got {value}")
    return model


def model_and_fit(path, doc: dict) -> tuple[dict, FitSettings]:
    """``[model]`` (build_model keywords) and ``[fit]`` of a parsed experiment document,
    validated as :func:`load_experiment` does (errors name ``path`` and the dotted key)."""
    fit = parse_dataclass(path, doc, "fit", FitSettings)
    return _model(path, doc, fit), fit


def _protocol(path: Path, value, data=None) -> Protocol:
    check_str(path, "protocol", value, what="a path to a protocol file")
    file = (path.parent / value).resolve()
    if not file.is_file():
        fail(path, "protocol", f"no protocol file {str(file)!r}")
    return load_protocol(file, data=data)


def _deep_recognizers(path, recognizers) -> None:
    """A deep baseline needs dlib and its models: checked now, not after every fit."""
    for i, name in enumerate(recognizers):
        if RECOGNIZERS[name.partition("/")[0]].features in DEEP_KINDS:
            require_dlib(path, f"recognizers[{i}]", f"{name!r}: ")


def _world_recognizers(path, recognizers, protocol: Protocol) -> None:
    """A learned recognizer needs the protocol's ``[world]`` (for a same-pose one, with the
    gallery poses)."""
    for i, name in enumerate(recognizers):
        spec = RECOGNIZERS[name.partition("/")[0]]
        if spec.learn is None:
            continue
        if protocol.world is None:
            fail(
                path,
                f"recognizers[{i}]",
                f"{name!r} learns on a world set; the protocol {protocol.source} has no [world]",
            )
        lacking = [p for p in protocol.gallery_poses if p not in protocol.world.poses]
        if spec.same_pose and lacking:
            fail(
                path,
                f"recognizers[{i}]",
                f"{name!r} learns per gallery pose; the [world] of "
                f"{protocol.source} has no images in {lacking}",
            )


def load_experiment(
    path: str | os.PathLike, *, extra: tuple = (), data: str | os.PathLike | None = None
) -> Experiment:
    """Read and validate an experiment TOML file, and the protocol file it names.

    Parameters
    ----------
    path : path-like
        The file, or the name of a shipped experiment (``shbmm list``:
        :func:`shbmm.experiment.shipped.resolve_experiment`).
    extra : tuple of str
        Further top-level keys allowed (a caller's own, validated by it: a sweep's ``sweep``).
    data : path-like, optional
        The data set's folder (or manifest) in place of the protocol's ``[data] path``
        (:func:`shbmm.experiment.protocol.load_protocol`).

    Returns
    -------
    Experiment

    Raises
    ------
    ValueError
        One line, ``<file>: <dotted.key>: <problem>[; allowed: ...]``, for the first problem
        found in the experiment file (or in its protocol file, which the line then names).
    """
    path = resolve_experiment(path)  # a path, or a shipped experiment's name: "quick"
    doc, raw = load_toml(path)
    return parse_experiment(doc, raw, path, extra=extra, data=data)


def experiment_from(
    source: str | dict, *, folder: str | os.PathLike | None = None, data=None
) -> Experiment:
    """An experiment from a TOML text or a dict of its tables (a notebook's, built in code).

    Parameters
    ----------
    source : str or dict
        The experiment file's text, or the dict ``tomllib`` would read from it.
    folder : path-like, optional
        Where its relative paths (``protocol``) start (default the working directory).
    data : path-like, optional
        As for :func:`load_experiment`.

    Raises
    ------
    ValueError
        One line as :func:`load_experiment`'s, naming ``<string>`` or ``<dict>`` as the file.
    """
    base = Path(folder) if folder is not None else Path.cwd()
    if isinstance(source, str):
        path, raw = base / "<string>", source.encode("utf-8")
        try:
            doc = tomllib.loads(source)
        except tomllib.TOMLDecodeError as exc:
            fail(path, "<file>", f"not valid TOML: {exc}")
    elif isinstance(source, dict):
        path, doc = base / "<dict>", source
        raw = json.dumps(doc, sort_keys=True, default=str).encode("utf-8")  # its identity
    else:
        fail(None, "experiment", f"expected TOML text or a dict, got {type(source).__name__}")
    return parse_experiment(doc, raw, path, data=data)


def parse_experiment(doc: dict, raw: bytes, path: Path, *, extra: tuple = (), data=None):
    """Validate an experiment's tables ``doc`` (read from ``path``, its bytes ``raw``) and read
    the protocol it names: :func:`load_experiment` after the file is read."""
    check_table(path, "", doc, _TOP + tuple(extra), required=("name", "protocol", "recognizers"))
    name = check_name(path, "name", doc["name"])
    clash = sorted({f"{name}{end}" for end in REPORT_ENDINGS} & set(RUN_FILES))
    if clash:
        fail(path, "name", f"{name!r} would name report files the run writes itself: {clash}")
    description = check_str(path, "description", doc.get("description", ""))
    recognizers = check_list(
        path, "recognizers", doc["recognizers"], item=parse_recognizer, min_len=1, unique=True
    )
    fit = parse_dataclass(path, doc, "fit", FitSettings)
    render = parse_dataclass(path, doc, "render", RenderOptions)
    oracle = parse_dataclass(path, doc, "oracle", Oracles)
    auto = isinstance(doc.get("model"), dict) and "auto" in doc["model"]  # a sweep's choice
    model = None if auto else _model(path, doc, fit)
    report = check_table(path, "report", doc.get("report", {}), _REPORT)
    report = {
        k: check(path, f"report.{k}", report.get(k, default))
        for k, (check, default) in _REPORT.items()
    }
    run = check_table(path, "run", doc.get("run", {}), _RUN)
    workers = check_int(path, "run.workers", run.get("workers", 1), low=1, high=MAX_WORKERS)
    protocol = _protocol(path, doc["protocol"], data)
    draws = report["bootstrap"] * len(protocol.subjects)
    if draws > MAX_BOOTSTRAP_DRAWS:
        fail(
            path,
            "report.bootstrap",
            f"{report['bootstrap']} resamples of {len(protocol.subjects)} subjects make "
            f"{draws} draws, more than {MAX_BOOTSTRAP_DRAWS}",
        )
    if auto:
        auto, model = parse_auto(path, doc, fit, render, protocol)
    if "bfm" in model and protocol.data is None:
        fail(
            path,
            "model.bfm",
            "a BFM-built model fits images on disk; the protocol's dataset "
            f"{protocol.dataset!r} renders synthetic faces on the grid mesh",
        )
    if oracle.active and protocol.data is not None:
        fail(
            path,
            "oracle",
            "oracle fits take their truth from synthetic renders; the protocol's "
            f"dataset {protocol.dataset!r} is images on disk",
        )
    for key in ("image_size", "mesh"):
        if getattr(render, key) is not None and protocol.data is not None:
            fail(
                path,
                f"render.{key}",
                "sets how synthetic faces are rendered; the protocol's "
                f"dataset {protocol.dataset!r} is images on disk",
            )
    own = model.get("resolution", 113)  # the model's mesh (build_model's default)
    if oracle.active and render.mesh not in (None, own):
        fail(
            path,
            "render.mesh",
            f"oracle fits take the truth on the model's own mesh ({own} columns); leave it out",
        )
    _world_recognizers(path, recognizers, protocol)
    _deep_recognizers(path, recognizers)
    return Experiment(
        name=name,
        path=path,
        protocol=protocol,
        recognizers=tuple(recognizers),
        model=model,
        fit=fit,
        render=render,
        report=report,
        workers=workers,
        sha256=hashlib.sha256(raw).hexdigest(),
        description=description,
        auto=auto or None,
        oracle=oracle,
    )


#: Axis -> the experiment-file keys (``table.key``) its value sets.
AXES = {
    "order": ("model.order", "fit.order"),
    "n_beta": ("fit.n_beta",),
    "n_alpha": ("fit.n_alpha",),
    "resolution": ("model.resolution",),
    "exemplars": ("model.exemplars",),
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
        render = _render(parse_dataclass(path, changed, "render", RenderOptions), rig)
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
    path = resolve_experiment(path)  # or a shipped one's name: "model_order"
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
    rec = parse_recognizer(path, "model.auto.recognizer", auto.get("recognizer", names[0]))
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
