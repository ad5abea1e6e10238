"""Data sets on disk as image tables: every file read once, checked, hashed and kept by path.

A :class:`DataSource` names a folder or manifest and how to read it (``[data]`` of a protocol,
:mod:`shbmm.experiment.protocol`); :meth:`DataSource.listing` lists its images from their names
only (:mod:`shbmm.data.folders`, :mod:`shbmm.data.manifest`), :meth:`DataSource.rig` gives the
poses and illuminations a protocol is checked against, and :func:`disk_table` reads every
listed file once, one at a time (no image is kept), into the rows the runner fits:

``image_id, subject, seed, pose, illumination, kind, azimuth, elevation, subset, rig, file,
path, sha256, height, width, landmarks, landmark_set``

``seed`` is the subject's rank among the source's sorted subject names (the protocol's
``subjects`` count and list refer to it); ``path`` is absolute; ``sha256`` is of the file's
bytes, the image's identity in the fit cache; ``landmarks`` an (L, 2) array in the order of
``landmark_set`` (``shbmm``: the model's own names; ``ibug68``: :mod:`shbmm.data.ibug`).

**Nothing is dropped silently.** A file that cannot be read or decoded, has no landmarks, or is
of another size than the others of its data set is left out of the table and returned in
``skipped`` (``{"image": file, "reason": "read: ..." | "landmarks: ..."}``), which the runner
writes to results.json; so are files whose names do not parse.
"""

from __future__ import annotations

import hashlib
import re
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from shbmm._util.io import read_png
from shbmm.data.folders import PIE_PATTERN, pie_files, yale_files
from shbmm.data.ibug import read_ibug_csv, read_pts, to_ibug68
from shbmm.data.landmarks import read_landmarks
from shbmm.data.manifest import manifest_files
from shbmm.geometry.mesh import face_mesh
from shbmm.scene.rigs import Illumination, Rig, get_rig, light_direction

__all__ = ["KINDS", "DataSource", "disk_table"]

#: Data-set kinds read from disk.
KINDS = ("yaleb-folder", "pie-folder", "manifest")


@dataclass(frozen=True)
class DataSource:
    """A data set on disk (see the module docstring).

    Attributes
    ----------
    kind : {'yaleb-folder', 'pie-folder', 'manifest'}
    path : Path
        The folder (or the manifest CSV).
    landmarks : str or None
        ``'pts'``: a ``<stem>.pts`` beside each image; else a CSV file (one row per image, by
        ``path``/``image_id``/``file``, or per subject and pose, by ``subject, pose``) with
        columns ``lm_<name>_u/v`` or ``x0 .. y67``; None: the manifest's own columns.
    gamma : float or None
        Display gamma to undo (:func:`shbmm.data.images.read_image`).
    pattern, poses, ambient
        CMU-PIE style names (:func:`shbmm.data.folders.pie_files`); ``poses`` as pairs.
    origin : float
        Subtracted from iBUG coordinates (1 for files counted from 1).
    """

    kind: str
    path: Path
    landmarks: str | None = None
    gamma: float | None = None
    pattern: str = PIE_PATTERN
    poses: tuple[tuple[str, str], ...] = ()
    ambient: tuple[str, ...] = ("01",)
    origin: float = 0.0

    @property
    def root(self) -> Path:
        """The folder image paths are relative to."""
        return self.path.parent if self.kind == "manifest" else self.path

    def listing(self) -> tuple[pd.DataFrame, list[dict]]:
        """Images from their names only (nothing decoded) and the files rejected by name."""
        if self.kind == "yaleb-folder":
            return yale_files(self.path)
        if self.kind == "pie-folder":
            return pie_files(
                self.path, pattern=self.pattern, poses=dict(self.poses), ambient=self.ambient
            )
        return manifest_files(self.path), []

    def subjects(self, table: pd.DataFrame | None = None) -> list[str]:
        """Sorted subject names (the protocol's subject numbers index them)."""
        table = self.listing()[0] if table is None else table
        return sorted(table["subject"].astype(str).unique())

    def rig(self, table: pd.DataFrame | None = None) -> Rig:
        """Poses and illuminations of the listing as a :class:`Rig` (the Yale-B rig's 65 lights
        for Yale folders, so protocols select them by subset)."""
        table = self.listing()[0] if table is None else table
        poses = {p: (np.nan, np.nan) for p in sorted(table["pose"].unique())}
        if self.kind == "yaleb-folder":
            return Rig(self.kind, poses, get_rig("yaleb").illuminations)
        ills = {}
        first = table.drop_duplicates("illumination").sort_values("illumination")
        for r in first.itertuples(index=False):
            a, e = float(r.azimuth), float(r.elevation)
            d = (
                None
                if r.kind == "ambient"
                else (
                    light_direction(a, e)
                    if np.isfinite(a) and np.isfinite(e)
                    else np.full(3, np.nan)
                )
            )
            ills[r.illumination] = Illumination(r.illumination, d, 0.0, 0.0, a, e, int(r.subset))
        return Rig(self.kind, poses, ills)


def _file_landmarks(src: DataSource, rows: pd.DataFrame, names: list[str]):
    """Per row: ``(landmarks (L, 2), set)`` or ``(None, reason)``."""
    spec, root = src.landmarks, src.root
    if spec == "pts" or (spec is None and "landmarks" in rows.columns):
        out = []
        for r in rows.itertuples(index=False):
            f = root / Path(r.file).with_suffix(".pts") if spec == "pts" else None
            if spec is None and not (isinstance(r.landmarks, str) and r.landmarks.strip()):
                out.append((None, "landmarks: empty 'landmarks' cell"))
                continue
            f = f if f is not None else root / str(r.landmarks).strip()
            if not f.is_file():
                out.append((None, f"landmarks: no landmark file {f.name}"))
                continue
            try:
                out.append(_one_file(f, names, r.file, src.origin))
            except ValueError as exc:
                out.append((None, f"landmarks: {exc}"))
        return out
    table = rows if spec is None else _read_table(root / spec)
    return _columns(table, rows, names, src.origin, spec)


def _one_file(f: Path, names, image, origin) -> tuple[np.ndarray, str]:
    if f.suffix.lower() == ".pts":
        return read_pts(f, origin=origin), "ibug68"
    cols = set(pd.read_csv(f, nrows=0).columns)
    if {"x0", "y0"} <= cols:
        return read_ibug_csv(f, image=image, origin=origin), "ibug68"
    return read_landmarks(f, names, image=image), "shbmm"


def _read_table(path: Path) -> pd.DataFrame:
    from shbmm.data.landmarks import read_csv_rows

    return read_csv_rows(path)


def _columns(table: pd.DataFrame, rows: pd.DataFrame, names, origin, spec):
    """Landmarks from columns of ``table`` (the manifest itself, or a CSV ``spec``) for ``rows``."""
    cols = set(table.columns)
    ib = 68 if {"x67", "y67"} <= cols else 5 if {"x4", "y4"} <= cols else 0
    if ib:
        xy = [f"{c}{i}" for i in range(ib) for c in "xy"]
        lm_set = "ibug68"
    else:
        xy = [f"lm_{n}_{c}" for n in names for c in "uv"]
        lm_set = "shbmm"
        if not any(c in cols for c in xy):
            why = "no landmark columns" + (f" in {spec}" if spec else "")
            return [(None, f"landmarks: {why} (lm_<name>_u/v, x0..x67/y0..y67)")] * len(rows)
    vals = table.reindex(columns=xy).apply(pd.to_numeric, errors="coerce").to_numpy(float)
    if spec is None:  # the manifest's own columns: row for row
        at = np.arange(len(rows))
    else:
        at = _match(table, rows, spec)
    out = []
    for i in at:
        if i < 0:
            out.append((None, f"landmarks: no row for this image in {spec}"))
            continue
        pts = vals[i].reshape(-1, 2)
        pts = to_ibug68(pts - origin) if ib else pts
        ok = np.isfinite(pts).all(1).sum() >= 4
        out.append((pts, lm_set) if ok else (None, "landmarks: fewer than 4 points given"))
    return out


def _match(table: pd.DataFrame, rows: pd.DataFrame, spec) -> np.ndarray:
    """Row of ``table`` for each image row (-1: none), by file or by (subject, pose)."""
    key = next((c for c in ("path", "file", "image_id") if c in table.columns), None)
    if key is not None:
        names = table[key].astype(str).map(lambda p: Path(p).name.split(".")[0])
        index = {n: i for i, n in enumerate(names)}
        return np.array([index.get(Path(f).name.split(".")[0], -1) for f in rows["file"]])
    if {"subject", "pose"} <= set(table.columns):
        index = {
            (str(s), str(p)): i
            for i, (s, p) in enumerate(zip(table["subject"], table["pose"], strict=True))
        }
        return np.array(
            [
                index.get((str(s), str(p)), -1)
                for s, p in zip(rows["subject"], rows["pose"], strict=True)
            ]
        )
    raise ValueError(f"{spec}: expected a path, file or image_id column, or subject and pose")


def _one_line(exc: Exception, path: Path) -> str:
    """An error's text without the file's path and the codec's log prefixes (time stamps)."""
    text = str(exc.strerror if isinstance(exc, OSError) and exc.strerror else exc)
    text = text.removeprefix(f"{path}: ")
    return re.sub(r"\[(ERROR|WARN)[^\]]*\]\s*(global \S+ \S+\s*)?", "", text).strip()


def disk_table(source: DataSource) -> tuple[pd.DataFrame, list[dict]]:
    """Every image of ``source`` read and checked once (module docstring).

    Returns
    -------
    table : pandas.DataFrame
        The readable images with landmarks, sorted by subject, pose, illumination.
    skipped : list of dict
        ``{"image": file, "reason": ...}``: every listed or named file not in ``table``.
    """
    listing, skipped = source.listing()
    names = face_mesh().landmark_names
    subjects = {s: i for i, s in enumerate(source.subjects(listing))}
    marks = _file_landmarks(source, listing, names) if len(listing) else []
    keep, info = [], []
    for i, r in enumerate(listing.itertuples(index=False)):
        path = Path(r.file) if Path(r.file).is_absolute() else source.root / r.file
        try:
            raw = path.read_bytes()
            img = read_png(path)
        except (OSError, ValueError) as exc:
            skipped.append({"image": r.file, "reason": f"read: {_one_line(exc, path)}"})
            continue
        lm, lm_set = marks[i]
        if lm is None:
            skipped.append({"image": r.file, "reason": lm_set})
            continue
        keep.append(i)
        info.append((str(path.resolve()), hashlib.sha256(raw).hexdigest(), *img.shape, lm, lm_set))
    cols = ["path", "sha256", "height", "width", "landmarks", "landmark_set"]
    table = listing.iloc[keep].reset_index(drop=True)
    extra = pd.DataFrame(info, columns=cols)
    table = pd.concat(
        [
            table[
                [
                    c
                    for c in table.columns
                    if not c.startswith(("lm_", "x", "y")) and c not in ("landmarks", "row")
                ]
            ],
            extra,
        ],
        axis=1,
    )
    if len(table):
        size = Counter(zip(table["height"], table["width"], strict=True)).most_common(1)[0][0]
        odd = (table["height"] != size[0]) | (table["width"] != size[1])
        odd_rows = table.loc[odd, ["file", "height", "width"]].itertuples(index=False)
        skipped += [
            {
                "image": f,
                "reason": f"read: {h} x {w} pixels, the data set's images are "
                f"{size[0]} x {size[1]}",
            }
            for f, h, w in odd_rows
        ]
        table = table[~odd]
    stems = table["file"].map(lambda f: Path(f).name.split(".")[0])
    ids = (
        stems
        if not stems.duplicated().any()
        else table["file"].map(lambda f: str(Path(f).with_suffix("")).replace("\\", "/"))
    )
    table = table.assign(
        image_id=ids, seed=table["subject"].map(subjects).astype(int), rig=source.kind
    )
    table = table.sort_values(["seed", "pose", "illumination"], kind="stable")
    front = [
        "image_id",
        "subject",
        "seed",
        "pose",
        "illumination",
        "kind",
        "azimuth",
        "elevation",
        "subset",
        "rig",
        "file",
    ]
    return table[front + cols].reset_index(drop=True), skipped
