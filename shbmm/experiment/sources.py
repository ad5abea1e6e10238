"""The ``[data]`` table of a protocol whose images are on disk (Yale B, CMU-PIE, a manifest).

::

    dataset = "yaleb-folder"          # or "pie-folder", "manifest"
    [data]
    path = "CroppedYale"              # folder (manifest: the CSV), relative to the protocol file
    landmarks = "pts"                 # a <stem>.pts beside each image, "detect" (dlib's
                                      # detector, pip install 'shbmm[detect]') or a CSV file
                                      # (optional for a manifest with landmark columns)
    detector = "hog"                  # "detect": dlib's "hog" (default) or "mmod" detector
    upsample = 1                      # "detect": times the image is doubled first (0-3)
    pooling = "subject-pose"          # the median landmarks of a subject and pose for all its
                                      # images (default for "detect" on a folder), or "image"
    contour = false                   # iBUG jaw points used? (default: false with "detect",
                                      # they lie on the silhouette; true for files given)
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
    check_bool,
    check_choice,
    check_float,
    check_int,
    check_list,
    check_str,
    check_table,
    fail,
)
from shbmm.data.detect import DETECTORS, Detector, require_dlib
from shbmm.data.disk import POOLING, DataSource, disk_table
from shbmm.data.folders import PIE_PATTERN
from shbmm.scene.rigs import Rig

__all__ = ["DATA_KEYS", "disk_rows", "parse_data"]

DATA_KEYS = (
    "path",
    "landmarks",
    "gamma",
    "pattern",
    "poses",
    "ambient",
    "origin",
    "detector",
    "upsample",
    "pooling",
    "contour",
)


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
        if lm not in ("pts", "detect") and not (base / lm).is_file() and not Path(lm).is_file():
            fail(src, "data.landmarks", f"expected 'pts', 'detect' or a CSV file, no file {lm!r}")
        if lm not in ("pts", "detect"):
            lm = str(Path(lm) if Path(lm).is_absolute() else base / lm)
    elif kind != "manifest":
        fail(src, "data.landmarks", "a folder needs landmarks: 'pts', 'detect' or a CSV file")
    detector = _detector(src, data, lm)
    default = "subject-pose" if lm == "detect" and kind != "manifest" else "image"
    pooling = check_str(src, "data.pooling", data.get("pooling", default))
    check_choice(src, "data.pooling", pooling, POOLING)
    contour = check_bool(src, "data.contour", data.get("contour", lm != "detect"))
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
    source = DataSource(
        kind, path, lm, gamma, pattern, poses, ambient, origin, detector, pooling, contour
    )
    try:
        listing, _ = source.listing()
    except ValueError as exc:
        fail(src, "data", str(exc))
    if listing.empty:
        fail(src, "data.path", f"no {kind} image names found under {path}")
    names = source.subjects(listing)
    return source, source.rig(listing), _ranks(src, subjects, names)


def _detector(src, data: dict, landmarks) -> Detector | None:
    """The ``detector`` and ``upsample`` of ``landmarks = "detect"`` (refused otherwise); the
    detector's package checked now, before any file is read."""
    given = [k for k in ("detector", "upsample") if k in data]
    if landmarks != "detect":
        if given:
            fail(src, f"data.{given[0]}", "only with landmarks = 'detect'")
        return None
    method = data.get("detector", "hog")
    check_choice(src, "data.detector", method, DETECTORS)
    upsample = check_int(src, "data.upsample", data.get("upsample", 1), low=0, high=3)
    require_dlib(src, "data.landmarks")
    return Detector(method, upsample)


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


def disk_rows(protocol, *, cache=None) -> pd.DataFrame:
    """The protocol's rows of its disk data set, read and checked (:func:`disk_table`): its
    subjects, poses and illuminations, and only those files read. ``attrs["skipped"]`` lists
    every one of them left out (unreadable, no landmarks, another size) and the data set's
    names that do not parse, not the files it does not use (a Yale folder's ambient images
    when no selection names them); ``attrs["landmarks"]`` counts detections (kept in
    ``cache``)."""
    table, skipped = disk_table(
        protocol.data,
        subjects=protocol.subjects,
        poses=protocol.images_poses,
        illuminations=protocol.images_illuminations,
        cache=cache,
    )
    table["gamma"] = float(protocol.data.gamma or 0.0)  # 0: a linear camera
    table.attrs["skipped"] = skipped
    return table
