"""Experiment files: protocol + model + fit settings + recognizers + report, run end to end.

An experiment TOML (eval/*.toml)::

    name = "quick"
    protocol = "../protocols/quick.toml"     # relative to the experiment file
    recognizers = ["beta-nn/cosine", "delit-nn/correlation", "raw-pixels/correlation"]
    [model]                                   # keywords of shbmm.model.build_model
    exemplars = 100
    [fit]                                     # fields of shbmm.fitting.fit.FitSettings
    [render]                                  # fields of shbmm.scene.render.RenderOptions
    [report]
    paper = "table1"                          # published numbers to print beside ours, or "none"
    bootstrap = 1000                          # subject-bootstrap resamples per cell
    seed = 0
    [run]
    workers = 2

:func:`run_experiment` builds or loads the model (cached), renders and fits every image (fits
cached), recognises every split's probes with every recognizer, and writes ``results.json``
(schema 1, DESIGN.md), ``per_probe.csv``, the tables and figures of :mod:`shbmm.evaluation.report`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import platform
import time
import tomllib
from pathlib import Path

import numpy as np
import pandas as pd

from shbmm import __version__
from shbmm._util.io import atomic_write
from shbmm._util.provenance import cache_root, git_revision, machine
from shbmm.fitting.fit import FitSettings
from shbmm.model import cached_model_path, load_model
from shbmm.scene.render import RenderOptions

__all__ = ["Experiment", "load_experiment", "run_experiment"]

_TOP = {"name", "description", "protocol", "recognizers", "model", "fit", "render", "report", "run"}
_MODEL = {"exemplars", "resolution", "order", "n_shape", "n_shb"}
_REPORT = {"paper", "bootstrap", "seed", "cmc_rank"}
_RUN = {"workers"}


@dataclasses.dataclass(frozen=True)
class Experiment:
    """A parsed experiment file (see the module docstring)."""

    name: str
    path: Path
    protocol: Path
    recognizers: tuple[str, ...]
    model: dict
    fit: FitSettings
    render: RenderOptions
    report: dict
    workers: int
    sha256: str


def _fail(path, key, msg):
    raise ValueError(f"{path}: {key}: {msg}")


def _table(doc, key, allowed, path):
    t = doc.get(key, {})
    if not isinstance(t, dict):
        _fail(path, key, "expected a table")
    bad = sorted(set(t) - set(allowed))
    if bad:
        _fail(path, f"{key}.{bad[0]}", f"unknown key; allowed: {', '.join(sorted(allowed))}")
    return t


def load_experiment(path: str | os.PathLike) -> Experiment:
    """Read and validate an experiment TOML; ValueError naming the file and dotted key."""
    from shbmm.recognize import RECOGNIZERS

    path = Path(path)
    try:
        raw = path.read_bytes()
        doc = tomllib.loads(raw.decode())
    except FileNotFoundError:
        raise ValueError(f"{path}: experiment file not found") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: not valid TOML ({exc})") from None
    bad = sorted(set(doc) - _TOP)
    if bad:
        _fail(path, bad[0], f"unknown key; allowed: {', '.join(sorted(_TOP))}")
    for key in ("name", "protocol", "recognizers"):
        if key not in doc:
            _fail(path, key, "missing")
    protocol = (path.parent / doc["protocol"]).resolve()
    recs = doc["recognizers"]
    if not isinstance(recs, list) or not recs:
        _fail(path, "recognizers", "expected a non-empty list like ['beta-nn/cosine']")
    for r in recs:
        base = str(r).split("/")[0]
        if base not in RECOGNIZERS:
            _fail(path, "recognizers", f"unknown recognizer {r!r}; allowed: {sorted(RECOGNIZERS)}")
    model = _table(doc, "model", _MODEL, path)
    model = {("n_exemplars" if k == "exemplars" else k): v for k, v in model.items()}
    fields = {f.name for f in dataclasses.fields(FitSettings)}
    fit = _table(doc, "fit", fields, path)
    rfields = {f.name for f in dataclasses.fields(RenderOptions)}
    render = _table(doc, "render", rfields, path)
    report = {"paper": "table1", "bootstrap": 1000, "seed": 0, "cmc_rank": 10}
    report |= _table(doc, "report", _REPORT, path)
    if report["paper"] not in ("table1", "none"):
        _fail(path, "report.paper", "expected 'table1' or 'none'")
    run = _table(doc, "run", _RUN, path)
    workers = run.get("workers", 1)
    if not isinstance(workers, int) or workers < 1:
        _fail(path, "run.workers", f"expected a positive integer, got {workers!r}")
    return Experiment(
        name=str(doc["name"]),
        path=path,
        protocol=protocol,
        recognizers=tuple(map(str, recs)),
        model=model,
        fit=FitSettings(**fit),
        render=RenderOptions(**render),
        report=report,
        workers=workers,
        sha256=hashlib.sha256(raw).hexdigest(),
    )


def _features(kind: str, feats, model, idx) -> np.ndarray:
    """Feature matrix of the images ``idx`` for a recognizer's feature kind."""
    from shbmm.recognize import delit_features

    kb, ks = feats.beta.shape[1], feats.alpha.shape[1]
    if kind == "beta":  # in units of the prior SD: the model's own metric for β
        return feats.beta[idx] / model.shb_sigma[:kb]
    if kind == "beta_alpha":  # both whitened by their PCA SDs, so neither dominates by units
        return np.hstack(
            [feats.beta[idx] / model.shb_sigma[:kb], feats.alpha[idx] / model.shape_sigma[:ks]]
        )
    if kind == "delit":
        return delit_features(feats.delit[idx])
    return feats.raw[idx].astype(np.float32)  # already flattened (m, H*W) images


def recognise(exp: Experiment, splits, table: pd.DataFrame, feats, model) -> pd.DataFrame:
    """Per-probe results of every recognizer on every split."""
    from shbmm.evaluation.metrics import true_rank
    from shbmm.recognize import RECOGNIZERS, make_recognizer

    row_of = feats.index()
    subj = table.set_index("image_id")["subject"]
    out = []
    for spec in exp.recognizers:
        base, _, metric = spec.partition("/")
        info = RECOGNIZERS[base]
        metric = metric or info.metric
        whitened = metric == "mahalanobis" and info.features in ("beta", "beta_alpha")
        for sp in splits:
            probes = sp.probes
            if base == "delit-nn" and "pose" in sp.gallery_conditions:
                # same pose only, as the paper; "delit-nn-any-pose" compares across poses
                probes = probes[probes["pose"] == sp.gallery_conditions["pose"]]
            if probes.empty:
                continue
            gi = [row_of[i] for i in sp.gallery["image_id"]]
            pi = [row_of[i] for i in probes["image_id"]]
            xg = _features(info.features, feats, model, gi)
            # β features are whitened by the PCA SDs already: Mahalanobis is Euclidean on them
            params = {"scale": np.ones(xg.shape[1])} if whitened else {}
            rec = make_recognizer(base, metric=metric, **params)
            t = time.perf_counter()
            gallery_labels = subj.loc[sp.gallery["image_id"]].to_numpy()
            rec.fit(xg, gallery_labels)
            dist = rec.decision_distances(_features(info.features, feats, model, pi))
            labels = subj.loc[probes["image_id"]].to_numpy()
            ranks = true_rank(dist, rec.labels_, labels)
            ms = 1e3 * (time.perf_counter() - t) / len(pi)
            best = np.nanargmin(np.where(np.isnan(dist), np.inf, dist), axis=1)
            for j, (_, p) in enumerate(probes.iterrows()):
                out.append(
                    {
                        "recognizer": f"{base}/{metric}",
                        "split": sp.name,
                        "group": sp.group,
                        **{f"gallery_{k}": v for k, v in sp.gallery_conditions.items()},
                        "probe": p["image_id"],
                        "subject": p["subject"],
                        **{
                            f"probe_{k}": p[k]
                            for k in ("pose", "illumination", "kind", "subset")
                            if k in p
                        },
                        "predicted": rec.labels_[best[j]],
                        "rank": int(ranks[j]),
                        "correct": bool(ranks[j] == 1),
                        "distance": float(dist[j, best[j]]),
                        "ms_per_probe": ms,
                    }
                )
    return pd.DataFrame(out)


def summarise(exp: Experiment, protocol, per_probe: pd.DataFrame, feats) -> dict:
    """The results.json document (schema 1) from per-probe rows."""
    from shbmm.evaluation.metrics import bootstrap_ci

    rows = [f"gallery_{c}" for c in protocol.cells_rows]
    cols = [f"probe_{c}" for c in protocol.cells_cols]
    recs = {}
    fit_ms = 1e3 * float(np.median(feats.fit_seconds))
    for spec, g in per_probe.groupby("recognizer", sort=False):
        cells = []
        for key, c in g.groupby(rows + cols, sort=False):
            key = key if isinstance(key, tuple) else (key,)
            lo, hi = bootstrap_ci(
                c,
                correct="correct",
                subject="subject",
                n_boot=exp.report["bootstrap"],
                seed=exp.report["seed"],
            )
            cells.append(
                {
                    "gallery": {r[8:]: _py(v) for r, v in zip(rows, key[: len(rows)], strict=True)},
                    "probe": {r[6:]: _py(v) for r, v in zip(cols, key[len(rows) :], strict=True)},
                    "accuracy": float(c["correct"].mean()),
                    "ci95": [float(lo), float(hi)],
                    "n_probes": len(c),
                    "ms_per_probe": float(c["ms_per_probe"].mean()),
                }
            )
        seen = list(pd.unique(g.filter(regex="^(gallery|probe)_").astype(str).to_numpy().ravel()))
        cells.sort(key=lambda c: _order([*c["gallery"].values(), *c["probe"].values()], seen))
        recs[spec] = {
            "cells": cells,
            "timing": {
                "fit_ms_per_image": fit_ms,
                "match_ms_per_probe": float(g["ms_per_probe"].mean()),
            },
        }
    _paired_tests(recs, per_probe, rows + cols)
    skipped = [
        {"image": i, "reason": r}
        for i, r, c in zip(feats.image_ids, feats.reasons, feats.converged, strict=True)
        if not c
    ]
    return {"schema_version": 1, "experiment": exp.name, "recognizers": recs, "skipped": skipped}


#: The paper's nearest-neighbour choice: plain Euclidean distance ("the closest").
REFERENCE_METRIC = "euclidean"


def _paired_tests(recs: dict, per_probe: pd.DataFrame, keys: list[str]) -> None:
    """Add McNemar's test against ``<base>/euclidean`` to each cell of the other metrics."""
    from shbmm.evaluation.metrics import mcnemar

    for spec, rec in recs.items():
        base, _, metric = spec.partition("/")
        ref = f"{base}/{REFERENCE_METRIC}"
        if metric == REFERENCE_METRIC or ref not in recs:
            continue
        a = per_probe[per_probe["recognizer"] == ref].set_index(["split", "probe"])
        b = per_probe[per_probe["recognizer"] == spec].set_index(["split", "probe"])
        ref_ok = a[["correct"]].rename(columns={"correct": "correct_ref"})
        joined = b[[*keys, "correct"]].join(ref_ok, how="inner")
        groups = {
            tuple(map(str, k if isinstance(k, tuple) else (k,))): g
            for k, g in joined.groupby(keys, sort=False)
        }
        for cell in rec["cells"]:
            key = tuple(map(str, [*cell["gallery"].values(), *cell["probe"].values()]))
            if key not in groups:
                continue
            grp = groups[key]
            t = mcnemar(grp["correct_ref"].to_numpy(), grp["correct"].to_numpy())
            cell["mcnemar"] = {
                "reference": ref,
                "b": int(t["b"]),
                "c": int(t["c"]),
                "p_value": float(t["p_value"]),
                "method": t["method"],
            }


def _order(values: list, seen: list[str]) -> tuple:
    """Sort key of a cell: numbers numerically, names in the order they first appear."""
    return tuple(
        (0, float(v))
        if isinstance(v, int | float) and not isinstance(v, bool)
        else (1, float(seen.index(str(v)) if str(v) in seen else len(seen)))
        for v in values
    )


def _py(v):
    return v.item() if isinstance(v, np.generic) else v


def run_experiment(
    exp: Experiment,
    out: str | os.PathLike,
    *,
    cache: str | os.PathLike | None = None,
    workers: int | None = None,
    progress=None,
) -> dict:
    """Run an experiment end to end and write its results under ``out``; returns results.json."""
    from shbmm.evaluation.protocol import image_table, load_protocol, splits
    from shbmm.evaluation.report import PAPER_TABLE1, write_tables
    from shbmm.evaluation.runner import compute_features

    t0 = time.perf_counter()
    protocol = load_protocol(exp.protocol)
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
    results["provenance"] = {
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
        "workers": n_workers,
        "images": len(table),
        "fits_cached": int(feats.cached.sum()),
        "seconds": {"images_and_fits": t_fit, "total": time.perf_counter() - t0},
    }
    out = Path(out)
    atomic_write(out / "results.json", json.dumps(results, indent=1, sort_keys=False))
    atomic_write(out / "per_probe.csv", per_probe.to_csv(index=False))
    paper = PAPER_TABLE1 if exp.report["paper"] == "table1" else None
    write_tables(results, per_probe, out, stem=exp.name, paper=paper)
    return results
