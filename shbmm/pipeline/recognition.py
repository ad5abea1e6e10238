"""Per-probe results: :func:`recognise` runs every recognizer of an experiment on every split,
on the features the runner computed (built by :mod:`shbmm.recognize.features`), and gives one
row per probe; :func:`shbmm.scoring.summary.summarise` turns them into results.json.
"""

from __future__ import annotations

import time
from functools import partial
from types import SimpleNamespace
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
import pandas as pd

from shbmm._util.io import is_mapped, release
from shbmm._util.validation import fail
from shbmm.pipeline.distcache import cached_distances, distance_key
from shbmm.pipeline.featcache import cached_rows
from shbmm.pipeline.featuretable import LARGE
from shbmm.recognize import (
    CROP_KINDS,
    DEEP_KINDS,
    DESCRIPTOR_SIZE,
    RECOGNIZERS,
    HarmonicSubspaceRecognizer,
    NearestNeighborRecognizer,
    baseline_features,
    beta_alpha_features,
    beta_features,
    deep_features,
    delit_features,
    make_recognizer,
    probe_samples,
)
from shbmm.scoring.metrics import true_rank
from shbmm.scoring.scores import ScoreBlock

if TYPE_CHECKING:
    from shbmm.experiment.config import Experiment
    from shbmm.pipeline.featuretable import Features

__all__ = ["recognise", "unused_arrays"]

#: The large fit-cache entry arrays (:data:`~shbmm.pipeline.featuretable.LARGE`) each feature
#: kind reads in :func:`_feature_matrices` (and :mod:`shbmm.pipeline.world`); others: none.
_KIND_ARRAYS = {
    "delit": ("delit",),
    "harmonic": ("samples", "inliers"),
    "harmonic_all": ("samples",),
    "raw": ("image",),
    **{kind: ("image",) for kind in (*CROP_KINDS, *DEEP_KINDS)},
}

#: Probes whose distances are computed together: at most ``PROBE_CHUNK``, and at most
#: ``PROBE_CHUNK_BYTES`` of their features unless the gallery has more rows. This bounds the
#: temporaries of NaN-aware metrics, about 6 arrays of a chunk's size; a chunk is not cut
#: below the gallery's rows, whose masks and centred rows every chunk redoes.
PROBE_CHUNK = 2048
PROBE_CHUNK_BYTES = 32 << 20


class _Samples:
    """Rows of vertex samples, NaN outside ``inliers`` (if given) as rows are read: the masked
    (m, n) matrix is never held whole."""

    def __init__(self, samples, inliers=None):
        self.samples, self.inliers = samples, inliers

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, rows) -> np.ndarray:
        keep = None if self.inliers is None else self.inliers[rows]
        return probe_samples(self.samples[rows], keep)


class _Sides(NamedTuple):
    """Features of a recognizer that describes gallery and probes differently (the harmonic
    subspace: the gallery's β, the probes' samples); rows as ``feats.image_ids``."""

    gallery: np.ndarray
    probes: _Samples


def unused_arrays(names) -> frozenset:
    """The large fit-cache entry arrays that no recognizer of ``names`` (``"<preset>/<metric>"``)
    reads: a run of them need not read those from the cache (a Table-1 run of the paper's
    recognizers skips the vertex samples and inlier flags)."""
    used = {
        a for n in names for a in _KIND_ARRAYS.get(RECOGNIZERS[n.partition("/")[0]].features, ())
    }
    return frozenset(LARGE) - used


def _feature_matrices(kinds, feats: Features, model) -> dict[str, np.ndarray]:
    """Features of every image for each feature kind, by the builders of shbmm.recognize.

    Returns
    -------
    dict
        Kind -> (m, d) matrix, rows as ``feats.image_ids``: ``beta`` (m, kb) and ``beta_alpha``
        (m, kb + ks) whitened by the model's PCA SDs, ``delit`` (m, n), ``raw`` (m, H*W); the
        harmonic kinds a :class:`_Sides` (gallery: β (m, kb) unwhitened; probes: the vertex
        samples (m, n), NaN where not sampled and, for ``harmonic``, where not an inlier).
    """
    out = {}
    for kind in set(kinds):
        if kind == "beta":
            out[kind] = beta_features(feats.beta, model.shb_sigma)
        elif kind == "beta_alpha":
            rows = [
                SimpleNamespace(beta=b, alpha=a)
                for b, a in zip(feats.beta, feats.alpha, strict=True)
            ]
            out[kind] = beta_alpha_features(rows, model.shb_sigma, model.shape_sigma)
        elif kind == "delit":
            out[kind] = delit_features(feats.delit)
        elif kind in ("harmonic", "harmonic_all"):
            keep = feats.inliers if kind == "harmonic" else None
            out[kind] = _Sides(np.asarray(feats.beta, np.float64), _Samples(feats.samples, keep))
        elif kind in CROP_KINDS:  # the 2-D baselines, on similarity-aligned crops
            out[kind] = baseline_features(kind, feats.raw, feats.anchors)
        elif kind in DEEP_KINDS:  # a pretrained descriptor on its own chip, by the same anchors
            out[kind] = deep_features(kind, feats.raw, feats.anchors)
        else:  # the images, already flattened to rows as raw_pixel_features does
            out[kind] = np.asarray(feats.raw, dtype=np.float32)
    return out


def recognise(
    exp: Experiment,
    splits,
    table: pd.DataFrame,
    feats: Features,
    model,
    *,
    cache=None,
    scores: list | None = None,
    learned: dict | None = None,
) -> pd.DataFrame:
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
        computed before for the same images (:mod:`shbmm.pipeline.distcache`), else stored.
    scores : list, optional
        Receives a :class:`~shbmm.scoring.scores.ScoreBlock` (similarities, ``-distance``)
        per recognizer and split.
    learned : dict, optional
        ``(name, pose) -> WorldRecognizer`` learned on a world set
        (:func:`shbmm.pipeline.world.fit_world`), needed by the learned presets: their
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
    features, build_ms = {}, {}
    for kind in dict.fromkeys(info.features for _, info in specs):  # each kind timed
        if kind in DEEP_KINDS and cache is not None and feats.keys:  # dearer than the fit
            features[kind], seconds = cached_rows(
                kind,
                lambda rows, kind=kind: deep_features(kind, feats.raw[rows], feats.anchors[rows]),
                feats.keys,
                DESCRIPTOR_SIZE,
                cache,
            )
            build_ms[kind] = 1e3 * seconds  # what each row took when it was computed
            continue
        t = time.perf_counter()
        features |= _feature_matrices([kind], feats, model)
        build_ms[kind] = 1e3 * (time.perf_counter() - t) / max(len(feats.image_ids), 1)
    out = []
    for name, info in specs:
        base, _, metric = name.partition("/")
        metric = metric or info.metric
        x = features[info.features]
        # a probe's features cost its fit (when they come from it) and their share of the build
        fit_ms = 1e3 * np.asarray(feats.fit_seconds, float) * info.needs_fit
        cost = {"features_ms": fit_ms + build_ms[info.features], "make": None}
        if isinstance(x, _Sides):
            cost["make"] = partial(
                HarmonicSubspaceRecognizer, mean_shb=model.mean_shb, shb_basis=model.shb_basis
            )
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
            out += _gallery_learned(f"{base}/{metric}", x, jobs, row_of, subj, scores, cost)
            continue
        if info.learn is None:
            out += _recognise(
                f"{base}/{metric}",
                metric,
                params,
                x,
                jobs,
                row_of,
                subj,
                (feats.keys, cache),
                scores,
                cost,
            )
            continue
        for pose in dict.fromkeys(_learned_pose(info, sp) for sp, _ in jobs):
            key = (f"{base}/{metric}", pose)
            if learned is None or key not in learned:
                fail(None, "learned", f"{name} learns on a world set; nothing learned for {key}")
            mine = [(sp, pr) for sp, pr in jobs if _learned_pose(info, sp) == pose]
            out += _learned_rows(
                f"{base}/{metric}", learned[key], x, mine, row_of, subj, scores, cost
            )
    return pd.concat(out, ignore_index=True) if out else pd.DataFrame()


def _take(x, rows):
    """``x[rows]``, a copy; a memory-mapped matrix's pages are given back after it is read
    (:func:`~shbmm._util.io.release`), and scattered rows are read ``_TAKE_ROWS`` at a time,
    released after each group: even a few scattered rows map megabytes of it. Rows spanning at
    most twice their number (a chunk of probes) are read at once."""
    maps = [a for a in (getattr(x, "samples", x), getattr(x, "inliers", None)) if a is not None]
    r = np.asarray(rows, dtype=np.int64)
    scattered = len(r) > _TAKE_ROWS and int(r.max() - r.min()) + 1 > 2 * len(r)
    step = _TAKE_ROWS if scattered and any(is_mapped(m) for m in maps) else max(len(r), 1)
    parts = []
    for a in range(0, max(len(rows), 1), step):  # _Samples: both its matrices
        parts.append(x[rows[a : a + step]])
        for m in maps:
            release(m)
    return parts[0] if len(parts) == 1 else np.concatenate(parts)


#: Rows :func:`_take` reads between two releases of a memory map's pages.
_TAKE_ROWS = 64


def _learned_rows(name, rec, x, jobs, row_of, subj, scores, cost) -> list[pd.DataFrame]:
    """Per-probe rows of a learned recognizer ``rec`` on its ``jobs``: only the rows these
    splits compare are projected, and the projection counts in their features' time
    (``cost``). Learned features depend on what was learned: their distances are not cached."""
    rows = sorted(
        {row_of[i] for sp, pr in jobs for i in (*sp.gallery["image_id"], *pr["image_id"])}
    )
    t = time.perf_counter()
    learned_rows = rec.transform(_take(x, rows))
    cost = cost | {
        "features_ms": cost["features_ms"] + 1e3 * (time.perf_counter() - t) / max(len(rows), 1)
    }
    xt = np.full((len(x), learned_rows.shape[1]), np.nan, learned_rows.dtype)
    xt[rows] = learned_rows
    p = {k: v for k, v in rec.nn_params().items() if k != "metric"}
    return _recognise(
        name, name.partition("/")[2], p, xt, jobs, row_of, subj, ([], None), scores, cost
    )


def _gallery_learned(name, x, jobs, row_of, subj, scores, cost) -> list[pd.DataFrame]:
    """Per-probe rows of a preset whose learner is fitted on each split's gallery images."""
    base, _, metric = name.partition("/")
    out = []
    for sp, probes in jobs:
        gallery = sp.gallery["image_id"]
        rec = make_recognizer(base, metric).learn(
            _take(x, [row_of[i] for i in gallery]), subj.loc[gallery]
        )
        out += _learned_rows(name, rec, x, [(sp, probes)], row_of, subj, scores, cost)
    return out


def _learned_pose(info, sp):
    """The world pose a learned preset's state for this split was learned on (None: all)."""
    return sp.gallery_conditions.get("pose") if info.same_pose else None


def _recognise(
    name, metric, params, x, jobs, row_of, subj, cached, scores, cost
) -> list[pd.DataFrame]:
    """Per-probe rows of one recognizer (NN with ``metric`` and ``params`` on features ``x``,
    or ``cost["make"]()``) on its ``jobs`` (split, probes); ``cached`` as
    :func:`_shared_distances` takes it, ``scores`` (a list or None) receives each split's
    :class:`ScoreBlock`, ``cost["features_ms"]`` is each feature row's time (ms).

    Times per probe row: ``ms_per_probe`` matching (ranking this split's distances, and the
    probe's share of computing them), ``enrol_ms_per_image`` (the recognizer's ``fit`` on the
    gallery, per gallery image), ``match_ms_per_pair`` (computing the distances, per pair),
    ``features_ms`` (the probe's own features) and ``distances_cached``."""
    out = []
    make = cost["make"] or partial(NearestNeighborRecognizer, metric=metric, **params)
    xg, xp = (x.gallery, x.probes) if isinstance(x, _Sides) else (x, x)
    shared = _shared_distances(name, metric, params, x, jobs, row_of, subj, cached, make)
    for sp, probes in jobs:
        t = time.perf_counter()
        rec = make()
        gi = [row_of[i] for i in sp.gallery["image_id"]]
        rec.fit(_take(xg, gi), subj.loc[sp.gallery["image_id"]].to_numpy())
        pi = [row_of[i] for i in probes["image_id"]]
        if shared is None:  # the metric depends on the gallery (its SDs): per split
            enrol_ms, t = 1e3 * (time.perf_counter() - t) / len(gi), time.perf_counter()
            dist = rec.decision_distances(_take(xp, pi))
            pair_ms = 1e3 * (time.perf_counter() - t) / (len(pi) * len(gi))
            timing = (enrol_ms, pair_ms, False)
        else:
            t = time.perf_counter()  # this split's enrolment is the shared one's again
            dist = shared.take(sp.gallery["image_id"], probes["image_id"])
            timing = (shared.enrol_ms_per_image, shared.ms_per_pair, shared.cached)
        ranks = true_rank(dist, rec.labels_, subj.loc[probes["image_id"]].to_numpy())
        if scores is not None:
            scores.append(
                ScoreBlock.from_distances(
                    name, sp.name, probes["image_id"], sp.gallery["image_id"], dist
                )
            )
        ms = 1e3 * (time.perf_counter() - t) / len(pi)
        if shared is not None:
            ms += shared.ms_per_probe
        best = np.nanargmin(np.where(np.isnan(dist), np.inf, dist), axis=1)
        out.append(
            _rows(name, sp, probes, rec.labels_[best], ranks, dist[np.arange(len(pi)), best], ms)
        )
        out[-1] = out[-1].assign(
            features_ms=cost["features_ms"][pi],
            enrol_ms_per_image=timing[0],
            match_ms_per_pair=timing[1],
            distances_cached=timing[2],
        )
    return out


class _Distances:
    """Distances from every probe of a recognizer's splits to every gallery image of them,
    computed once (the per-probe work of a NaN-aware metric is then done once, not per split)."""

    def __init__(
        self,
        dist: np.ndarray,
        probes: list,
        gallery: list,
        seconds: float,
        enrol_seconds: float = 0.0,
        cached: bool = False,
    ):
        self.dist = dist
        self.p_row = {k: i for i, k in enumerate(probes)}
        self.g_col = {k: j for j, k in enumerate(gallery)}
        self.ms_per_probe = 1e3 * seconds / max(len(probes), 1)
        self.ms_per_pair = 1e3 * seconds / max(len(probes) * len(gallery), 1)
        self.enrol_ms_per_image = 1e3 * enrol_seconds / max(len(gallery), 1)
        self.cached = cached

    def take(self, gallery_ids, probe_ids) -> np.ndarray:
        """(p, g) distances of these probes to these gallery images, in their order."""
        rows = [self.p_row[i] for i in probe_ids]
        cols = [self.g_col[i] for i in gallery_ids]
        return self.dist[np.ix_(rows, cols)]


def _shared_distances(
    name, metric, params, x, jobs, row_of, subj, cached, make=None
) -> _Distances | None:
    """:class:`_Distances` of one recognizer over all its splits, or None when its metric
    depends on the gallery (Mahalanobis scaled by the gallery's own SDs).

    ``cached`` is ``(fit keys of the feature rows, cache folder)``: with both, the distances
    come from the distance cache when there (:func:`~shbmm.pipeline.distcache.cached_distances`).
    ``make()`` gives the unfitted recognizer (default: NN with ``metric`` and ``params``); it is
    enrolled on the gallery of all the splits here, timed, in every run (``enrol_seconds``), so
    the distances' time (stored with them in the cache) is the matching alone.
    """
    if not jobs or (metric == "mahalanobis" and "scale" not in params):
        return None
    make = make or partial(NearestNeighborRecognizer, metric=metric, **params)
    xg, xp = (x.gallery, x.probes) if isinstance(x, _Sides) else (x, x)
    probes = list(dict.fromkeys(i for _, pr in jobs for i in pr["image_id"]))
    gallery = list(dict.fromkeys(i for sp, _ in jobs for i in sp.gallery["image_id"]))
    pi, gi = [row_of[i] for i in probes], [row_of[i] for i in gallery]
    t = time.perf_counter()
    rec = make().fit(_take(xg, gi), subj.loc[gallery].to_numpy())
    enrol = time.perf_counter() - t

    step = PROBE_CHUNK if xp is xg else PROBE_CHUNK // 8  # harmonic: (chunk, n) float64 rows
    if isinstance(xp, np.ndarray) and xp.ndim == 2:  # wide features: fewer rows a chunk, but
        # not fewer than the gallery's (its masks and centred rows are redone every chunk)
        rows = max(PROBE_CHUNK_BYTES // max(xp.shape[1] * xp.itemsize, 1), len(gi), 1)
        step = min(step, rows)

    def compute():  # probes in chunks: a memory-mapped matrix is read a chunk at a time
        out = np.empty((len(pi), len(gi)))
        for c in range(0, len(pi), step):
            out[c : c + step] = rec.decision_distances(_take(xp, pi[c : c + step]))
        return out

    keys, cache = cached
    if not keys or cache is None:
        t = time.perf_counter()
        return _Distances(compute(), probes, gallery, time.perf_counter() - t, enrol)
    jsonable = {k: np.asarray(v).tolist() for k, v in params.items()}
    key = distance_key(name, jsonable, [keys[i] for i in pi], [keys[i] for i in gi])
    dist, seconds, hit = cached_distances(compute, key, (len(pi), len(gi)), cache)
    return _Distances(dist, probes, gallery, seconds, enrol, hit)


def _rows(name, sp, probes, predicted, ranks, distance, ms) -> pd.DataFrame:
    """Per-probe rows of one recognizer on one split (columns as :func:`recognise` lists)."""
    n = len(probes)
    cols = [k for k in ("pose", "illumination", "kind", "subset") if k in probes]
    ranks = np.asarray(ranks).astype(int)
    return pd.DataFrame(
        {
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
        }
    )
