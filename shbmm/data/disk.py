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
Only the files a protocol asks for (its subjects, poses and illuminations) are read.

**Landmarks** come from the files named (``.pts`` beside each image, a CSV, a manifest's
columns) or, with ``landmarks = "detect"``, from dlib's detector on each file read
(:mod:`shbmm.data.detect`, kept in the cache by the file's hash); ``contour = false``, the
default with ``"detect"``, hides the iBUG jaw line (:func:`~shbmm.data.ibug.inner_points`).
``pooling = "subject-pose"`` gives every image of a subject and pose the median of their
landmarks: an archive's light sweep is one head position (Yale B's 64 flashes in about two
seconds, PIE's 21 in under one), so the images are fitted as one batch sharing their sampled basis
(:func:`shbmm.fitting.fit.fit_images`), and an image whose face the detector misses (a dark
subset-5 light) takes its pose's landmarks from the others; a subject and pose where no image
has landmarks is skipped. ``pooling = "image"`` fits each image with its own landmarks and
skips one without. Counts of detections, misses, pooled images and outliers (landmarks farther
than 0.2 of the face's size from their pose's median) are in ``table.attrs["landmarks"]``.

**Nothing is dropped silently.** A file that cannot be read or decoded, has no landmarks, or is
of another size than the others of its data set is left out of the table and returned in
``skipped`` (``{"image": file, "reason": "read: ..." | "landmarks: ..."}``), which the runner
writes to results.json; so are files whose names do not parse.
"""

from __future__ import annotations

import hashlib
import os
import re
import warnings
from collections import Counter
from collections.abc import Collection
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from shbmm._util.io import read_png
from shbmm.data.detect import Detector, cached_detection
from shbmm.data.folders import PIE_PATTERN, pie_files, yale_files
from shbmm.data.ibug import inner_points, read_ibug_csv, read_pts, to_ibug68
from shbmm.data.landmarks import read_landmarks
from shbmm.data.manifest import manifest_files
from shbmm.geometry.mesh import face_mesh
from shbmm.scene.rigs import Illumination, Rig, get_rig, light_direction

__all__ = ["KINDS", "POOLING", "DataSource", "disk_table", "pool_landmarks"]

#: Data-set kinds read from disk.
KINDS = ("yaleb-folder", "pie-folder", "manifest")
#: How images of one subject and pose share landmarks (module docstring).
POOLING = ("image", "subject-pose")
#: An image's landmarks this far from their pose's median (a share of the face's size) are an
#: outlier: the detector placed them on something else, or the head moved.
OUTLIER = 0.2


@dataclass(frozen=True)
class DataSource:
    """A data set on disk (see the module docstring).

    Attributes
    ----------
    kind : {'yaleb-folder', 'pie-folder', 'manifest'}
    path : Path
        The folder (or the manifest CSV).
    landmarks : str or None
        ``'pts'``: a ``<stem>.pts`` beside each image; ``'detect'``: found by ``detector``;
        else a CSV file (one row per image, by ``path``/``image_id``/``file``, or per subject
        and pose, by ``subject, pose``) with columns ``lm_<name>_u/v`` or ``x0 .. y67``; None:
        the manifest's own columns.
    gamma : float or None
        Display gamma to undo (:func:`shbmm.data.images.read_image`).
    pattern, poses, ambient
        CMU-PIE style names (:func:`shbmm.data.folders.pie_files`); ``poses`` as pairs.
    origin : float
        Subtracted from iBUG coordinates (1 for files counted from 1).
    detector : Detector or None
        With ``landmarks = 'detect'``.
    pooling : {'image', 'subject-pose'}
        Landmarks per image, or the median of a subject and pose's (module docstring).
    contour : bool
        Whether iBUG-68 jaw points are used; False hides them
        (:func:`shbmm.data.ibug.inner_points`: they are on the silhouette, not the model's
        vertices).
    """

    kind: str
    path: Path
    landmarks: str | None = None
    gamma: float | None = None
    pattern: str = PIE_PATTERN
    poses: tuple[tuple[str, str], ...] = ()
    ambient: tuple[str, ...] = ("01",)
    origin: float = 0.0
    detector: Detector | None = None
    pooling: str = "image"
    contour: bool = True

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
    """Per row: ``(landmarks (L, 2), set)`` or ``(None, reason)`` (``'detect'``: all None,
    found as each file is read)."""
    spec, root = src.landmarks, src.root
    if spec == "detect":
        return [(None, "")] * len(rows)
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
    # a detector's table (shbmm landmarks) says why a file has no points
    why = table["reason"].fillna("").astype(str).to_numpy() if "reason" in cols else None
    out = []
    for i in at:
        if i < 0:
            out.append((None, f"landmarks: no row for this image in {spec}"))
            continue
        pts = vals[i].reshape(-1, 2)
        pts = to_ibug68(pts - origin) if ib else pts
        if np.isfinite(pts).all(1).sum() >= 4:
            out.append((pts, lm_set))
        elif why is not None and why[i]:
            out.append((None, f"landmarks: {why[i]} ({Path(spec).name})"))
        else:
            out.append((None, "landmarks: fewer than 4 points given"))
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


def _wanted(listing: pd.DataFrame, ranks: dict, subjects, poses, illuminations) -> pd.DataFrame:
    """The listed files of the subjects (ranks), poses and illuminations asked for (None: all)."""
    keep = np.ones(len(listing), dtype=bool)
    if subjects is not None:
        rank = np.array([ranks.get(str(x), -1) for x in listing["subject"]], dtype=int)
        keep &= np.isin(rank, list(subjects))
    if poses is not None:
        keep &= listing["pose"].isin(list(poses)).to_numpy()
    if illuminations is not None:
        keep &= listing["illumination"].isin(list(illuminations)).to_numpy()
    return listing[keep].reset_index(drop=True)


def _face_size(points: np.ndarray) -> float:
    """RMS distance of landmarks from their centroid, pixels (NaN: hidden points left out)."""
    ok = np.isfinite(points).all(1)
    return (
        float(np.sqrt(((points[ok] - points[ok].mean(0)) ** 2).sum(1).mean())) if ok.any() else 0.0
    )


def pool_landmarks(marks: list) -> tuple[np.ndarray | None, int]:
    """The median landmarks of one subject and pose's images and how many images are outliers.

    Parameters
    ----------
    marks : list of (L, 2) ndarray or None
        Each image's landmarks (None: none found).

    Returns
    -------
    median : (L, 2) ndarray or None
        Point by point over the images that have landmarks (NaN where none shows the point);
        None when no image has any.
    outliers : int
        Images whose mean distance from the median exceeds :data:`OUTLIER` times the face's
        size (:func:`_face_size` of the median).
    """
    have = [m for m in marks if m is not None]
    if not have:
        return None, 0
    stack = np.stack(have)
    with warnings.catch_warnings():  # a point hidden in every image stays NaN
        warnings.simplefilter("ignore", RuntimeWarning)
        med = np.nanmedian(stack, axis=0)
        dist = np.nanmean(np.linalg.norm(stack - med, axis=2), axis=1)
    return med, int(np.sum(dist > OUTLIER * _face_size(med)))


def disk_table(
    source: DataSource,
    *,
    subjects: Collection[int] | None = None,
    poses: Collection[str] | None = None,
    illuminations: Collection[str] | None = None,
    cache: str | os.PathLike | None = None,
) -> tuple[pd.DataFrame, list[dict]]:
    """Every image of ``source`` a protocol asks for, read and checked once (module docstring).

    Parameters
    ----------
    source : DataSource
    subjects, poses, illuminations : collections, optional
        Subject ranks, pose and illumination names to read (None: all); files of others are
        neither read nor reported.
    cache : path-like, optional
        Where detected landmarks are kept (:func:`shbmm.data.detect.cached_detection`).

    Returns
    -------
    table : pandas.DataFrame
        The readable images with landmarks, sorted by subject, pose, illumination;
        ``attrs["landmarks"]`` counts where they came from.
    skipped : list of dict
        ``{"image": file, "reason": ...}``: every listed or named file not in ``table``.
    """
    listing, skipped = source.listing()
    names = face_mesh().landmark_names
    subjects_all = {s: i for i, s in enumerate(source.subjects(listing))}
    listing = _wanted(listing, subjects_all, subjects, poses, illuminations)
    marks = _file_landmarks(source, listing, names) if len(listing) else []
    detect = source.landmarks == "detect"
    counts = Counter()
    read = []  # (row index, path, sha256, shape, landmarks or None, set or reason)
    for i, r in enumerate(listing.itertuples(index=False)):
        path = Path(r.file) if Path(r.file).is_absolute() else source.root / r.file
        try:
            raw = path.read_bytes()
            img = read_png(path)
        except (OSError, ValueError) as exc:
            skipped.append({"image": r.file, "reason": f"read: {_one_line(exc, path)}"})
            continue
        sha = hashlib.sha256(raw).hexdigest()
        lm, lm_set = marks[i]
        if detect:
            found = cached_detection(img, sha, source.detector, cache)
            counts["detected" if found is not None else "not_found"] += 1
            lm, lm_set = (
                (to_ibug68(found.points), "ibug68")
                if found is not None
                else (None, f"landmarks: no face found by {source.detector.describe()}")
            )
        if lm is not None and lm_set == "ibug68" and not source.contour:
            lm = inner_points(lm)
        read.append((i, str(path.resolve()), sha, img.shape, lm, lm_set))
    if source.pooling == "subject-pose":
        read = _pooled(listing, read, counts)
    keep, info = [], []
    for i, path, sha, shape, lm, lm_set in read:
        if lm is None:
            skipped.append({"image": listing["file"].iloc[i], "reason": lm_set})
            continue
        keep.append(i)
        info.append((path, sha, *shape, lm, lm_set))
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
        image_id=ids, seed=table["subject"].map(subjects_all).astype(int), rig=source.kind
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
    table = table[front + cols].reset_index(drop=True)
    table.attrs["landmarks"] = {k: int(counts[k]) for k in sorted(counts)}
    return table, skipped


def _pooled(listing: pd.DataFrame, read: list, counts: Counter) -> list:
    """``read`` with each subject and pose's landmarks replaced by their median
    (:func:`pool_landmarks`); a group with none keeps its reasons."""
    groups: dict = {}
    for n, (i, *_) in enumerate(read):
        key = (listing["subject"].iloc[i], listing["pose"].iloc[i])
        groups.setdefault(key, []).append(n)
    out = list(read)
    for (subject, pose), members in groups.items():
        sets = {read[n][5] for n in members if read[n][4] is not None}
        if len(sets) > 1:  # one median needs one landmark layout
            raise ValueError(f"subject {subject} pose {pose}: landmark sets {sorted(sets)} mixed")
        med, outliers = pool_landmarks([read[n][4] for n in members])
        counts["outliers"] += outliers
        if med is None:
            for n in members:
                out[n] = (*read[n][:4], None, f"{read[n][5]} (nor in any image of its pose)")
            continue
        (lm_set,) = sets
        for n in members:
            counts["pooled"] += read[n][4] is None
            out[n] = (*read[n][:4], med, lm_set)
    return out
