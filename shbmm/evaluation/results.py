"""Per-probe results and the results.json document.

:func:`recognise` runs every recognizer of an experiment on every split, on the features the
runner computed (built by :mod:`shbmm.recognize.features`), and gives one row per probe;
:func:`summarise` turns the rows into the cells of results.json (schema 1; the contract is
``shbmm/evaluation/results.schema.json``): accuracy, subject-bootstrap interval, the gate's
Wilson interval on the effective number of probes and McNemar's paired test against
:data:`REFERENCE_METRIC`.
"""

from __future__ import annotations

import time
from types import SimpleNamespace
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from shbmm._util.io import release
from shbmm._util.validation import fail
from shbmm.evaluation.distcache import cached_distances, distance_key
from shbmm.evaluation.metrics import bootstrap_ci, clustered_ci, mcnemar, true_rank
from shbmm.evaluation.scores import ScoreBlock
from shbmm.recognize import (
    CROP_KINDS,
    RECOGNIZERS,
    NearestNeighborRecognizer,
    baseline_features,
    beta_alpha_features,
    beta_features,
    delit_features,
    make_recognizer,
)

if TYPE_CHECKING:
    from shbmm.evaluation.experiment import Experiment
    from shbmm.evaluation.featuretable import Features

__all__ = ["REFERENCE_METRIC", "recognise", "summarise"]

#: Probes whose distances are computed together (bounds the temporaries of NaN-aware metrics:
#: about 6 arrays of ``PROBE_CHUNK`` × features).
PROBE_CHUNK = 2048

#: The paper's nearest-neighbour choice: plain Euclidean distance ("the closest").
REFERENCE_METRIC = "euclidean"


def _feature_matrices(kinds, feats: Features, model) -> dict[str, np.ndarray]:
    """Features of every image for each feature kind, by the builders of shbmm.recognize.

    Returns
    -------
    dict
        Kind -> (m, d) matrix, rows as ``feats.image_ids``: ``beta`` (m, kb) and ``beta_alpha``
        (m, kb + ks) whitened by the model's PCA SDs, ``delit`` (m, n), ``raw`` (m, H*W).
    """
    out = {}
    for kind in set(kinds):
        if kind == "beta":
            out[kind] = beta_features(feats.beta, model.shb_sigma)
        elif kind == "beta_alpha":
            rows = [SimpleNamespace(beta=b, alpha=a) for b, a in zip(feats.beta, feats.alpha,
                                                                     strict=True)]  # fmt: skip
            out[kind] = beta_alpha_features(rows, model.shb_sigma, model.shape_sigma)
        elif kind == "delit":
            out[kind] = delit_features(feats.delit)
        elif kind in CROP_KINDS:  # the 2-D baselines, on similarity-aligned crops
            out[kind] = baseline_features(kind, feats.raw, feats.anchors)
        else:  # the images, already flattened to rows as raw_pixel_features does
            out[kind] = np.asarray(feats.raw, dtype=np.float32)
    return out


def recognise(exp: Experiment, splits, table: pd.DataFrame, feats: Features, model, *,
              cache=None, scores: list | None = None,
              learned: dict | None = None) -> pd.DataFrame:  # fmt: skip
    """Per-probe results of every recognizer of ``exp`` on every split.

    Parameters
    ----------
    exp : Experiment
        Its ``recognizers`` (``"<preset>/<metric>"``).
    splits : list of Split
    table : pandas.DataFrame
        The image table (``image_id``, ``subject``).
    feats : Features
        Of every image of ``table``.
    model : SHBMM
        For the PCA SDs that whiten β and α.
    cache : path-like, optional
        Cache folder: each recognizer's distances over all its splits are read from it when
        computed before for the same images (:mod:`shbmm.evaluation.distcache`), else stored.
    scores : list, optional
        Receives a :class:`~shbmm.evaluation.scores.ScoreBlock` (similarities, ``-distance``)
        per recognizer and split.
    learned : dict, optional
        ``(name, pose) -> WorldRecognizer`` learned on a world set
        (:func:`shbmm.evaluation.world.fit_world`), needed by the learned presets: their
        features are the learner's, and their metric takes its weights.

    Returns
    -------
    pandas.DataFrame
        One row per (recognizer, split, probe): ``recognizer, split, group, gallery_<condition>,
        probe, subject, probe_<condition>, predicted, rank, correct, distance, ms_per_probe``.
        A preset with ``same_pose`` compares each gallery only with probes of its pose.
    """
    row_of = feats.index()
    subj = table.set_index("image_id")["subject"]
    specs = [(name, RECOGNIZERS[name.partition("/")[0]]) for name in exp.recognizers]
    features = _feature_matrices([info.features for _, info in specs], feats, model)
    out = []
    for name, info in specs:
        base, _, metric = name.partition("/")
        metric = metric or info.metric
        x = features[info.features]
        # β features are whitened by the PCA SDs already: Mahalanobis is Euclidean on them
        params = {"scale": np.ones(x.shape[1])} if metric == "mahalanobis" and info.whitened else {}
        jobs = []
        for sp in splits:
            probes = sp.probes
            if info.same_pose and "pose" in sp.gallery_conditions:
                probes = probes[probes["pose"] == sp.gallery_conditions["pose"]]
            if not probes.empty:
                jobs.append((sp, probes))
        if info.gallery_learn is not None:  # learned on each split's gallery (Eigenfaces)
            out += _gallery_learned(f"{base}/{metric}", x, jobs, row_of, subj, scores)
            continue
        if info.learn is None:
            out += _recognise(f"{base}/{metric}", metric, params, x, jobs, row_of, subj,
                              (feats.keys, cache), scores)  # fmt: skip
            continue
        for pose in dict.fromkeys(_learned_pose(info, sp) for sp, _ in jobs):
            key = (f"{base}/{metric}", pose)
            if learned is None or key not in learned:
                fail(None, "learned", f"{name} learns on a world set; nothing learned for {key}")
            rec = learned[key]
            mine = [(sp, pr) for sp, pr in jobs if _learned_pose(info, sp) == pose]
            p = {k: v for k, v in rec.nn_params().items() if k != "metric"}
            rows = sorted({row_of[i] for sp, pr in mine
                           for i in (*sp.gallery["image_id"], *pr["image_id"])})  # fmt: skip
            learned_rows = rec.transform(x[rows])  # only the rows these splits compare
            xt = np.full((len(x), learned_rows.shape[1]), np.nan, learned_rows.dtype)
            xt[rows] = learned_rows
            # learned features depend on the world too: their distances are not cached
            out += _recognise(f"{base}/{metric}", metric, p, xt, mine, row_of, subj, ([], None),
                              scores)  # fmt: skip
    return pd.concat(out, ignore_index=True) if out else pd.DataFrame()


def _gallery_learned(name, x, jobs, row_of, subj, scores) -> list[pd.DataFrame]:
    """Per-probe rows of a preset whose learner is fitted on each split's gallery images."""
    base, _, metric = name.partition("/")
    out = []
    for sp, probes in jobs:
        g = [row_of[i] for i in sp.gallery["image_id"]]
        rec = make_recognizer(base, metric).learn(x[g], subj.loc[sp.gallery["image_id"]])
        rows = sorted({*g, *(row_of[i] for i in probes["image_id"])})
        learned_rows = rec.transform(x[rows])
        xt = np.full((len(x), learned_rows.shape[1]), np.nan, learned_rows.dtype)
        xt[rows] = learned_rows
        p = {k: v for k, v in rec.nn_params().items() if k != "metric"}
        out += _recognise(name, metric, p, xt, [(sp, probes)], row_of, subj, ([], None), scores)
    return out


def _learned_pose(info, sp):
    """The world pose a learned preset's state for this split was learned on (None: all)."""
    return sp.gallery_conditions.get("pose") if info.same_pose else None


def _recognise(name, metric, params, x, jobs, row_of, subj, cached,
               scores) -> list[pd.DataFrame]:  # fmt: skip
    """Per-probe rows of one recognizer (NN with ``metric`` and ``params`` on features ``x``)
    on its ``jobs`` (split, probes); ``cached`` as :func:`_shared_distances` takes it, and
    ``scores`` (a list or None) receives each split's :class:`ScoreBlock`."""
    out = []
    shared = _shared_distances(name, metric, params, x, jobs, row_of, subj, cached)
    for sp, probes in jobs:
        t = time.perf_counter()
        rec = NearestNeighborRecognizer(metric=metric, **params)
        rec.fit(x[[row_of[i] for i in sp.gallery["image_id"]]],
                subj.loc[sp.gallery["image_id"]].to_numpy())  # fmt: skip
        pi = [row_of[i] for i in probes["image_id"]]
        if shared is None:  # the metric depends on the gallery (its SDs): per split
            dist = rec.decision_distances(x[pi])
        else:
            dist = shared.take(sp.gallery["image_id"], probes["image_id"])
        ranks = true_rank(dist, rec.labels_, subj.loc[probes["image_id"]].to_numpy())
        if scores is not None:
            scores.append(ScoreBlock.from_distances(name, sp.name, probes["image_id"],
                                                    sp.gallery["image_id"], dist))  # fmt: skip
        ms = 1e3 * (time.perf_counter() - t) / len(pi)
        if shared is not None:
            ms += shared.ms_per_probe
        best = np.nanargmin(np.where(np.isnan(dist), np.inf, dist), axis=1)
        out.append(_rows(name, sp, probes, rec.labels_[best], ranks,
                         dist[np.arange(len(pi)), best], ms))  # fmt: skip
    return out


class _Distances:
    """Distances from every probe of a recognizer's splits to every gallery image of them,
    computed once (the per-probe work of a NaN-aware metric is then done once, not per split)."""

    def __init__(self, dist: np.ndarray, probes: list, gallery: list, seconds: float):
        self.dist = dist
        self.p_row = {k: i for i, k in enumerate(probes)}
        self.g_col = {k: j for j, k in enumerate(gallery)}
        self.ms_per_probe = 1e3 * seconds / max(len(probes), 1)

    def take(self, gallery_ids, probe_ids) -> np.ndarray:
        """(p, g) distances of these probes to these gallery images, in their order."""
        rows = [self.p_row[i] for i in probe_ids]
        cols = [self.g_col[i] for i in gallery_ids]
        return self.dist[np.ix_(rows, cols)]


def _shared_distances(name, metric, params, x, jobs, row_of, subj, cached) -> _Distances | None:
    """:class:`_Distances` of one recognizer over all its splits, or None when its metric
    depends on the gallery (Mahalanobis scaled by the gallery's own SDs).

    ``cached`` is ``(fit keys of the feature rows, cache folder)``: with both, the distances
    come from the distance cache when there (:func:`~shbmm.evaluation.distcache.cached_distances`).
    """
    if not jobs or (metric == "mahalanobis" and "scale" not in params):
        return None
    probes = list(dict.fromkeys(i for _, pr in jobs for i in pr["image_id"]))
    gallery = list(dict.fromkeys(i for sp, _ in jobs for i in sp.gallery["image_id"]))
    pi, gi = [row_of[i] for i in probes], [row_of[i] for i in gallery]

    def compute():  # probes in chunks: a memory-mapped matrix is read a chunk at a time
        rec = NearestNeighborRecognizer(metric=metric, **params)
        rec.fit(x[gi], subj.loc[gallery].to_numpy())
        out = np.empty((len(pi), len(gi)))
        for c in range(0, len(pi), PROBE_CHUNK):
            out[c:c + PROBE_CHUNK] = rec.decision_distances(x[pi[c:c + PROBE_CHUNK]])
            release(x)
        return out

    keys, cache = cached
    if not keys or cache is None:
        t = time.perf_counter()
        return _Distances(compute(), probes, gallery, time.perf_counter() - t)
    jsonable = {k: np.asarray(v).tolist() for k, v in params.items()}
    key = distance_key(name, jsonable, [keys[i] for i in pi], [keys[i] for i in gi])
    dist, seconds, _ = cached_distances(compute, key, (len(pi), len(gi)), cache)
    return _Distances(dist, probes, gallery, seconds)


def _rows(name, sp, probes, predicted, ranks, distance, ms) -> pd.DataFrame:
    """Per-probe rows of one recognizer on one split (columns as :func:`recognise` lists)."""
    n = len(probes)
    cols = [k for k in ("pose", "illumination", "kind", "subset") if k in probes]
    ranks = np.asarray(ranks).astype(int)
    return pd.DataFrame({
        "recognizer": [name] * n,
        "split": [sp.name] * n,
        "group": [sp.group] * n,
        **{f"gallery_{k}": [v] * n for k, v in sp.gallery_conditions.items()},
        "probe": probes["image_id"].to_numpy(),
        "subject": probes["subject"].to_numpy(),
        **{f"probe_{k}": probes[k].to_numpy() for k in cols},
        "predicted": np.asarray(predicted),
        "rank": ranks,
        "correct": ranks == 1,
        "distance": np.asarray(distance, dtype=float),
        "ms_per_probe": np.full(n, ms),
    })  # fmt: skip


def summarise(exp: Experiment, protocol, per_probe: pd.DataFrame, feats: Features) -> dict:
    """The results.json document (schema 1, ``results.schema.json``) from per-probe rows,
    without provenance.

    Parameters
    ----------
    exp : Experiment
        Its ``name`` and ``report`` (``bootstrap``, ``seed``).
    protocol : Protocol
        Its ``cells_rows`` / ``cells_cols`` make the cells.
    per_probe : pandas.DataFrame
        From :func:`recognise`.
    feats : Features
        For the fit times and the images not converged (``skipped``).

    Returns
    -------
    dict
        ``schema_version, experiment, recognizers, skipped``; each cell has the rank-1
        ``accuracy``, its subject-bootstrap ``ci95``, ``ci95_wilson`` (Wilson on the effective
        number of probes, :func:`~shbmm.evaluation.metrics.clustered_ci`: the gate's interval),
        ``n_probes``, ``ms_per_probe`` and, for a metric other than :data:`REFERENCE_METRIC` of a
        preset that also ran with it, ``mcnemar`` (a learned preset: against its ``unlearned``
        preset with that preset's default metric).
    """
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
            w_lo, w_hi, _ = clustered_ci(c["correct"].to_numpy(), c["subject"].to_numpy())
            cells.append(
                {
                    "gallery": {r[8:]: _py(v) for r, v in zip(rows, key[: len(rows)], strict=True)},
                    "probe": {r[6:]: _py(v) for r, v in zip(cols, key[len(rows) :], strict=True)},
                    "accuracy": float(c["correct"].mean()),
                    "ci95": [float(lo), float(hi)],
                    "ci95_wilson": [float(w_lo), float(w_hi)],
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


def _paired_tests(recs: dict, per_probe: pd.DataFrame, keys: list[str]) -> None:
    """Add McNemar's test against ``<base>/euclidean`` to each cell of the other metrics, and
    of a learned preset against its unlearned preset with that preset's default metric."""
    for spec, rec in recs.items():
        base, _, metric = spec.partition("/")
        ref = f"{base}/{REFERENCE_METRIC}"
        unlearned = RECOGNIZERS[base].unlearned if base in RECOGNIZERS else None
        if unlearned is not None:
            ref = f"{unlearned}/{RECOGNIZERS[unlearned].metric}"
        elif metric == REFERENCE_METRIC:
            continue
        if ref not in recs:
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
    """A numpy scalar as the Python value (for JSON)."""
    return v.item() if isinstance(v, np.generic) else v
