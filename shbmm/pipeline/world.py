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
import json
import logging
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd
from sklearn.base import clone

from shbmm._util.provenance import code_version, json_sha256
from shbmm._util.store import EntryStore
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
from shbmm.recognize.learned import WCCN, LDAProjection
from shbmm.recognize.learned_delit import DelitWCCN, VertexWeights

if TYPE_CHECKING:
    from shbmm.pipeline.featuretable import Features

__all__ = [
    "LEARNED_CODE",
    "LEARNED_FORMAT",
    "fit_world",
    "learned_key",
    "select_features",
    "state_arrays",
    "world_summary",
]


_LOG = logging.getLogger("shbmm.cache")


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
    pick["keys"] = [feats.keys[r] for r in rows] if feats.keys else []
    return type(feats)(**pick)


def _world_matrix(kind: str, feats: Features, model) -> np.ndarray:
    if kind == "beta":
        return beta_features(feats.beta, model.shb_sigma)
    if kind == "delit":
        return delit_features(feats.delit)
    if kind in CROP_KINDS:  # the 2-D baselines (Fisherfaces)
        return baseline_features(kind, feats.raw, feats.anchors)
    fail(None, "features", f"no learner for feature kind {kind!r}", ["beta", "delit", *CROP_KINDS])


def fit_world(
    names, world: pd.DataFrame, feats: Features, model, *, poses=None, cache=None
) -> dict:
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
    cache : path-like, optional
        Cache folder: a state learned before on the same world features is read from it
        (:func:`learned_key`), else learned and stored.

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
    keys = np.asarray(sub.keys, dtype=object)[ok] if sub.keys else None
    store = _learned_store(Path(cache)) if cache is not None and keys is not None else None
    matrices = {}
    out = {}
    for name in learned:
        base, _, metric = name.partition("/")
        spec = RECOGNIZERS[base]
        groups = list(dict.fromkeys(poses or w_pose)) if spec.same_pose else [None]
        for pose in groups:
            mask = np.ones(len(labels), bool) if pose is None else w_pose == pose
            if not mask.any():
                fail(None, "world", f"{name} learns per pose; the world has no image of {pose!r}")
            rec = make_recognizer(base, metric)
            key = None
            if store is not None and type(rec.learner) in _CLASSES:
                key = learned_key(name, pose, rec, keys[mask], labels[mask])
                if (state := _read_state(store, key)) is not None:
                    out[name, pose] = _restored(rec, state)
                    continue
            if spec.features not in matrices:
                matrices[spec.features] = _world_matrix(spec.features, sub, model)[ok]
            out[name, pose] = rec.learn(matrices[spec.features][mask], labels[mask])
            if key is not None:
                store.write(key, _state_entry(out[name, pose]))
    return out


#: Layout of a learned-state entry; part of every key.
LEARNED_FORMAT = 1

#: The code a learned state is a function of, besides the world features: this module (the
#: world matrices) with every shbmm module it imports, the learners of
#: :mod:`shbmm.recognize` among them (:func:`shbmm._util.provenance.code_version`).
LEARNED_CODE = ("shbmm.pipeline.world",)

#: Learners a stored state may name (nothing else is built from a cache entry).
_CLASSES = (WCCN, LDAProjection, VertexWeights, DelitWCCN)


def learned_key(name: str, pose, rec, keys, labels) -> str:
    """SHA-256 of what a world-set recognizer's state is a function of: its name and pose, the
    unlearned recognizer's parameters, :data:`LEARNED_CODE`'s version, and the fit-cache keys
    and identities of the world rows it learns on, in order."""
    doc = {
        "format": LEARNED_FORMAT,
        "recognizer": name,
        "pose": pose,
        "params": json.dumps(rec.get_params(deep=True), default=repr, sort_keys=True),
        "code": code_version(*LEARNED_CODE),
        "labels": [str(v) for v in labels],
    }
    return json_sha256(doc, "\0".join(map(str, keys)).encode())


def _learned_store(cache: Path) -> EntryStore:
    names = {c.__name__ for c in _CLASSES}

    def check(path, arrays, skipped=frozenset()):
        try:
            doc = json.loads(str(arrays["state"]))
            classes, ok = set(doc["classes"].values()), True
        except (KeyError, ValueError, TypeError, AttributeError):
            ok = False
        if not ok or not classes <= names:
            fail(path, "state", f"expected a description of learners of {sorted(names)}")

    return EntryStore(cache, "learned", LEARNED_FORMAT, check)


def _state_entry(rec) -> dict:
    """A learned recognizer as arrays: its learner's fitted attributes (``<name>.<attribute>``
    inside a fitted learner it holds) and ``state``, JSON naming each learner's class, the
    attributes that were None and those that were Python or NumPy scalars."""
    arrays, doc = {}, {"classes": {}, "none": [], "scalars": []}

    def walk(est, prefix):
        doc["classes"][prefix] = type(est).__name__
        for k, v in vars(est).items():
            if not k.endswith("_"):
                continue
            if v is None:
                doc["none"].append(prefix + k)
            elif hasattr(v, "get_params"):
                walk(v, f"{prefix}{k}.")
            else:
                if np.ndim(v) == 0 and not isinstance(v, np.ndarray):
                    doc["scalars"].append(prefix + k)
                arrays[f"a:{prefix}{k}"] = np.asarray(v)

    walk(rec.learner_, "")
    return arrays | {"state": np.array(json.dumps(doc, sort_keys=True))}


def _read_state(store: EntryStore, key: str) -> dict | None:
    entry, problem = store.read(key, remove=True)
    if problem:
        _LOG.warning("shbmm: cache: %s; removed and learned again", problem)
    return entry


def _restored(rec, entry: dict):
    """``rec`` (unlearned) with the learner of a stored state."""
    doc = json.loads(str(entry["state"]))  # its classes checked on read (_learned_store)
    by_name = {c.__name__: c for c in _CLASSES}
    learners = {"": clone(rec.learner)}
    for prefix in sorted(doc["classes"], key=len)[1:]:  # fitted learners inside, outer first
        learners[prefix] = by_name[doc["classes"][prefix]]()
        outer, _, attr = prefix[:-1].rpartition(".")
        setattr(learners[outer + "." if outer else ""], attr, learners[prefix])
    for path in doc["none"]:
        owner, _, attr = path.rpartition(".")
        setattr(learners[owner + "." if owner else ""], attr, None)
    for name, value in entry.items():
        if name.startswith("a:"):
            owner, _, attr = name[2:].rpartition(".")
            value = value.item() if name[2:] in doc["scalars"] else value
            setattr(learners[owner + "." if owner else ""], attr, value)
    rec.learner_ = learners[""]
    return rec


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
