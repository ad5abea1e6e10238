"""Experiment files: protocol + model + fit settings + recognizers + report.

An experiment TOML (eval/*.toml)::

    name = "quick"                            # letters, digits, _-. (the report's file name)
    protocol = "../protocols/quick.toml"     # relative to the experiment file
    recognizers = ["beta-nn/cosine", "delit-nn/correlation", "raw-pixels/correlation"]
    [model]                                   # keywords of shbmm.model.build_model, or
                                              # auto = { sweep = "model_order.toml", ... }
                                              # (shbmm.evaluation.modelorder.parse_auto)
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
    bootstrap = 1000                          # subject-bootstrap resamples per cell (>= 1)
    seed = 0                                  # of the bootstrap (>= 0)
    cmc_rank = 10                             # (>= 1)
    [run]
    workers = 2                               # joblib processes (>= 1)

:func:`load_experiment` checks everything a run will need before any image is rendered: every
key and value above, each recognizer ``"<preset>[/<metric>]"`` (preset and metric from
:data:`shbmm.recognize.RECOGNIZERS` and :data:`~shbmm.recognize.METRICS`, no recognizer twice),
a learned recognizer against the protocol's ``[world]``, the ``[fit]`` and ``[render]``
values by the dataclasses' own checks, the ``[model]`` values by
:func:`shbmm.model.model_provenance`, the fit settings against that model (SH order and
component counts), and the protocol file itself (:func:`~shbmm.evaluation.protocol.load_protocol`).
An error is one ``ValueError`` line naming the file and dotted key (``exp.toml: fit.floor:
expected a number >= 0, got -1``; a protocol error names the protocol file).
:func:`shbmm.evaluation.runner.run_experiment` runs it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
from functools import partial
from pathlib import Path

from shbmm._util.validation import (
    ConfigError,
    check_choice,
    check_int,
    check_list,
    check_name,
    check_str,
    check_table,
    fail,
    load_toml,
)
from shbmm.evaluation.protocol import Protocol, load_protocol
from shbmm.fitting.fit import FitSettings
from shbmm.fitting.oracle import Oracles
from shbmm.model import model_provenance
from shbmm.recognize import METRICS, RECOGNIZERS
from shbmm.scene.render import RenderOptions

__all__ = ["Experiment", "load_experiment", "model_and_fit"]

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
)  # [sweep]: read by shbmm.evaluation.stability
_MODEL = {
    "exemplars": "n_exemplars",
    "resolution": "resolution",
    "order": "order",
    "n_shape": "n_shape",
    "n_shb": "n_shb",
}
_REPORT = {
    "paper": (partial(check_choice, allowed=("table1", "lee2005", "none")), "table1"),
    "bootstrap": (partial(check_int, low=1), 1000),
    "seed": (partial(check_int, low=0), 0),
    "cmc_rank": (partial(check_int, low=1), 10),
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
        when the experiment runs (:mod:`shbmm.evaluation.modelorder`); ``model`` is then the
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


def _recognizer(source, key: str, spec) -> str:
    """``"<preset>[/<metric>]"`` -> ``"<preset>/<metric>"``."""
    check_str(source, key, spec, what="a string '<recognizer>' or '<recognizer>/<metric>'")
    base, slash, metric = spec.partition("/")
    if base not in RECOGNIZERS:
        fail(source, key, f"unknown recognizer {spec!r}", sorted(RECOGNIZERS))
    allowed = RECOGNIZERS[base].metrics or METRICS
    if slash and metric not in allowed:
        fail(source, key, f"unknown metric {metric!r} in {spec!r}", allowed)
    return f"{base}/{metric or RECOGNIZERS[base].metric}"


def _dataclass(path, doc, table: str, cls):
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
    fit = _dataclass(path, doc, "fit", FitSettings)
    return _model(path, doc, fit), fit


def _protocol(path: Path, value) -> Protocol:
    check_str(path, "protocol", value, what="a path to a protocol file")
    file = (path.parent / value).resolve()
    if not file.is_file():
        fail(path, "protocol", f"no protocol file {str(file)!r}")
    return load_protocol(file)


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


def load_experiment(path: str | os.PathLike, *, extra: tuple = ()) -> Experiment:
    """Read and validate an experiment TOML file, and the protocol file it names.

    Parameters
    ----------
    path : path-like
    extra : tuple of str
        Further top-level keys allowed (a caller's own, validated by it: a sweep's ``sweep``).

    Returns
    -------
    Experiment

    Raises
    ------
    ValueError
        One line, ``<file>: <dotted.key>: <problem>[; allowed: ...]``, for the first problem
        found in the experiment file (or in its protocol file, which the line then names).
    """
    path = Path(path)
    doc, raw = load_toml(path)
    check_table(path, "", doc, _TOP + tuple(extra), required=("name", "protocol", "recognizers"))
    name = check_name(path, "name", doc["name"])
    description = check_str(path, "description", doc.get("description", ""))
    recognizers = check_list(
        path, "recognizers", doc["recognizers"], item=_recognizer, min_len=1, unique=True
    )
    fit = _dataclass(path, doc, "fit", FitSettings)
    render = _dataclass(path, doc, "render", RenderOptions)
    oracle = _dataclass(path, doc, "oracle", Oracles)
    auto = isinstance(doc.get("model"), dict) and "auto" in doc["model"]  # a sweep's choice
    model = None if auto else _model(path, doc, fit)
    report = check_table(path, "report", doc.get("report", {}), _REPORT)
    report = {
        k: check(path, f"report.{k}", report.get(k, default))
        for k, (check, default) in _REPORT.items()
    }
    run = check_table(path, "run", doc.get("run", {}), _RUN)
    workers = check_int(path, "run.workers", run.get("workers", 1), low=1)
    protocol = _protocol(path, doc["protocol"])
    if auto:
        from shbmm.evaluation.modelorder import parse_auto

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
