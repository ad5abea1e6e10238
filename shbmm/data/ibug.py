"""Landmarks as real data has them: the iBUG 68-point layout (and dlib's 5 points) on the model.

Real face sets are annotated in the 68-point layout of the iBUG 300-W challenge (Sagonas et al.
[1]_; dlib's ``shape_predictor_68``) or carry 5 points from a detector (dlib's
``shape_predictor_5``), not in the model's own 30-point anthropometric set. Each iBUG point is
given a fixed model vertex here, the vertex nearest its canonical position on the mean face
(:data:`IBUG68_CANONICAL`, millimetres in the frame of :mod:`shbmm.geometry.mesh`), so a fit
driven by 68 points is the same landmark fit (Eq. 4-5) on other vertices
(:func:`landmark_model`).

Correspondence (iBUG numbers 1-68 as in [1]_; "right" is the subject's right, image left, -x):

======== ==================================================================================
points   model position
======== ==================================================================================
1-17     jaw line, right ear level over the chin (9 = menton ``me``) to the left; 92 % of the
         lateral semi-axis, as the model's contour landmarks. Real annotators put these on
         the silhouette, which moves over the face when the head turns: fixed vertices are
         right frontally and only approximate for turned heads (give them NaN there, or use
         the inner points).
18-22    right brow, outer ``br_out_r`` to inner ``br_in_r`` (20 = ``br_mid_r``)
23-27    left brow, inner ``br_in_l`` to outer ``br_out_l`` (25 = ``br_mid_l``)
28-31    nose ridge from the nasion level down to the tip (31 = ``prn``)
32-36    lower nose, right alar base over the subnasale (34 = ``sn``) to the left
37-42    right eye from the outer corner (37 = ``ex_r``) over the upper lid to the inner corner
         (40 = ``en_r``) and back along the lower lid
43-48    left eye from the inner corner (43 = ``en_l``) to the outer (46 = ``ex_l``) and back
49-60    outer lip: right corner (49 = ``ch_r``), upper lip (52 = ``ls``), left corner (55 =
         ``ch_l``), lower lip (58 = ``li``)
61-68    inner lip, right to left along the upper lip, back along the lower
======== ==================================================================================

dlib's 5 points are iBUG 46, 43, 37, 40 (the left eye's outer and inner corners, the right
eye's outer and inner corners) and 34 (below the nose), in that order (:data:`DLIB5_IN_IBUG68`).

Files: ``.pts`` (the 300-W format: ``version: 1``, ``n_points: N``, ``{``, N lines ``x y``,
``}``) of 68 or 5 points, and CSV files with columns ``x0 .. x67, y0 .. y67`` (or
``x0 .. x4, y0 .. y4``), one image per row (a ``path`` or ``image_id`` column picks the row, as
in :func:`shbmm.data.landmarks.read_landmarks`). Coordinates are pixels with the origin at the
centre of the top-left pixel; a file counted from 1 (MATLAB) is read with ``origin=1``.

References
----------
.. [1] C. Sagonas, G. Tzimiropoulos, S. Zafeiriou, M. Pantic, "300 Faces in-the-Wild
   Challenge: The first facial landmark localization challenge", ICCV Workshops 2013.
   :doi:`10.1109/ICCVW.2013.59`
"""

from __future__ import annotations

import dataclasses
import os
from functools import lru_cache
from pathlib import Path

import numpy as np

from shbmm._util.validation import fail
from shbmm.geometry.mesh import CANONICAL_LANDMARKS as _C
from shbmm.geometry.mesh import FaceMesh, lateral_axis

__all__ = [
    "DLIB5_IN_IBUG68",
    "IBUG68_CANONICAL",
    "IBUG68_CONTOUR",
    "IBUG68_NAMES",
    "LANDMARK_SETS",
    "ibug_vertices",
    "inner_points",
    "landmark_model",
    "read_ibug_csv",
    "read_pts",
    "to_ibug68",
]

#: Names of the 68 points, ``ib01`` .. ``ib68`` (iBUG's own numbering).
IBUG68_NAMES = tuple(f"ib{i:02d}" for i in range(1, 69))
#: Row (0-based) in the 68-point layout of each of dlib's 5 points.
DLIB5_IN_IBUG68 = (45, 42, 36, 39, 33)
#: The jaw line's 17 points (iBUG 1-17, rows 0-16): on the silhouette, not on fixed vertices.
IBUG68_CONTOUR = tuple(range(17))
#: Landmark sets a fit can be driven by: the model's own (``shbmm``) or iBUG 68.
LANDMARK_SETS = ("shbmm", "ibug68")


def _canonical() -> np.ndarray:
    """(68, 2) canonical positions (mm) of the iBUG points on the mean face (module docstring)."""
    jy = np.array([36.0, 20.0, 5.0, -10.0, -25.0, -39.0, -52.0, -63.0])
    jaw_r = np.column_stack([-0.92 * lateral_axis(jy), jy])
    jaw_r[-2:, 0] *= [0.92, 0.8]  # the chin narrows faster than the head's axis
    jaw = np.concatenate([jaw_r, [_C["me"]], jaw_r[::-1] * [-1, 1]])

    def mid(a, b, t=0.5):
        return (1 - t) * np.array(_C[a]) + t * np.array(_C[b])

    up = np.array([0.0, 1.5])  # the brow arches between its three anthropometric points
    brow_r = [
        _C["br_out_r"],
        mid("br_out_r", "br_mid_r") + up,
        _C["br_mid_r"],
        mid("br_mid_r", "br_in_r") + up,
        _C["br_in_r"],
    ]
    brow_l = [np.array(p) * [-1, 1] for p in brow_r[::-1]]
    nose = [(0.0, 46.0), (0.0, 35.0), (0.0, 24.0), _C["prn"]]
    lower = [(-12.0, 3.0), (-6.0, 1.0), _C["sn"], (6.0, 1.0), (12.0, 3.0)]
    eye_r = [_C["ex_r"], (-37.0, 48.5), (-26.0, 48.5), _C["en_r"], (-26.0, 41.0), (-37.0, 41.0)]
    eye_l = [_C["en_l"], (26.0, 48.5), (37.0, 48.5), _C["ex_l"], (37.0, 41.0), (26.0, 41.0)]
    outer = [
        _C["ch_r"],
        (-17.0, -17.0),
        (-7.0, -13.5),
        _C["ls"],
        (7.0, -13.5),
        (17.0, -17.0),
        _C["ch_l"],
        (17.0, -30.0),
        (7.0, -33.0),
        _C["li"],
        (-7.0, -33.0),
        (-17.0, -30.0),
    ]
    inner = [
        (-22.0, -24.0),
        (-8.0, -21.5),
        (0.0, -21.0),
        (8.0, -21.5),
        (22.0, -24.0),
        (8.0, -26.5),
        (0.0, -27.0),
        (-8.0, -26.5),
    ]
    parts = [jaw, brow_r, brow_l, nose, lower, eye_r, eye_l, outer, inner]
    return np.concatenate([np.asarray(p, dtype=float).reshape(-1, 2) for p in parts])


#: (68, 2) canonical (x, y) in mm of each iBUG point, rows in iBUG order.
IBUG68_CANONICAL = _canonical()


def ibug_vertices(mesh: FaceMesh) -> np.ndarray:
    """(68,) vertex of each iBUG point on a grid mesh: the front vertex (``|phi| < 90°``)
    nearest its canonical position (:data:`IBUG68_CANONICAL`) in feature coordinates."""
    front = np.flatnonzero(np.abs(mesh.phi) < np.pi / 2)
    d2 = ((mesh.uv[front][None, :, :] - IBUG68_CANONICAL[:, None, :]) ** 2).sum(-1)
    return front[d2.argmin(1)]


@lru_cache(maxsize=8)
def _grid_vertices(resolution: int) -> np.ndarray:
    from shbmm.geometry.mesh import face_mesh

    return ibug_vertices(face_mesh(resolution))


def landmark_model(model, landmark_set: str = "ibug68"):
    """The model with its landmarks replaced by another set (same arrays, same fits otherwise).

    Parameters
    ----------
    model : SHBMM
        On the grid mesh, or imported with iBUG-68 landmark vertices.
    landmark_set : {'ibug68', 'shbmm'}

    Returns
    -------
    SHBMM
        ``mesh.landmark_names`` are :data:`IBUG68_NAMES` (no contour landmarks) for
        ``'ibug68'``; the provenance names the set, so fits are cached apart. ``'shbmm'`` gives
        ``model`` itself.
    """
    if landmark_set not in LANDMARK_SETS:
        raise ValueError(
            f"landmark_set: expected one of {list(LANDMARK_SETS)}, got {landmark_set!r}"
        )
    mesh = model.mesh
    is_ibug = list(mesh.landmarks) == list(IBUG68_NAMES)
    if landmark_set == "shbmm" and is_ibug:
        raise ValueError(
            "landmark_set: the model's landmarks are the iBUG 68 points; give "
            "landmarks in that layout (.pts, x0..x67 columns)"
        )
    if landmark_set == "shbmm" or is_ibug:
        return model
    if mesh.shape == (0, 0):
        raise ValueError(
            "landmark_set: this model has no grid mesh to place iBUG points on; "
            "import it with its 68 landmark vertices"
        )
    idx = _grid_vertices(model.resolution) if model.topology is None else ibug_vertices(mesh)
    topo = dataclasses.replace(
        mesh,
        landmarks=dict(zip(IBUG68_NAMES, map(int, idx), strict=True)),
        contour=np.zeros(0, dtype=int),
    )
    prov = dict(model.provenance) | {"landmarks": landmark_set}
    return dataclasses.replace(model, topology=topo, provenance=prov)


def inner_points(points: np.ndarray) -> np.ndarray:
    """(68, 2) iBUG points with the jaw line (:data:`IBUG68_CONTOUR`) hidden (NaN).

    A detector or an annotator puts the jaw points on the face's silhouette, which slides over
    the face as the head turns; the model has them on fixed vertices. On the synthetic renders
    dlib's jaw points lie 7.4 px (0.2 of the inter-ocular distance) from the vertices', its
    inner points 2.4-3.2 px: the inner points pose the face better.
    """
    out = np.array(points, dtype=float)
    out[list(IBUG68_CONTOUR)] = np.nan
    return out


def to_ibug68(points: np.ndarray, *, source: str = "landmarks") -> np.ndarray:
    """(68, 2) iBUG points from 68 points or dlib's 5 (the others NaN rows).

    Raises
    ------
    ValueError
        ``<source>: expected 68 or 5 points, got N``.
    """
    p = np.asarray(points, dtype=float)
    if p.ndim != 2 or p.shape[1] != 2 or len(p) not in (68, 5):
        fail(None, source, f"expected 68 (iBUG) or 5 (dlib) points of (x, y), got {p.shape}")
    if len(p) == 68:
        return p
    out = np.full((68, 2), np.nan)
    out[list(DLIB5_IN_IBUG68)] = p
    return out


def read_pts(path: str | os.PathLike, *, origin: float = 0.0) -> np.ndarray:
    """Points of a ``.pts`` file (300-W format), as (68, 2) iBUG rows (5 points: dlib's, the
    others NaN); ``origin`` is subtracted (1 for files counted from 1).

    Raises
    ------
    ValueError
        One line naming the file and what is wrong (missing, not a .pts layout, a count that
        is not the number of point lines, a line that is not two numbers).
    """
    path = Path(path)
    try:
        lines = [ln.strip() for ln in path.read_text(encoding="utf-8").splitlines()]
    except FileNotFoundError:
        fail(None, str(path), "landmark file not found")
    except (OSError, UnicodeDecodeError) as exc:
        fail(None, str(path), f"cannot be read as text ({exc})")
    lines = [ln for ln in lines if ln]
    head = {k.strip(): v.strip() for k, _, v in (ln.partition(":") for ln in lines[:2])}
    if "n_points" not in head or "{" not in lines or "}" not in lines:
        fail(
            None,
            str(path),
            "expected a .pts file: 'version: 1', 'n_points: N', '{', N lines 'x y', '}'",
        )
    body = lines[lines.index("{") + 1 : lines.index("}")]
    try:
        n = int(head["n_points"])
        pts = np.array([[float(x) for x in ln.split()] for ln in body], dtype=float)
    except ValueError:
        fail(path, "points", "expected lines of two numbers 'x y' and an integer n_points")
    if pts.ndim != 2 or pts.shape[1:] != (2,) or len(pts) != n:
        fail(path, "n_points", f"says {n}, the file has {len(body)} lines of 'x y'")
    return to_ibug68(pts - origin, source=str(path))


def read_ibug_csv(
    path: str | os.PathLike, *, image: str | os.PathLike | None = None, origin: float = 0.0
) -> np.ndarray:
    """(68, 2) iBUG points of one image from a CSV with columns ``x0 .. x67, y0 .. y67`` (or 5
    points ``x0 .. x4, y0 .. y4``); the row is the one of ``image`` when the file has a ``path``
    or ``image_id`` column (:func:`shbmm.data.landmarks.read_landmarks`' rule). Empty cells
    are missing points."""
    from shbmm.data.landmarks import manifest_row, read_csv_rows

    path = Path(path)
    df = read_csv_rows(path)
    n = 68 if {"x67", "y67"} <= set(df.columns) else 5
    cols = [f"{c}{i}" for i in range(n) for c in "xy"]
    missing = [c for c in cols if c not in df.columns]
    if missing:
        fail(
            None,
            str(path),
            f"expected columns x0..x67, y0..y67 (or x0..x4, y0..y4); missing {missing[:4]}",
        )
    row, number = manifest_row(path, df, image)
    import pandas as pd

    values = pd.to_numeric(row[cols], errors="coerce")
    bad = [c for c in cols if pd.isna(values[c]) and not pd.isna(row[c])]
    if bad:
        fail(
            path,
            f"row {number}",
            f"{bad[0]}: expected a number or an empty cell, got {row[bad[0]]!r}",
        )
    return to_ibug68(values.to_numpy(dtype=float).reshape(n, 2) - origin, source=str(path))
