"""A protocol's image table and its gallery/probe splits.

:func:`image_table` lists every image a :class:`~shbmm.experiment.protocol.Protocol` needs,
including the multi-light images of Zhang, Wang & Samaras [1]_ Sec. 5.2 (random-weight sums of
2-4 single-light images); :func:`splits` cuts the table into gallery/probe :class:`Split` s, one
per matrix row, or several averaged into one row (``gallery.illumination = "each"``). Matrix
columns are the split's probes grouped by ``cells.cols``:
``split.probes.groupby(list(protocol.cells_cols))``.

Conventions
-----------
- The single-light set (multi-light parents, "each" / "random" galleries) is the flashes among
  ``images.illuminations`` (:mod:`shbmm.experiment.protocol`).
- Random draws are seeded from names only: multi-light draws from (``multilight.seed``, subject
  seed, pose), random galleries from (``gallery.seed``, subject seed, pose), so a subject's images
  and gallery do not change when other subjects or poses are added.
- An error names the protocol's source and a key: ``<file>: gallery: the table has no image of
  ...``.

References
----------
.. [1] L. Zhang, S. Wang, D. Samaras, "Face synthesis and recognition from a single image under
   arbitrary unknown lighting using a spherical harmonic basis morphable model", CVPR 2005.
   :doi:`10.1109/CVPR.2005.153`
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import pandas as pd

from shbmm._util.provenance import cache_root
from shbmm._util.rng import named_rng
from shbmm._util.validation import fail
from shbmm.data.multilight import draw_combinations
from shbmm.data.synthetic import subject_name, synthetic_table
from shbmm.experiment.protocol import Protocol, protocol_rig
from shbmm.recognize import RECOGNIZERS

__all__ = ["Split", "image_table", "learned_recognizers", "splits", "world_table"]


@dataclass(frozen=True, eq=False)
class Split:
    """One gallery and its probes.

    Attributes
    ----------
    name : str
        Unique, e.g. ``'pose=frontal,illumination=f08'``.
    gallery, probes : pandas.DataFrame
        Rows of the image table (its index kept).
    gallery_conditions : dict
        ``{'pose': ..., 'illumination': ...}``; pose ``'frontal+side'`` when ``cells.rows`` does
        not split by pose, illumination ``'random'`` for a random gallery.
    row : dict
        ``gallery_conditions`` restricted to ``cells.rows``: the matrix row of the split.
    group : str
        ``row`` as text (``'pose=frontal'``, ``'all'`` if empty); splits of one group are averaged.
    """

    name: str
    gallery: pd.DataFrame
    probes: pd.DataFrame
    gallery_conditions: dict
    group: str
    row: dict


def _flashes(protocol: Protocol) -> list[str]:
    """The single-light set: the flashes among ``images.illuminations``, in rig order."""
    ills = protocol_rig(protocol).illuminations
    return [n for n in protocol.images_illuminations if ills[n].kind == "single"]


def image_table(protocol: Protocol, *, cache=None) -> pd.DataFrame:
    """Every image a protocol needs: single, ambient and multi-light.

    ``cache`` keeps the landmarks detected on a disk data set's files
    (:func:`shbmm.experiment.sources.disk_rows`; default ``$SHBMM_CACHE``).

    Returns
    -------
    pandas.DataFrame
        The columns of :func:`shbmm.data.synthetic.synthetic_table` plus ``parents`` (tuple of
        illumination names) and ``weights`` (tuple of floats summing to 1); single and ambient
        rows have ``parents = (own name,)``, ``weights = (1.0,)``. Multi-light rows have
        ``kind='multi'``, illumination ``m00``..., NaN azimuth and elevation, subset 0. Ordered
        by subject, pose, then single/ambient in rig order, then multi; unique ``image_id``.
    """
    rig, ml = protocol_rig(protocol), protocol.multilight
    if protocol.data is not None:  # read and checked; unreadable files in attrs["skipped"]
        from shbmm.experiment.sources import disk_rows

        base = disk_rows(protocol, cache=cache_root(cache))
    else:
        base = synthetic_table(
            rig,
            list(protocol.subjects),
            poses=protocol.images_poses,
            illuminations=protocol.images_illuminations,
        )
    base["parents"] = pd.Series([(n,) for n in base["illumination"]], dtype=object)
    base["weights"] = pd.Series([(1.0,)] * len(base), dtype=object)
    skipped, counts = base.attrs.get("skipped", []), base.attrs.get("landmarks", {})
    if ml is None:
        return base
    pool, rows = _flashes(protocol), []
    have = set(zip(base["seed"], base["pose"], base["illumination"], strict=True))
    for s in protocol.subjects:
        for p in protocol.images_poses:
            here = [n for n in pool if (s, p, n) in have]  # a disk set may lack some
            if len(here) < ml.lights[1] or (s, p, rig.ambient) not in have:
                continue
            rng = named_rng("multilight", ml.seed, s, p)
            combos = draw_combinations(
                here, ml.per_subject_pose, rng, n_lights=ml.lights, weights=ml.weights
            )
            rows += [
                (s, p, n, c, tuple(map(float, w)))
                for n, (c, w) in zip(ml.names, combos, strict=True)
            ]
    multi = pd.DataFrame(rows, columns=["seed", "pose", "illumination", "parents", "weights"])
    multi["subject"] = multi["seed"].map(dict(zip(base["seed"], base["subject"], strict=True)))
    multi["image_id"] = (
        f"{rig.name}_" + multi["subject"] + "_" + multi["pose"] + "_" + multi["illumination"]
    )
    multi = multi.assign(kind="multi", azimuth=np.nan, elevation=np.nan, subset=0, rig=rig.name)
    table = pd.concat([base, multi.reindex(columns=base.columns)], ignore_index=True)
    s_rank = table["seed"].map({s: i for i, s in enumerate(protocol.subjects)}).to_numpy()
    p_rank = table["pose"].map({p: i for i, p in enumerate(protocol.images_poses)}).to_numpy()
    order = np.lexsort((np.arange(len(table)), p_rank, s_rank))
    table = table.iloc[order].reset_index(drop=True)
    table.attrs["skipped"] = skipped
    table.attrs["landmarks"] = counts
    return table


def splits(protocol: Protocol, table: pd.DataFrame) -> list[Split]:
    """Gallery/probe splits of a protocol over its image table.

    Parameters
    ----------
    protocol : Protocol
    table : pandas.DataFrame
        Usually ``image_table(protocol)``; needs ``image_id, subject, pose, illumination``.

    Returns
    -------
    list of Split
        One per gallery pose (one for all gallery poses when ``cells.rows`` has no ``'pose'``)
        and, for "each", per flash. Each subject gives ``images_per_subject`` gallery images per
        gallery pose; probes are the images of the protocol's subjects matching ``probes.*``,
        minus the split's gallery when ``probes.exclude_gallery``.

    Raises
    ------
    ValueError
        When the table lacks a column or a gallery image, a split has no probes, or every
        probe of a split is one of its gallery images (``probes.exclude_gallery = false``
        with probes that are the gallery: each probe matches itself, a rank-1 rate of 100 %
        that measures nothing). Probes that are only partly the gallery are counted in the
        results instead (:func:`shbmm.scoring.summary.gallery_probes`).
    """
    src, rows, ill_g = protocol.source, protocol.cells_rows, protocol.gallery_illumination
    need = ["image_id", "subject", "pose", "illumination"]
    if not set(need) <= set(table.columns):
        fail(src, "table", f"missing columns {sorted(set(need) - set(table.columns))}", need)
    keys = zip(table["subject"], table["pose"], table["illumination"], strict=True)
    lookup = dict(zip(keys, table.index, strict=True))
    names = dict(zip(table["seed"], table["subject"], strict=True)) if "seed" in table else {}
    flashes = _flashes(protocol)
    subjects = [names.get(s, subject_name(s)) for s in protocol.subjects]
    pmask = (
        table["subject"].isin(subjects)
        & table["pose"].isin(protocol.probes_poses)
        & table["illumination"].isin(protocol.probes_illuminations)
    )
    out, g_poses, k = [], protocol.gallery_poses, protocol.gallery_images_per_subject
    for poses in [(p,) for p in g_poses] if "pose" in rows else [g_poses]:
        for ill in flashes if ill_g == "each" else [ill_g]:
            labels, lost = [], []
            for seed, subj in zip(protocol.subjects, subjects, strict=True):
                for p in poses:
                    names = [ill]
                    if ill == "random":
                        pick = named_rng("gallery", protocol.gallery_seed, seed, p).choice(
                            len(flashes), k, replace=False
                        )
                        names = [flashes[i] for i in sorted(pick)]
                    for n in names:
                        if (subj, p, n) not in lookup and protocol.data is not None:
                            lost.append((subj, p, n))  # unreadable on disk: listed, left out
                            continue
                        if (subj, p, n) not in lookup:
                            fail(src, "gallery", f"the table has no image of {subj}, {p}, {n}")
                        labels.append(lookup[subj, p, n])
            gallery = table.loc[labels]
            mask = pmask & ~table["subject"].isin([x[0] for x in lost])
            if protocol.probes_exclude_gallery:
                mask = mask & ~table["image_id"].isin(gallery["image_id"])
            cond = {"pose": "+".join(poses), "illumination": ill}
            name = ",".join(f"{k}={v}" for k, v in cond.items())
            if not mask.any():
                fail(src, "probes", f"no probe images left for the gallery {name}")
            if table.loc[mask, "image_id"].isin(gallery["image_id"]).all():  # keep-gallery only
                fail(
                    src,
                    "probes.exclude_gallery",
                    f"false, and every probe of the gallery {name} is one of its gallery "
                    "images: each would match itself, 100 % by construction; probe with "
                    "other images",
                )
            row = {k: cond[k] for k in rows}
            group = ",".join(f"{k}={v}" for k, v in row.items()) or "all"
            out.append(Split(name, gallery, table.loc[mask], cond, group, row))
            table.attrs.setdefault("skipped", []).extend(
                {
                    "image": f"{a}/{b}/{c}",
                    "reason": f"gallery: no readable image of {a}, {b}, "
                    f"{c}; the subject is left out of split {name}",
                    "stage": "gallery",
                }
                for a, b, c in lost
            )
    return out


def world_table(protocol: Protocol, *, cache=None) -> pd.DataFrame | None:
    """The image table of a protocol's world set (None without ``[world]``).

    Returns
    -------
    pandas.DataFrame or None
        Columns of :func:`~shbmm.experiment.splitting.image_table`: the world seeds in the
        protocol's layout with the world's poses, illuminations and multi-light images.
    """
    w = protocol.world
    if w is None:
        return None
    as_test = dataclasses.replace(
        protocol,
        subjects=w.subjects,
        images_poses=w.poses,
        images_illuminations=w.illuminations,
        multilight=w.multilight,
        world=None,
    )
    return image_table(as_test, cache=cache)


def learned_recognizers(names) -> list[str]:
    """The names among ``names`` (``"<preset>/<metric>"``) whose preset learns on a world set."""
    return [n for n in names if RECOGNIZERS[n.partition("/")[0]].learn is not None]
