"""A generic manifest CSV as a data set: one image per row, any folder layout.

Columns: ``path`` (relative to the manifest's folder, or absolute), ``subject``, ``pose``,
``illumination`` (required); ``kind`` (``single`` | ``ambient``; default ``ambient`` for the
illumination named ``ambient``, else ``single``), ``azimuth``, ``elevation`` (degrees, NaN when
empty), ``subset`` (integer, 0 when empty), optional. Landmarks, optional, in one of three ways:
columns ``lm_<name>_u, lm_<name>_v`` of the model's own set (as ``shbmm synth`` writes them),
columns ``x0 .. x67, y0 .. y67`` (iBUG 68, or ``x0 .. x4, y0 .. y4``: dlib's 5), or a column
``landmarks`` naming a file per image (``.pts``, or a CSV that
:func:`shbmm.data.landmarks.read_landmarks` or :func:`shbmm.data.ibug.read_ibug_csv` reads),
relative to the manifest. :mod:`shbmm.data.disk` reads and checks each listed file.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pandas as pd

from shbmm._util.validation import fail
from shbmm.data.folders import COLUMNS

__all__ = ["REQUIRED", "manifest_files"]

#: Columns every manifest has.
REQUIRED = ("path", "subject", "pose", "illumination")


def manifest_files(path: str | os.PathLike) -> pd.DataFrame:
    """The rows of a manifest CSV in the image table's columns.

    Returns
    -------
    pandas.DataFrame
        Columns ``subject, pose, illumination, kind, azimuth, elevation, subset, file``
        (``file`` as written in the manifest) plus the manifest's landmark columns and
        ``landmarks``, in file order; ``row`` is each row's line number (the header is 1).

    Raises
    ------
    ValueError
        One line naming the manifest and the column or row: a missing required column, an
        empty required cell, an unknown kind, a number that is not one, a file listed twice.
    """
    from shbmm.data.landmarks import read_csv_rows

    path = Path(path)
    df = read_csv_rows(path)
    missing = [c for c in REQUIRED if c not in df.columns]
    if missing:
        fail(None, str(path), f"manifest lacks the column(s) {missing}", list(REQUIRED))
    if df.empty:
        fail(None, str(path), "a manifest without rows")
    out = pd.DataFrame({"row": np.arange(2, len(df) + 2)})
    for c in REQUIRED:
        empty = df[c].isna() | (df[c].astype(str).str.strip() == "")
        if empty.any():
            fail(path, f"row {int(np.flatnonzero(empty)[0]) + 2}", f"{c}: empty cell")
        out["file" if c == "path" else c] = df[c].astype(str).str.strip().to_numpy()
    kind = df["kind"] if "kind" in df.columns else pd.Series([np.nan] * len(df))
    default = np.where(out["illumination"] == "ambient", "ambient", "single")
    out["kind"] = np.where(kind.isna().to_numpy(), default, kind.astype(str).to_numpy())
    bad = ~out["kind"].isin(["single", "ambient"])
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        fail(path, f"row {i + 2}", f"kind: unknown {out['kind'][i]!r}", ["single", "ambient"])
    for c, fill in (("azimuth", np.nan), ("elevation", np.nan), ("subset", 0)):
        raw = df[c] if c in df.columns else pd.Series([np.nan] * len(df))
        num = pd.to_numeric(raw, errors="coerce")
        bad = num.isna() & raw.notna()
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            fail(path, f"row {i + 2}", f"{c}: expected a number or an empty cell, got {raw[i]!r}")
        out[c] = num.fillna(fill).astype(int if c == "subset" else float).to_numpy()
    dup = out["file"].duplicated()
    if dup.any():
        i = int(np.flatnonzero(dup)[0])
        fail(path, f"row {i + 2}", f"path: {out['file'][i]!r} listed twice")
    extra = [
        c
        for c in df.columns
        if c.startswith("lm_") or c == "landmarks" or (c[:1] in "xy" and c[1:].isdigit())
    ]
    return pd.concat([out[["row", *COLUMNS]], df[extra].reset_index(drop=True)], axis=1)
