"""The results.json document from per-probe rows.

:func:`summarise` turns the rows of :func:`shbmm.pipeline.recognition.recognise` into the cells
of results.json (schema 1; the contract is ``shbmm/experiment/results.schema.json``): accuracy,
subject-bootstrap interval, the gate's Wilson interval on the effective number of probes and
McNemar's paired test against :data:`REFERENCE_METRIC`.

A protocol with ``probes.exclude_gallery = false`` probes with the gallery images too: each
matches itself (distance 0), right at rank 1 by construction. Given the run's splits,
:func:`summarise` counts them per cell (``gallery_probes``) and says so in one warning on the
``shbmm.scoring`` logger, so a trivially right share is never read as recognition
(:func:`shbmm.experiment.splitting.splits` refuses a split whose probes are only its gallery).
"""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from shbmm.recognize import RECOGNIZERS
from shbmm.scoring.intervals import bootstrap_cis, clustered_ci
from shbmm.scoring.metrics import mcnemar
from shbmm.scoring.timing import timing_block

if TYPE_CHECKING:
    from shbmm.experiment.config import Experiment

__all__ = ["REFERENCE_METRIC", "gallery_probes", "summarise"]

_LOG = logging.getLogger("shbmm.scoring")

#: The paper's nearest-neighbour choice: plain Euclidean distance ("the closest").
REFERENCE_METRIC = "euclidean"


def gallery_probes(per_probe: pd.DataFrame, splits) -> np.ndarray:
    """Which per-probe rows probe with one of their own split's gallery images.

    Parameters
    ----------
    per_probe : pandas.DataFrame
        Rows of :func:`~shbmm.pipeline.recognition.recognise` (``split``, ``probe``).
    splits : sequence of Split
        The run's splits (:func:`shbmm.experiment.splitting.splits`: ``name``, ``gallery``).

    Returns
    -------
    (n,) ndarray of bool
        True where the probe is a gallery image of its split: it matches itself, so it is right
        at rank 1 whatever the recognizer (only with ``probes.exclude_gallery = false``).
    """
    gallery = {str(s.name): set(map(str, s.gallery["image_id"])) for s in splits}
    return np.fromiter(
        (
            p in gallery.get(sp, ())
            for sp, p in zip(
                per_probe["split"].astype(str), per_probe["probe"].astype(str), strict=True
            )
        ),
        dtype=bool,
        count=len(per_probe),
    )


def summarise(exp: Experiment, protocol, per_probe: pd.DataFrame, feats, splits=None) -> dict:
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
    feats : shbmm.pipeline.featuretable.Features
        Its ``fit_seconds``, ``image_ids``, ``reasons`` and ``converged``: the fit times and
        the images not converged (``skipped``).
    splits : sequence of Split, optional
        The run's splits: a cell with probes that are their split's own gallery images
        (:func:`gallery_probes`) gets their count, ``gallery_probes``, and one warning says
        how many probes of the run are such (module docstring). None: not looked for.

    Returns
    -------
    dict
        ``schema_version, experiment, recognizers, skipped``; each cell has the rank-1
        ``accuracy``, its subject-bootstrap ``ci95``, ``ci95_wilson`` (Wilson on the effective
        number of probes, :func:`~shbmm.scoring.intervals.clustered_ci`: the gate's interval),
        ``n_probes``, ``ms_per_probe`` and, for a metric other than :data:`REFERENCE_METRIC` of a
        preset that also ran with it, ``mcnemar`` (a learned preset: against its ``unlearned``
        preset with that preset's default metric), and ``gallery_probes`` where some of its
        probes are gallery images of their split.
    """
    rows = [f"gallery_{c}" for c in protocol.cells_rows]
    cols = [f"probe_{c}" for c in protocol.cells_cols]
    own = gallery_probes(per_probe, splits) if splits is not None else None
    if own is not None and own.any():
        per_probe = per_probe.assign(_gallery_probe=own)
        _LOG.warning(
            "shbmm: %s: probes.exclude_gallery = false: %d of %d probe rows are their split's "
            "own gallery images, right at rank 1 by construction (results.json: the cells' "
            "gallery_probes)",
            getattr(protocol, "source", "the protocol"),
            int(own.sum()),
            len(own),
        )
    recs = {}
    fit_ms = 1e3 * float(np.median(feats.fit_seconds))
    groups = [
        (spec, g, list(g.groupby(rows + cols, sort=False)))
        for spec, g in per_probe.groupby("recognizer", sort=False)
    ]
    boot = iter(
        bootstrap_cis(
            [
                (c["correct"].to_numpy(), c["subject"].to_numpy())
                for _, _, cells in groups
                for _, c in cells
            ],
            n_boot=exp.report["bootstrap"],
            seed=exp.report["seed"],
        )
    )
    for spec, g, grouped in groups:
        cells = []
        for key, c in grouped:
            key = key if isinstance(key, tuple) else (key,)
            lo, hi = next(boot)  # every cell's subject-bootstrap interval, drawn together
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
            if "_gallery_probe" in c and (k := int(c["_gallery_probe"].sum())):
                cells[-1]["gallery_probes"] = k
        seen = list(pd.unique(g.filter(regex="^(gallery|probe)_").astype(str).to_numpy().ravel()))
        cells.sort(key=lambda c: _order([*c["gallery"].values(), *c["probe"].values()], seen))
        recs[spec] = {"cells": cells, "timing": timing_block(g, fit_ms)}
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
