"""Protocol files: which images form the gallery and the probes, and how results split into cells.

A protocol is a TOML file, data never code (annotated example: ``protocols/pie_table1.toml``).
:func:`load_protocol` validates it into a frozen :class:`Protocol` whose attributes mirror the
dotted keys; :func:`image_table` lists every image it needs, including the multi-light images of
Zhang, Wang & Samaras [1]_ Sec. 5.2 (random-weight sums of 2-4 single-light images);
:func:`splits` cuts the table into gallery/probe :class:`Split` s, one per matrix row, or several
averaged into one row (``gallery.illumination = "each"``). Matrix columns are the split's probes
grouped by ``cells.cols``: ``split.probes.groupby(list(protocol.cells_cols))``.

Keys (``*`` required; defaults in brackets):
``name*`` (letters, digits, ``_-.``), ``description`` [""], ``dataset*`` (``synthetic-pie`` |
``synthetic-yaleb``); ``subjects.count`` (>= 2, seeds 0..count-1) or ``subjects.list`` (>= 2
distinct seeds), exactly one; ``images.poses`` ["all"]; ``images.illuminations`` ["all"]: "all" |
list of names | ``{subsets = [..], kinds = [..]}`` (Yale-B subsets 1-5; kinds single, ambient);
optional ``[multilight]``: ``per_subject_pose*`` (names ``m00``, ``m01``...), ``lights`` [[2, 4]]
(inclusive flashes per image), ``weights`` [[0.2, 1.0]] (uniform raw weights, normalised to
sum 1), ``seed`` [0]; ``gallery.poses`` ["all" = images.poses]; ``gallery.illumination*``: a
name of images.illuminations | "each" | "random"; ``gallery.images_per_subject`` [1, > 1 only for
"random"]; ``gallery.seed`` [0]; ``probes.poses`` ["all"]; ``probes.illuminations`` ["all"]: as
images.illuminations plus multi-light names and kind "multi"; ``probes.exclude_gallery`` [true];
``cells.rows`` [["pose"]] from pose, illumination; ``cells.cols`` [["pose"]] from pose,
illumination, kind, subset.

Conventions
-----------
- The **single-light set** is the flashes (``kind == 'single'``) among ``images.illuminations``.
  The ambient-only image (PIE ``f01``, Yale ``ambient``; the paper's 22 = 21 flashes + ambient)
  is an image and a probe but not in the set, which is the pool of multi-light parents and of
  "each" / "random" galleries: the PIE rig gives 21 "each" splits per gallery pose. Multi-light
  images need the ambient image, as they are ``A + Σ w_k (I_k − A)`` (:mod:`shbmm.data.multilight`).
- Names resolve to the rig's order, whatever order a list gives.
- Random draws are seeded from names only: multi-light draws from (``multilight.seed``, subject
  seed, pose), random galleries from (``gallery.seed``, subject seed, pose), so a subject's images
  and gallery do not change when other subjects or poses are added.
- A validation error is one ``ValueError`` line: ``<file>: <dotted.key>: <problem>; allowed: ..``.

References
----------
.. [1] L. Zhang, S. Wang, D. Samaras, "Face synthesis and recognition from a single image under
   arbitrary unknown lighting using a spherical harmonic basis morphable model", CVPR 2005.
   :doi:`10.1109/CVPR.2005.153`
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NoReturn

import numpy as np
import pandas as pd

from shbmm._util.rng import named_rng
from shbmm.data.multilight import draw_combinations
from shbmm.data.synthetic import subject_name, synthetic_table
from shbmm.scene.rigs import get_rig

__all__ = [
    "MultiLight",
    "Protocol",
    "Split",
    "image_table",
    "load_protocol",
    "parse_protocol",
    "splits",
]

DATASETS = {"synthetic-pie": "pie", "synthetic-yaleb": "yaleb"}
ROW_COLUMNS = ("pose", "illumination")
COL_COLUMNS = ("pose", "illumination", "kind", "subset")
KINDS = ("single", "ambient", "multi")
_KEYS = {
    "": ("name", "description", "dataset", "subjects", "images", "multilight", "gallery",
         "probes", "cells"),
    "subjects": ("count", "list"),
    "images": ("poses", "illuminations"),
    "multilight": ("per_subject_pose", "lights", "weights", "seed"),
    "gallery": ("poses", "illumination", "images_per_subject", "seed"),
    "probes": ("poses", "illuminations", "exclude_gallery"),
    "cells": ("rows", "cols"),
}  # fmt: skip


@dataclass(frozen=True)
class MultiLight:
    """``[multilight]``: random-weight sums of flashes, per subject and pose."""

    per_subject_pose: int
    lights: tuple[int, int] = (2, 4)
    weights: tuple[float, float] = (0.2, 1.0)
    seed: int = 0

    @property
    def names(self) -> tuple[str, ...]:
        """Illumination names of the multi-light images: ``m00, m01, ...``."""
        width = max(2, len(str(self.per_subject_pose - 1)))
        return tuple(f"m{i:0{width}d}" for i in range(self.per_subject_pose))


@dataclass(frozen=True)
class Protocol:
    """A parsed, validated protocol: ``[section] key`` is attribute ``section_key``.

    Names are resolved (``"all"`` expanded) and in rig order.

    Attributes
    ----------
    name, description, dataset : str
    rig : str
        The dataset's rig, ``'pie'`` or ``'yaleb'``.
    subjects : tuple of int
        Synthetic identity seeds.
    images_poses, images_illuminations : tuple of str
        The rig's poses and single/ambient illuminations in the image table.
    multilight : MultiLight or None
        ``[multilight]``, None when absent.
    gallery_poses : tuple of str
    gallery_illumination : str
        A name, ``'each'`` or ``'random'``.
    gallery_images_per_subject, gallery_seed : int
    probes_poses, probes_illuminations : tuple of str
        Multi-light names included.
    probes_exclude_gallery : bool
    cells_rows, cells_cols : tuple of str
        Condition columns of the matrix rows (gallery) and columns (probes).
    source : str
        File name (or ``source=`` of :func:`parse_protocol`) that every error names.
    path : Path or None
        The file read by :func:`load_protocol`.
    sha256 : str
        Of the file bytes; for a dict, of its canonical JSON.
    """

    name: str
    description: str
    dataset: str
    rig: str
    subjects: tuple[int, ...]
    images_poses: tuple[str, ...]
    images_illuminations: tuple[str, ...]
    multilight: MultiLight | None
    gallery_poses: tuple[str, ...]
    gallery_illumination: str
    gallery_images_per_subject: int
    gallery_seed: int
    probes_poses: tuple[str, ...]
    probes_illuminations: tuple[str, ...]
    probes_exclude_gallery: bool
    cells_rows: tuple[str, ...]
    cells_cols: tuple[str, ...]
    source: str = "<dict>"
    path: Path | None = None
    sha256: str = ""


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


# --- parsing ---------------------------------------------------------------------------------
def _fail(src: str, key: str, msg: str, allowed=None) -> NoReturn:
    if allowed is not None:  # a text as it is, or values (strings quoted)
        if not isinstance(allowed, str):
            allowed = ", ".join(repr(v) if isinstance(v, str) else str(v) for v in allowed)
        msg += f"; allowed: {allowed or '(none)'}"
    raise ValueError(f"{src}: {key}: {msg}".replace("\n", " "))


def _got(v) -> str:
    return f"got {v!r} ({type(v).__name__})"


def _table(src, data, key: str, required=()) -> dict:
    dotted = (lambda k: f"{key}.{k}") if key else str
    if not isinstance(data, dict):
        _fail(src, key or "<top level>", f"expected a table, {_got(data)}")
    for k in data:
        if k not in _KEYS[key]:
            _fail(src, dotted(k), "unknown key", _KEYS[key])
    for k in required:
        if k not in data:
            _fail(src, dotted(k), "missing required key")
    return data


def _int(src, key, v, lo: int, hi: int | None = None) -> int:
    if not isinstance(v, int) or isinstance(v, bool):
        _fail(src, key, f"expected an integer, {_got(v)}")
    if v < lo or (hi is not None and v > hi):
        _fail(src, key, f"{v} out of range", f"integers >= {lo}" if hi is None else f"{lo}..{hi}")
    return v


def _pair(src, key, v, kind) -> tuple:
    num = (int,) if kind is int else (int, float)
    ok = isinstance(v, list) and len(v) == 2
    if not ok or not all(isinstance(x, num) and not isinstance(x, bool) for x in v):
        _fail(src, key, f"expected [low, high] of {kind.__name__}s, {_got(v)}")
    return kind(v[0]), kind(v[1])


def _pick(src, key, v, allowed: list, *, every: bool = True, empty: bool = False) -> tuple:
    """``"all"`` or a list of distinct values of ``allowed``: in ``allowed`` order if ``every``."""
    if every and v == "all":
        return tuple(allowed)
    what = '"all" or a list' if every else "a list"
    if not isinstance(v, list) or (not v and not empty):
        _fail(src, key, f"expected {what} of values, {_got(v)}", allowed)
    for x in v:
        if isinstance(x, bool | list | dict) or x not in allowed:
            _fail(src, key, f"unknown value {x!r}", allowed)
    if len(set(v)) != len(v):
        _fail(src, key, f"duplicate values in {v!r}")
    return tuple(a for a in allowed if a in v) if every else tuple(v)


def _illuminations(src, key, v, info: dict[str, tuple[str, int]], kinds) -> tuple[str, ...]:
    """Resolve ``"all"`` | names | ``{subsets, kinds}``; ``info``: name -> (kind, subset)."""
    if not isinstance(v, dict):
        return _pick(src, key, v, list(info))
    picked, subsets = list(info), sorted({s for _, s in info.values() if s > 0})
    for k in v:
        if k not in ("subsets", "kinds"):
            _fail(src, f"{key}.{k}", "unknown key", ["subsets", "kinds"])
    for k, i, allowed in (("kinds", 0, list(kinds)), ("subsets", 1, subsets)):
        if k in v:
            sel = _pick(src, f"{key}.{k}", v[k], allowed, every=False)
            picked = [n for n in picked if info[n][i] in sel]
    if not picked:
        _fail(src, key, f"{v!r} selects no illuminations")
    return tuple(picked)


def parse_protocol(data: dict[str, Any], *, source: str = "<dict>") -> Protocol:
    """Validate a protocol given as a dict (a parsed TOML file).

    Parameters
    ----------
    data : dict
    source : str
        Name used in error messages.

    Returns
    -------
    Protocol
        With ``path`` None and ``sha256`` of the dict's canonical JSON.

    Raises
    ------
    ValueError
        One line naming ``source``, the dotted key and the allowed values.
    """
    src = source
    top = _table(src, data, "", required=("name", "dataset", "subjects", "gallery"))
    name, description = top["name"], top.get("description", "")
    if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z0-9_.-]+", name):
        _fail(src, "name", f"expected letters, digits, '_', '-' or '.', {_got(name)}")
    if not isinstance(description, str):
        _fail(src, "description", f"expected a string, {_got(description)}")
    dataset = top["dataset"]
    if not isinstance(dataset, str) or dataset not in DATASETS:
        _fail(src, "dataset", f"unknown dataset {dataset!r}", DATASETS)
    rig = get_rig(DATASETS[dataset])

    sub = _table(src, top["subjects"], "subjects")
    if len(sub) != 1:
        _fail(src, "subjects", f"expected exactly one of count, list, got {sorted(sub)}")
    if "count" in sub:
        subjects = tuple(range(_int(src, "subjects.count", sub["count"], 2)))
    else:
        seeds = sub["list"]
        if not isinstance(seeds, list) or len(seeds) < 2:
            _fail(src, "subjects.list", f"expected a list of at least 2 seeds, {_got(seeds)}")
        subjects = tuple(_int(src, "subjects.list", s, 0) for s in seeds)
        if len(set(subjects)) != len(subjects):
            _fail(src, "subjects.list", f"duplicate seeds in {seeds!r}")

    img = _table(src, top.get("images", {}), "images")
    poses = _pick(src, "images.poses", img.get("poses", "all"), list(rig.poses))
    info = {n: (i.kind, i.subset) for n, i in rig.illuminations.items()}
    ills = _illuminations(
        src, "images.illuminations", img.get("illuminations", "all"), info, KINDS[:2]
    )
    flashes = [n for n in ills if info[n][0] == "single"]

    multilight = None
    if "multilight" in top:
        ml = _table(src, top["multilight"], "multilight", required=("per_subject_pose",))
        ambient = [n for n, (k, _) in info.items() if k == "ambient"]
        if not flashes or not set(ambient) <= set(ills):
            msg = "multi-light images A + Σ w_k (I_k − A) need the ambient image and a flash"
            _fail(src, "images.illuminations", msg, ambient)
        lights = _pair(src, "multilight.lights", ml.get("lights", [2, 4]), int)
        if not 1 <= lights[0] <= lights[1] <= len(flashes):
            msg = f"{list(lights)} out of range for {len(flashes)} flashes"
            _fail(src, "multilight.lights", msg, f"1 <= low <= high <= {len(flashes)}")
        weights = _pair(src, "multilight.weights", ml.get("weights", [0.2, 1.0]), float)
        if not 0 < weights[0] <= weights[1]:
            _fail(src, "multilight.weights", f"{list(weights)} out of range", "0 < low <= high")
        n_multi = _int(src, "multilight.per_subject_pose", ml["per_subject_pose"], 1)
        seed = _int(src, "multilight.seed", ml.get("seed", 0), 0)
        multilight = MultiLight(n_multi, lights, weights, seed)

    gal, choices = _table(src, top["gallery"], "gallery"), ["each", "random", *ills]
    if "illumination" not in gal:
        _fail(src, "gallery.illumination", "missing required key", choices)
    g_ill = gal["illumination"]
    if not isinstance(g_ill, str) or g_ill not in choices:
        _fail(src, "gallery.illumination", f"unknown {g_ill!r}", choices)
    if g_ill in ("each", "random") and not flashes:
        _fail(src, "gallery.illumination", f"{g_ill!r} needs flashes in images.illuminations")
    most = len(flashes) if g_ill == "random" else 1
    g_poses = _pick(src, "gallery.poses", gal.get("poses", "all"), list(poses))
    per_subject = _int(src, "gallery.images_per_subject", gal.get("images_per_subject", 1), 1, most)
    g_seed = _int(src, "gallery.seed", gal.get("seed", 0), 0)

    pro = _table(src, top.get("probes", {}), "probes")
    multi = multilight.names if multilight else ()
    pinfo = {n: info[n] for n in ills} | {n: ("multi", 0) for n in multi}
    exclude = pro.get("exclude_gallery", True)
    if not isinstance(exclude, bool):
        _fail(src, "probes.exclude_gallery", f"expected true or false, {_got(exclude)}")
    p_poses = _pick(src, "probes.poses", pro.get("poses", "all"), list(poses))
    p_ills = _illuminations(
        src, "probes.illuminations", pro.get("illuminations", "all"), pinfo, KINDS
    )

    cel = _table(src, top.get("cells", {}), "cells")
    rows = _pick(src, "cells.rows", cel.get("rows", ["pose"]), ROW_COLUMNS, every=False, empty=True)
    cols = _pick(src, "cells.cols", cel.get("cols", ["pose"]), COL_COLUMNS, every=False, empty=True)
    if g_ill == "random" and "illumination" in rows:
        _fail(src, "cells.rows", "a random gallery has no single illumination", ["pose"])

    digest = hashlib.sha256(json.dumps(data, sort_keys=True, default=str).encode()).hexdigest()
    return Protocol(name, description, dataset, rig.name, subjects, poses, ills, multilight,
                    g_poses, g_ill, per_subject, g_seed, p_poses, p_ills, exclude, rows, cols,
                    source, None, digest)  # fmt: skip


def load_protocol(path: str | Path) -> Protocol:
    """Read and validate a protocol TOML file.

    Returns
    -------
    Protocol
        With ``path`` and ``sha256`` of the file bytes.
    """
    path = Path(path)
    raw = path.read_bytes()
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as exc:
        _fail(str(path), "<file>", f"not UTF-8 text ({exc.reason} at byte {exc.start})")
    except tomllib.TOMLDecodeError as exc:
        _fail(str(path), "<file>", f"not valid TOML: {exc}")
    proto = parse_protocol(data, source=str(path))
    return dataclasses.replace(proto, path=path, sha256=hashlib.sha256(raw).hexdigest())


# --- tables and splits -----------------------------------------------------------------------
def _flashes(protocol: Protocol) -> list[str]:
    """The single-light set: the flashes among ``images.illuminations``, in rig order."""
    ills = get_rig(protocol.rig).illuminations
    return [n for n in protocol.images_illuminations if ills[n].kind == "single"]


def image_table(protocol: Protocol) -> pd.DataFrame:
    """Every image a protocol needs: single, ambient and multi-light.

    Returns
    -------
    pandas.DataFrame
        The columns of :func:`shbmm.data.synthetic.synthetic_table` plus ``parents`` (tuple of
        illumination names) and ``weights`` (tuple of floats summing to 1); single and ambient
        rows have ``parents = (own name,)``, ``weights = (1.0,)``. Multi-light rows have
        ``kind='multi'``, illumination ``m00``..., NaN azimuth and elevation, subset 0. Ordered
        by subject, pose, then single/ambient in rig order, then multi; unique ``image_id``.
    """
    rig, ml = get_rig(protocol.rig), protocol.multilight
    base = synthetic_table(
        rig,
        list(protocol.subjects),
        poses=protocol.images_poses,
        illuminations=protocol.images_illuminations,
    )
    base["parents"] = pd.Series([(n,) for n in base["illumination"]], dtype=object)
    base["weights"] = pd.Series([(1.0,)] * len(base), dtype=object)
    if ml is None:
        return base
    pool, rows = _flashes(protocol), []
    for s in protocol.subjects:
        for p in protocol.images_poses:
            rng = named_rng("multilight", ml.seed, s, p)
            combos = draw_combinations(
                pool, ml.per_subject_pose, rng, n_lights=ml.lights, weights=ml.weights
            )
            rows += [
                (s, p, n, c, tuple(map(float, w)))
                for n, (c, w) in zip(ml.names, combos, strict=True)
            ]
    multi = pd.DataFrame(rows, columns=["seed", "pose", "illumination", "parents", "weights"])
    multi["subject"] = multi["seed"].map(subject_name)
    multi["image_id"] = (
        f"{rig.name}_" + multi["subject"] + "_" + multi["pose"] + "_" + multi["illumination"]
    )
    multi = multi.assign(kind="multi", azimuth=np.nan, elevation=np.nan, subset=0, rig=rig.name)
    table = pd.concat([base, multi[base.columns]], ignore_index=True)
    s_rank = table["seed"].map({s: i for i, s in enumerate(protocol.subjects)}).to_numpy()
    p_rank = table["pose"].map({p: i for i, p in enumerate(protocol.images_poses)}).to_numpy()
    order = np.lexsort((np.arange(len(table)), p_rank, s_rank))
    return table.iloc[order].reset_index(drop=True)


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
        When the table lacks a column or a gallery image, or a split has no probes.
    """
    src, rows, ill_g = protocol.source, protocol.cells_rows, protocol.gallery_illumination
    need = ["image_id", "subject", "pose", "illumination"]
    if not set(need) <= set(table.columns):
        _fail(src, "table", f"missing columns {sorted(set(need) - set(table.columns))}", need)
    keys = zip(table["subject"], table["pose"], table["illumination"], strict=True)
    lookup = dict(zip(keys, table.index, strict=True))
    flashes, subjects = _flashes(protocol), [subject_name(s) for s in protocol.subjects]
    pmask = (
        table["subject"].isin(subjects)
        & table["pose"].isin(protocol.probes_poses)
        & table["illumination"].isin(protocol.probes_illuminations)
    )
    out, g_poses, k = [], protocol.gallery_poses, protocol.gallery_images_per_subject
    for poses in [(p,) for p in g_poses] if "pose" in rows else [g_poses]:
        for ill in flashes if ill_g == "each" else [ill_g]:
            labels = []
            for seed, subj in zip(protocol.subjects, subjects, strict=True):
                for p in poses:
                    names = [ill]
                    if ill == "random":
                        pick = named_rng("gallery", protocol.gallery_seed, seed, p).choice(
                            len(flashes), k, replace=False
                        )
                        names = [flashes[i] for i in sorted(pick)]
                    for n in names:
                        if (subj, p, n) not in lookup:
                            _fail(src, "gallery", f"the table has no image of {subj}, {p}, {n}")
                        labels.append(lookup[subj, p, n])
            gallery = table.loc[labels]
            mask = pmask
            if protocol.probes_exclude_gallery:
                mask = mask & ~table["image_id"].isin(gallery["image_id"])
            cond = {"pose": "+".join(poses), "illumination": ill}
            name = ",".join(f"{k}={v}" for k, v in cond.items())
            if not mask.any():
                _fail(src, "probes", f"no probe images left for the gallery {name}")
            row = {k: cond[k] for k in rows}
            group = ",".join(f"{k}={v}" for k, v in row.items()) or "all"
            out.append(Split(name, gallery, table.loc[mask], cond, group, row))
    return out
