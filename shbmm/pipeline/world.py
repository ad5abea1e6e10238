"""A protocol's world set: other identities that learned recognizers are fitted on.

A protocol's ``[world]`` (:class:`~shbmm.experiment.protocol.World`) names identity seeds that are
never test subjects (the protocol parser refuses an overlap), with poses, illuminations and
multi-light images as for the test set. :func:`~shbmm.experiment.splitting.world_table` lists their
images in the layout of
:func:`~shbmm.experiment.splitting.image_table`; the runner renders, fits and caches them with
the test images (one table, the same work items and fit cache), and they never enter a split:
:func:`~shbmm.experiment.splitting.splits` takes the test subjects only. :func:`fit_world`
fits every learned recognizer of an experiment on the world rows of the features, and on
nothing else.

Conventions
-----------
- Only world images whose fit converged are learned on.
- A ``same_pose`` preset (``delit-weighted-nn``) learns one state per gallery pose, on the world
  images of that pose (the vertices a pose shows differ); other presets one state on all.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from shbmm._util.validation import fail
from shbmm.experiment.protocol import Protocol
from shbmm.experiment.splitting import learned_recognizers
from shbmm.recognize import (
    CROP_KINDS,
    RECOGNIZERS,
    baseline_features,
    beta_features,
    delit_features,
    make_recognizer,
)

if TYPE_CHECKING:
    from shbmm.pipeline.featuretable import Features

__all__ = [
    "fit_world",
    "select_features",
    "state_arrays",
    "world_summary",
]


def select_features(feats: Features, image_ids) -> Features:
    """The rows of ``feats`` of these images, in this order."""
    row_of = feats.index()
    missing = [i for i in image_ids if i not in row_of]
    if missing:
        fail(None, "image_ids", f"{len(missing)} images have no features, e.g. {missing[0]!r}")
    rows = np.array([row_of[i] for i in image_ids], dtype=int)
    pick = {f.name: getattr(feats, f.name) for f in dataclasses.fields(feats)}
    for k, v in pick.items():
        if isinstance(v, np.ndarray):
            pick[k] = v[rows]
    pick["image_ids"] = list(image_ids)
    pick["reasons"] = [feats.reasons[r] for r in rows]
    return type(feats)(**pick)


def _world_matrix(kind: str, feats: Features, model) -> np.ndarray:
    if kind == "beta":
        return beta_features(feats.beta, model.shb_sigma)
    if kind == "delit":
        return delit_features(feats.delit)
    if kind in CROP_KINDS:  # the 2-D baselines (Fisherfaces)
        return baseline_features(kind, feats.raw, feats.anchors)
    fail(None, "features", f"no learner for feature kind {kind!r}", ["beta", "delit", *CROP_KINDS])


def fit_world(names, world: pd.DataFrame, feats: Features, model, *, poses=None) -> dict:
    """Fit every learned recognizer of ``names`` on the world images, and on nothing else.

    Parameters
    ----------
    names : sequence of str
        ``"<preset>/<metric>"``; the presets without ``learn`` are passed over.
    world : pandas.DataFrame
        :func:`world_table` (or some of its rows: a smaller world).
    feats : Features
        Features of at least the world images (other rows are not read).
    model : SHBMM
        For the PCA SDs that whiten β.
    poses : sequence of str, optional
        Gallery poses a ``same_pose`` preset learns a state for (default: the world's poses).

    Returns
    -------
    dict
        ``(name, pose) -> WorldRecognizer`` learned (``pose`` None unless ``same_pose``).
    """
    learned = learned_recognizers(names)
    if not learned:
        return {}
    if world is None or world.empty:
        fail(None, "world", f"recognizers {learned} learn on a world set; the protocol has none")
    sub = select_features(feats, list(world["image_id"]))
    ok = sub.converged
    labels = world["subject"].to_numpy()[ok]
    w_pose = world["pose"].to_numpy()[ok]
    matrices = {}
    out = {}
    for name in learned:
        base, _, metric = name.partition("/")
        spec = RECOGNIZERS[base]
        if spec.features not in matrices:
            matrices[spec.features] = _world_matrix(spec.features, sub, model)[ok]
        x = matrices[spec.features]
        groups = list(dict.fromkeys(poses or w_pose)) if spec.same_pose else [None]
        for pose in groups:
            mask = np.ones(len(x), bool) if pose is None else w_pose == pose
            if not mask.any():
                fail(None, "world", f"{name} learns per pose; the world has no image of {pose!r}")
            out[name, pose] = make_recognizer(base, metric).learn(x[mask], labels[mask])
    return out


def state_arrays(rec) -> dict[str, np.ndarray]:
    """The learned arrays of a :class:`~shbmm.recognize.learned.WorldRecognizer` (for tests and
    provenance): every attribute of its learner ending in ``_``, those of a fitted learner
    inside it as ``<name>.<attribute>``."""

    def walk(est, prefix):
        out = {}
        for k, v in vars(est).items():
            if not k.endswith("_") or v is None:
                continue
            if hasattr(v, "get_params"):
                out |= walk(v, f"{prefix}{k}.")
            else:
                out[prefix + k] = np.asarray(v)
        return out

    return walk(rec.learner_, "")


def world_summary(
    protocol: Protocol, world: pd.DataFrame | None, feats: Features, learned: dict
) -> dict | None:
    """``provenance.world`` of results.json: who the world set is and what was learned."""
    if world is None:
        return None
    conv = select_features(feats, list(world["image_id"])).converged
    chosen = {
        f"{n}" + (f"@{p}" if p else ""): float(r.learner_.shrinkage_)
        for (n, p), r in learned.items()
        if hasattr(r.learner_, "shrinkage_")
    }
    return {
        "subjects": list(protocol.world.subjects),
        "images": len(world),
        "not_converged": int((~conv).sum()),
        "shrinkage": chosen,
    }
