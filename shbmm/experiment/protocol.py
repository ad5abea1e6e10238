"""Protocol files: which images form the gallery and the probes, and how results split into cells.

A protocol is a TOML file, data never code (annotated example: ``protocols/pie_table1.toml``).
:func:`load_protocol` validates it into a frozen :class:`Protocol` whose attributes mirror the
dotted keys; :mod:`shbmm.experiment.splitting` turns it into the image table (with the
multi-light images of Zhang, Wang & Samaras [1]_ Sec. 5.2) and the gallery/probe splits.

Keys (``*`` required; defaults in brackets): ``name*`` (letters, digits, ``_-.``), ``description``
[""], ``dataset*`` (``synthetic-pie`` | ``synthetic-yaleb`` | ``synthetic-pie-yaw``, the PIE
flashes at yaws 0-90°); ``subjects.count`` (2 to :data:`MAX_SUBJECTS`, seeds first..first+count-1
with ``subjects.first`` [0]) or ``subjects.list`` (2 to :data:`MAX_SUBJECTS` distinct seeds),
exactly one; ``images.poses`` ["all"]; ``images.illuminations`` ["all"]: "all" | list of names |
``{subsets = [..], kinds = [..]}`` (Yale-B subsets 1-5; kinds single, ambient); optional
``[multilight]``: ``per_subject_pose*`` (1 to :data:`MAX_MULTILIGHT`; names ``m00``, ``m01``...),
``lights`` [[2, 4]] (inclusive flashes per image), ``weights`` [[0.2, 1.0]] (uniform raw weights in
[1e-6, 1e6], normalised to sum 1), ``seed`` [0]; ``gallery.poses`` ["all" = images.poses];
``gallery.illumination*``: a name of images.illuminations | "each" | "random";
``gallery.images_per_subject`` [1, > 1 only for "random"]; ``gallery.seed`` [0]; ``probes.poses``
["all"]; ``probes.illuminations`` ["all"]: as images.illuminations plus multi-light names and kind
"multi"; ``probes.exclude_gallery`` [true]; ``cells.rows`` [["pose"]] from pose, illumination;
``cells.cols`` [["pose"]] from pose, illumination, kind, subset (not both empty); optional
``[world]``, training identities that are never gallery or probe (:class:`World`): ``subjects*``
(``{first = .., count = ..}`` or ``{list = [..]}``, seeds that must not be test subjects),
``poses`` ["all" = images.poses], ``illuminations`` ["all" = images.illuminations], ``multilight``
[multilight.per_subject_pose, 0 without; drawn with the test set's lights, weights and seed].

A data set on disk: ``dataset`` ``yaleb-folder`` | ``pie-folder`` | ``manifest`` with a
``[data]`` table and ``[subjects]`` optional (:mod:`shbmm.experiment.sources`).

Conventions
-----------
- The **single-light set** is the flashes (``kind == 'single'``) among ``images.illuminations``.
  The ambient-only image (PIE ``f01``, Yale ``ambient``; the paper's 22 = 21 flashes + ambient)
  is an image and a probe but not in the set, which is the pool of multi-light parents and of
  "each" / "random" galleries: the PIE rig gives 21 "each" splits per gallery pose. Multi-light
  images need the ambient image, as they are ``A + Σ w_k (I_k − A)`` (:mod:`shbmm.data.multilight`).
- Names resolve to the rig's order, whatever order a list gives.
- Every number is bounded when the file is read (:mod:`shbmm._util.validation`: integers to
  ``MAX_INT``, numbers finite), the image table to :data:`MAX_IMAGES` images, so a protocol
  cannot exhaust memory or overflow once the work has started.
- A validation error is one ``ValueError`` line (:mod:`shbmm._util.validation`):
  ``<file>: <dotted.key>: <problem>; allowed: ..``.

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
import os
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

from shbmm._util.validation import (
    MAX_INT,
    check_bool,
    check_choice,
    check_int,
    check_list,
    check_name,
    check_str,
    check_table,
    fail,
    got,
    load_toml,
)
from shbmm.data.disk import KINDS as DISK_KINDS
from shbmm.data.disk import DataSource
from shbmm.experiment.sources import DATA_KEYS, parse_data
from shbmm.scene.rigs import Rig, get_rig

__all__ = [
    "MAX_IMAGES",
    "MAX_MULTILIGHT",
    "MAX_SUBJECTS",
    "WEIGHT_RANGE",
    "MultiLight",
    "Protocol",
    "World",
    "load_protocol",
    "parse_protocol",
    "protocol_rig",
]

#: Bounds of the raw multi-light weights (normalised to sum 1 afterwards, so only their ratio
#: matters): finite and far from where drawing and summing them can overflow or underflow.
WEIGHT_RANGE = (1e-6, 1e6)

#: Most synthetic identities of a test set (or a world set): 147 times PIE's 68; a split's
#: distances grow with the square of the gallery, and each identity is rendered and fitted.
MAX_SUBJECTS = 10_000

#: Most multi-light images per subject and pose (the paper's 18 and far beyond).
MAX_MULTILIGHT = 1_000

#: Most images of the image table (test set, or world set): each is rendered and fitted, and
#: the table, its fits and the probes' distances are held in memory.
MAX_IMAGES = 1_000_000

DATASETS = {"synthetic-pie": "pie", "synthetic-yaleb": "yaleb", "synthetic-pie-yaw": "pie-yaw"} | {
    k: k for k in DISK_KINDS
}
ROW_COLUMNS = ("pose", "illumination")
COL_COLUMNS = ("pose", "illumination", "kind", "subset")
KINDS = ("single", "ambient", "multi")
_KEYS = {
    "": (
        "name",
        "description",
        "dataset",
        "subjects",
        "images",
        "multilight",
        "gallery",
        "probes",
        "cells",
        "data",
        "world",
    ),
    "data": DATA_KEYS,
    "subjects": ("count", "list", "first"),
    "images": ("poses", "illuminations"),
    "multilight": ("per_subject_pose", "lights", "weights", "seed"),
    "gallery": ("poses", "illumination", "images_per_subject", "seed"),
    "probes": ("poses", "illuminations", "exclude_gallery"),
    "cells": ("rows", "cols"),
    "world": ("subjects", "poses", "illuminations", "multilight"),
}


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
class World:
    """``[world]``: identities a recognizer may learn on, rendered and fitted like the test set.

    Attributes
    ----------
    subjects : tuple of int
        Identity seeds, none of them a test subject.
    poses, illuminations : tuple of str
        Rig names, in rig order.
    multilight : MultiLight or None
    """

    subjects: tuple[int, ...]
    poses: tuple[str, ...]
    illuminations: tuple[str, ...]
    multilight: MultiLight | None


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
    world : World or None
        ``[world]``, None when absent.
    source : str
        File name (or ``source=`` of :func:`parse_protocol`) that every error names.
    path : Path or None
        The file read by :func:`load_protocol`.
    sha256 : str
        Of the file bytes; for a dict, of its canonical JSON.
    data : DataSource or None
        The data set on disk (``[data]``); None for synthetic ones. ``subjects`` are then
        ranks among its sorted subject names and ``rig`` its kind (:func:`protocol_rig`).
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
    data: DataSource | None = None
    disk_rig: Rig | None = dataclasses.field(default=None, repr=False, compare=False)
    world: World | None = None


def protocol_rig(protocol: Protocol) -> Rig:
    """The rig of a protocol: a synthetic one, or a disk data set's poses and illuminations."""
    return protocol.disk_rig if protocol.disk_rig is not None else get_rig(protocol.rig)


# --- parsing ---------------------------------------------------------------------------------
def _pair(src, key, v, kind) -> tuple:
    num = (int,) if kind is int else (int, float)
    ok = isinstance(v, list) and len(v) == 2
    if not ok or not all(isinstance(x, num) and not isinstance(x, bool) for x in v):
        fail(src, key, f"expected [low, high] of {kind.__name__}s, {got(v)}")
    return kind(v[0]), kind(v[1])


def _pick(src, key, v, allowed: list, *, every: bool = True, empty: bool = False) -> tuple:
    """``"all"`` or a list of distinct values of ``allowed``: in ``allowed`` order if ``every``."""
    if every and v == "all":
        return tuple(allowed)
    what = '"all" or a list' if every else "a list"
    if not isinstance(v, list) or (not v and not empty):
        fail(src, key, f"expected {what} of values, {got(v)}", allowed)
    for x in v:
        check_choice(src, key, x, allowed)
    if len(set(v)) != len(v):
        fail(src, key, f"duplicate values in {v!r}")
    return tuple(a for a in allowed if a in v) if every else tuple(v)


def _illuminations(src, key, v, info: dict[str, tuple[str, int]], kinds) -> tuple[str, ...]:
    """Resolve ``"all"`` | names | ``{subsets, kinds}``; ``info``: name -> (kind, subset)."""
    if not isinstance(v, dict):
        return _pick(src, key, v, list(info))
    picked, subsets = list(info), sorted({s for _, s in info.values() if s > 0})
    check_table(src, key, v, ["subsets", "kinds"])
    for k, i, allowed in (("kinds", 0, list(kinds)), ("subsets", 1, subsets)):
        if k in v:
            sel = _pick(src, f"{key}.{k}", v[k], allowed, every=False)
            picked = [n for n in picked if info[n][i] in sel]
    if not picked:
        fail(src, key, f"{v!r} selects no illuminations")
    return tuple(picked)


def _subjects(src, sub) -> tuple[int, ...]:
    """``[subjects]``: ``count`` or ``list`` of identity seeds."""
    check_table(src, "subjects", sub, _KEYS["subjects"])
    if len(sub) - ("first" in sub) != 1 or ("first" in sub and "count" not in sub):
        fail(
            src,
            "subjects",
            f"expected exactly one of count, list (first only with count), got {sorted(sub)}",
        )
    return _seeds(src, "subjects", sub)


def _seeds(src, key: str, sub: dict) -> tuple[int, ...]:
    """Identity seeds of ``{first, count}`` or ``{list}``: at most :data:`MAX_SUBJECTS`, each
    at most :data:`~shbmm._util.validation.MAX_INT` (checked before the range is made)."""
    if "count" in sub:
        count = check_int(src, f"{key}.count", sub["count"], low=2, high=MAX_SUBJECTS)
        high = MAX_INT - count + 1  # the last seed is an integer too
        first = check_int(src, f"{key}.first", sub.get("first", 0), low=0, high=high)
        return tuple(range(first, first + count))
    item = partial(check_int, low=0)
    return tuple(
        check_list(
            src, f"{key}.list", sub["list"], item=item, min_len=2, max_len=MAX_SUBJECTS, unique=True
        )
    )


def _multilight(src, ml, info, ills) -> MultiLight:
    """``[multilight]``; ``info``: illumination -> (kind, subset), ``ills`` the image set."""
    check_table(src, "multilight", ml, _KEYS["multilight"], required=("per_subject_pose",))
    flashes = [n for n in ills if info[n][0] == "single"]
    ambient = [n for n, (k, _) in info.items() if k == "ambient"]
    if not flashes or not set(ambient) <= set(ills):
        msg = "multi-light images A + Σ w_k (I_k − A) need the ambient image and a flash"
        fail(src, "images.illuminations", msg, ambient)
    lights = _pair(src, "multilight.lights", ml.get("lights", [2, 4]), int)
    if not 1 <= lights[0] <= lights[1] <= len(flashes):
        msg = f"expected 1 <= low <= high <= {len(flashes)} ({len(flashes)} flashes)"
        fail(src, "multilight.lights", f"{msg}, got {list(lights)}")
    weights = _pair(src, "multilight.weights", ml.get("weights", [0.2, 1.0]), float)
    if not (WEIGHT_RANGE[0] <= weights[0] <= weights[1] <= WEIGHT_RANGE[1]):
        fail(
            src,
            "multilight.weights",
            f"expected {WEIGHT_RANGE[0]:g} <= low <= high <= {WEIGHT_RANGE[1]:g}, "
            f"got {list(weights)}",
        )
    n_multi = check_int(
        src, "multilight.per_subject_pose", ml["per_subject_pose"], low=1, high=MAX_MULTILIGHT
    )
    seed = check_int(src, "multilight.seed", ml.get("seed", 0), low=0)
    return MultiLight(n_multi, lights, weights, seed)


def _gallery(src, gal, poses, ills, flashes) -> tuple:
    """``[gallery]``: ``(poses, illumination, images_per_subject, seed)``."""
    check_table(src, "gallery", gal, _KEYS["gallery"])
    choices = ["each", "random", *ills]
    if "illumination" not in gal:
        fail(src, "gallery.illumination", "missing required key", choices)
    g_ill = gal["illumination"]
    if not isinstance(g_ill, str) or g_ill not in choices:
        fail(src, "gallery.illumination", f"unknown {g_ill!r}", choices)
    if g_ill in ("each", "random") and not flashes:
        fail(src, "gallery.illumination", f"{g_ill!r} needs flashes in images.illuminations")
    g_poses = _pick(src, "gallery.poses", gal.get("poses", "all"), list(poses))
    key, per_subject = "gallery.images_per_subject", gal.get("images_per_subject", 1)
    if g_ill == "random":
        per_subject = check_int(src, key, per_subject, low=1, high=len(flashes))
    elif check_int(src, key, per_subject, low=1) != 1:
        fail(src, key, f"expected 1 unless gallery.illumination = 'random', got {per_subject}")
    g_seed = check_int(src, "gallery.seed", gal.get("seed", 0), low=0)
    return g_poses, g_ill, per_subject, g_seed


def _probes(src, pro, poses, pinfo) -> tuple:
    """``[probes]``: ``(poses, illuminations, exclude_gallery)``; ``pinfo`` as ``info``."""
    check_table(src, "probes", pro, _KEYS["probes"])
    exclude = check_bool(src, "probes.exclude_gallery", pro.get("exclude_gallery", True))
    p_poses = _pick(src, "probes.poses", pro.get("poses", "all"), list(poses))
    p_ills = _illuminations(
        src, "probes.illuminations", pro.get("illuminations", "all"), pinfo, KINDS
    )
    return p_poses, p_ills, exclude


def _cells(src, cel, g_ill) -> tuple:
    """``[cells]``: ``(rows, cols)``."""
    check_table(src, "cells", cel, _KEYS["cells"])
    rows = _pick(src, "cells.rows", cel.get("rows", ["pose"]), ROW_COLUMNS, every=False, empty=True)
    cols = _pick(src, "cells.cols", cel.get("cols", ["pose"]), COL_COLUMNS, every=False, empty=True)
    if not rows and not cols:  # the results would have no cell to be counted in
        fail(src, "cells", "rows and cols are both empty; name a column of either", COL_COLUMNS)
    if g_ill == "random" and "illumination" in rows:
        fail(src, "cells.rows", "a random gallery has no single illumination", ["pose"])
    return rows, cols


def _world(src, wld, rig, info, poses, ills, multilight, subjects) -> World:
    """``[world]``: other identities, never test subjects (refused with one line)."""
    check_table(src, "world", wld, _KEYS["world"], required=("subjects",))
    sub = check_table(src, "world.subjects", wld["subjects"], ("first", "count", "list"))
    if "list" in sub and len(sub) != 1:
        fail(src, "world.subjects", f"expected list or first/count, got {sorted(sub)}")
    if "list" not in sub and "count" not in sub:
        fail(src, "world.subjects", "expected {first = .., count = ..} or {list = [..]}")
    seeds = _seeds(src, "world.subjects", sub)
    both = sorted(set(seeds) & set(subjects))
    if both:
        shown = ", ".join(map(str, both[:5])) + (", ..." if len(both) > 5 else "")
        fail(
            src,
            "world.subjects",
            f"{len(both)} seeds ({shown}) are also test subjects; a "
            "world set must be other identities",
        )
    w_poses = _pick(src, "world.poses", wld.get("poses", list(poses)), list(rig.poses))
    w_ills = _illuminations(
        src, "world.illuminations", wld.get("illuminations", list(ills)), info, KINDS[:2]
    )
    n_multi = multilight.per_subject_pose if multilight else 0
    n_multi = check_int(
        src, "world.multilight", wld.get("multilight", n_multi), low=0, high=MAX_MULTILIGHT
    )
    ml = None
    if n_multi:
        base = (
            {
                "lights": list(multilight.lights),
                "weights": list(multilight.weights),
                "seed": multilight.seed,
            }
            if multilight
            else {}
        )
        try:
            ml = _multilight(src, base | {"per_subject_pose": n_multi}, info, w_ills)
        except ValueError as exc:
            fail(src, "world.multilight", str(exc).split(": ", 2)[-1])
    _table_size(src, "world.subjects", seeds, w_poses, len(w_ills) + n_multi)
    return World(seeds, w_poses, w_ills, ml)


def _table_size(src, key: str, subjects, poses, per_pose: int) -> None:
    """Refuse an image table of more than :data:`MAX_IMAGES` images (named by ``key``) now,
    not when the renders or the fits run out of memory."""
    n = len(subjects) * len(poses) * per_pose
    if n > MAX_IMAGES:
        fail(
            src,
            key,
            f"{len(subjects)} subjects x {len(poses)} poses x {per_pose} illuminations make "
            f"{n} images, more than {MAX_IMAGES}",
        )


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
    top = check_table(src, "", data, _KEYS[""], required=("name", "dataset", "gallery"))
    name = check_name(src, "name", top["name"])
    description = check_str(src, "description", top.get("description", ""))
    dataset = check_choice(src, "dataset", top["dataset"], DATASETS)
    disk = None
    if dataset in DISK_KINDS:
        base = Path(source).parent if Path(source).is_file() else Path.cwd()
        disk, rig, subjects = parse_data(src, dataset, top.get("data"), top.get("subjects"), base)
    elif "subjects" not in top or "data" in top:
        fail(
            src,
            "subjects" if "data" not in top else "data",
            "missing required key" if "data" not in top else "only for data sets on disk",
        )
    else:
        rig, subjects = get_rig(DATASETS[dataset]), _subjects(src, top["subjects"])

    img = check_table(src, "images", top.get("images", {}), _KEYS["images"])
    poses = _pick(src, "images.poses", img.get("poses", "all"), list(rig.poses))
    info = {n: (i.kind, i.subset) for n, i in rig.illuminations.items()}
    ills = _illuminations(
        src, "images.illuminations", img.get("illuminations", "all"), info, KINDS[:2]
    )
    flashes = [n for n in ills if info[n][0] == "single"]
    multilight = _multilight(src, top["multilight"], info, ills) if "multilight" in top else None
    g_poses, g_ill, per_subject, g_seed = _gallery(src, top["gallery"], poses, ills, flashes)
    multi = multilight.names if multilight else ()
    pinfo = {n: info[n] for n in ills} | {n: ("multi", 0) for n in multi}
    p_poses, p_ills, exclude = _probes(src, top.get("probes", {}), poses, pinfo)
    _table_size(src, "subjects", subjects, poses, len(ills) + len(multi))
    rows, cols = _cells(src, top.get("cells", {}), g_ill)
    world = None
    if "world" in top and disk is not None:
        fail(
            src,
            "world",
            "a world set is rendered from synthetic identities; a data set on "
            "disk has none (use its own training subjects as a separate protocol)",
        )
    if "world" in top:
        world = _world(src, top["world"], rig, info, poses, ills, multilight, subjects)

    digest = hashlib.sha256(json.dumps(data, sort_keys=True, default=str).encode()).hexdigest()
    return Protocol(
        name,
        description,
        dataset,
        rig.name,
        subjects,
        poses,
        ills,
        multilight,
        g_poses,
        g_ill,
        per_subject,
        g_seed,
        p_poses,
        p_ills,
        exclude,
        rows,
        cols,
        source,
        None,
        digest,
        disk,
        rig if disk else None,
        world,
    )


def load_protocol(path: str | Path, *, data: str | os.PathLike | None = None) -> Protocol:
    """Read and validate a protocol TOML file.

    Parameters
    ----------
    path : path-like
    data : path-like, optional
        The data set's folder (or manifest) in place of ``[data] path``, relative to the
        working folder: a real archive where the user keeps it (``shbmm run --data``).

    Returns
    -------
    Protocol
        With ``path`` and ``sha256`` of the file bytes.
    """
    path = Path(path)
    doc, raw = load_toml(path)
    if data is not None:
        if doc.get("dataset") not in DISK_KINDS:
            fail(path, "dataset", f"--data is for data sets on disk {DISK_KINDS}, not this one")
        table = doc.get("data") if isinstance(doc.get("data"), dict) else {}
        doc = doc | {"data": table | {"path": str(Path(data).resolve())}}
    proto = parse_protocol(doc, source=str(path))
    return dataclasses.replace(proto, path=path, sha256=hashlib.sha256(raw).hexdigest())
