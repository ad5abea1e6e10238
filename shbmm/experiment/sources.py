"""The ``[data]`` table of a protocol whose images are on disk (Yale B, CMU-PIE, a manifest).

::

    dataset = "yaleb-folder"          # or "pie-folder", "manifest"
    [data]
    path = "CroppedYale"              # folder (manifest: the CSV), relative to the protocol file
    landmarks = "pts"                 # a <stem>.pts beside each image, or a CSV file (optional
                                      # for a manifest with landmark columns)
    gamma = 2.2                       # display gamma to undo (optional)
    pattern = '(?P<subject>\\d+)_(?P<camera>\\d+)_(?P<flash>\\d+)'   # pie-folder only
    poses = { 27 = "frontal", 05 = "side", 22 = "profile" }         # pie-folder: camera -> pose
    ambient = ["01"]                  # pie-folder: the no-flash flash
    origin = 0                        # subtracted from iBUG coordinates (1: counted from 1)

``[subjects]`` is optional for these (default all): ``count = N`` takes the first N subject
names in sorted order, ``list`` names them (or gives their ranks). Poses and illuminations are
the ones the files have (a Yale folder's are the Yale-B rig's 65 names, so ``subsets`` select
them). :func:`parse_data` checks it all against the files' names; reading and checking each
file is :func:`shbmm.data.disk.disk_table`'s, at run time.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from shbmm._util.validation import (
    check_float,
    check_int,
    check_list,
    check_str,
    check_table,
    fail,
)
from shbmm.data.disk import DataSource, disk_table
from shbmm.data.folders import PIE_PATTERN
from shbmm.scene.rigs import Rig

__all__ = ["DATA_KEYS", "disk_rows", "parse_data"]

DATA_KEYS = ("path", "landmarks", "gamma", "pattern", "poses", "ambient", "origin")


def parse_data(src: str, kind: str, data, subjects, base: Path) -> tuple[DataSource, Rig, tuple]:
    """``[data]`` and ``[subjects]`` of a disk data set: the source, its rig and the subject
    ranks; one ``<file>: <key>: <problem>`` line for anything wrong."""
    if data is None:
        fail(src, "data", f"dataset {kind!r} needs a [data] table with its path")
    check_table(src, "data", data, DATA_KEYS, required=("path",))
    path = Path(check_str(src, "data.path", data["path"]))
    path = path if path.is_absolute() else base / path
    if kind == "manifest" and not path.is_file():
        fail(src, "data.path", f"no manifest file {path}")
    if kind != "manifest" and not path.is_dir():
        fail(src, "data.path", f"no folder {path}")
    lm = data.get("landmarks")
    if lm is not None:
        check_str(src, "data.landmarks", lm)
        if lm != "pts" and not (base / lm).is_file() and not Path(lm).is_file():
            fail(src, "data.landmarks", f"expected 'pts' or a CSV file, no file {lm!r}")
        lm = lm if lm == "pts" else str(Path(lm) if Path(lm).is_absolute() else base / lm)
    elif kind != "manifest":
        fail(src, "data.landmarks", "a folder needs landmarks: 'pts' or a CSV file")
    gamma = data.get("gamma")
    gamma = None if gamma is None else check_float(src, "data.gamma", gamma, low=0, low_open=True)
    pie = {k: data[k] for k in ("pattern", "poses", "ambient") if k in data}
    if pie and kind != "pie-folder":
        fail(src, f"data.{next(iter(pie))}", f"only for dataset 'pie-folder', not {kind!r}")
    pattern = check_str(src, "data.pattern", data.get("pattern", PIE_PATTERN))
    poses = data.get("poses", {})
    if not isinstance(poses, dict):
        fail(src, "data.poses", "expected a table camera = pose name")
    poses = tuple((str(k), check_str(src, f"data.poses.{k}", v)) for k, v in poses.items())
    ambient = tuple(check_list(src, "data.ambient", data.get("ambient", ["01"]), item=check_str))
    origin = check_float(src, "data.origin", data.get("origin", 0.0))
    source = DataSource(kind, path, lm, gamma, pattern, poses, ambient, origin)
    try:
        listing, _ = source.listing()
    except ValueError as exc:
        fail(src, "data", str(exc))
    if listing.empty:
        fail(src, "data.path", f"no {kind} image names found under {path}")
    names = source.subjects(listing)
    return source, source.rig(listing), _ranks(src, subjects, names)


def _ranks(src, sub, names: list[str]) -> tuple[int, ...]:
    """Subject ranks from ``[subjects]`` (absent: all)."""
    if sub is None:
        return tuple(range(len(names)))
    check_table(src, "subjects", sub, ("count", "list"))
    if len(sub) != 1:
        fail(src, "subjects", f"expected exactly one of count, list, got {sorted(sub)}")
    if "count" in sub:
        n = check_int(src, "subjects.count", sub["count"], low=2, high=len(names))
        return tuple(range(n))
    out = []
    for i, v in enumerate(check_list(src, "subjects.list", sub["list"], min_len=2, unique=True)):
        if isinstance(v, str) and v in names:
            out.append(names.index(v))
        elif isinstance(v, int) and not isinstance(v, bool) and 0 <= v < len(names):
            out.append(v)
        else:
            fail(src, f"subjects.list[{i}]", f"unknown subject {v!r}", names[:6])
    return tuple(out)


def disk_rows(protocol) -> pd.DataFrame:
    """The protocol's rows of its disk data set, read and checked (:func:`disk_table`): its
    subjects, poses and illuminations; ``attrs["skipped"]`` lists every file of the data set
    left out (unreadable, no landmarks, another size, a name that does not parse)."""
    table, skipped = disk_table(protocol.data)
    keep = (
        table["seed"].isin(protocol.subjects)
        & table["pose"].isin(protocol.images_poses)
        & table["illumination"].isin(protocol.images_illuminations)
    )
    table = table[keep].reset_index(drop=True)
    table["gamma"] = float(protocol.data.gamma or 0.0)  # 0: a linear camera
    table.attrs["skipped"] = skipped
    return table
