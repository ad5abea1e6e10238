"""Reading landmark files: a ``name,u,v`` table or a manifest with ``lm_<name>_u/v`` columns.

Errors are one line in the form of :mod:`shbmm._util.validation`: ``<file>: <problem>`` for
the whole file, ``<file>: <row or column>: <problem>`` for a part of it
(``lm.csv: row 7: landmark 'prn' given twice (first in row 3)``).
"""

from __future__ import annotations

import os
import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from shbmm._util.validation import fail

__all__ = ["read_landmarks"]

_KEYS = ("path", "image_id")  # manifest columns that name a row's image


def read_csv_rows(path: Path) -> pd.DataFrame:
    """The table of a CSV file; a missing, unreadable or duplicate-column file is an error."""
    try:
        df = pd.read_csv(path)
    except FileNotFoundError:
        fail(None, str(path), "landmark file not found")
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        fail(None, str(path), f"not a readable CSV file ({exc})")
    except OSError as exc:  # a folder, no permission
        fail(None, str(path), f"cannot be read ({exc.strerror or exc})")
    for c in df.columns:  # pandas renames a repeated column 'x' to 'x.1'
        base = re.fullmatch(r"(.+)\.\d+", str(c))
        if base and base[1] in df.columns:
            fail(path, base[1], "column given twice")
    return df


def _name_table(path: Path, df: pd.DataFrame, names: list[str]) -> np.ndarray:
    """Rows ``name, u, v``: each name known and given once, u and v numbers (empty: hidden)."""
    out = np.full((len(names), 2), np.nan)
    index = {n: i for i, n in enumerate(names)}
    first: dict[str, int] = {}
    allowed = ", ".join(repr(n) for n in names[:6])
    allowed += f", ... ({len(names)} names)" if len(names) > 6 else ""
    for row, (name, u, v) in enumerate(df[["name", "u", "v"]].itertuples(index=False), 2):
        if name not in index:
            fail(path, f"row {row}", f"unknown landmark name {name!r}", allowed)
        if name in first:
            fail(path, f"row {row}", f"landmark {name!r} given twice (first in row {first[name]})")
        first[name] = row
        try:
            out[index[name]] = float(u), float(v)
        except (TypeError, ValueError):
            fail(path, f"row {row}", f"u and v must be numbers, got {u!r}, {v!r}")
    return out


def _matches(value, key: str) -> bool:
    """A manifest ``path`` / ``image_id`` cell names the image file ``key``."""
    p = str(value)
    return Path(p).name == key or Path(p).stem == key or p == Path(key).stem


def manifest_row(path: Path, df: pd.DataFrame, image) -> tuple[pd.Series, int]:
    """The manifest row of ``image`` and its row number in the file (the header is row 1)."""
    if len(df) == 0:
        fail(None, str(path), "a manifest without rows")
    keys = [c for c in _KEYS if c in df.columns]
    if image is None or not keys:
        if len(df) > 1:
            need = "the image" if image is None else "a path or image_id column"
            fail(None, str(path), f"a manifest with {len(df)} rows needs {need} to pick a row")
        return df.iloc[0], 2
    key = Path(image).name
    hit = np.zeros(len(df), dtype=bool)
    for c in keys:
        hit |= df[c].map(lambda p: _matches(p, key)).to_numpy()
    if len(df) == 1 and not hit[0]:  # a one-row manifest of another image
        named = ", ".join(f"{c} {str(df[c].iloc[0])!r}" for c in keys)
        fail(path, "row 2", f"is another image ({named}), not {key!r}")
    if hit.sum() != 1:
        fail(None, str(path), f"{int(hit.sum())} rows match image {key!r} (expected 1)")
    i = int(np.flatnonzero(hit)[0])
    return df.iloc[i], i + 2


def read_landmarks(
    path: str | os.PathLike, names: Sequence[str], *, image: str | os.PathLike | None = None
) -> np.ndarray:
    """Landmarks (L, 2) in the order of ``names`` from a CSV file; NaN rows where absent.

    Two layouts are read:

    * one landmark per row with columns ``name, u, v`` (names as in
      :attr:`shbmm.geometry.mesh.FaceMesh.landmark_names`), each name at most once;
    * a manifest as written by ``shbmm synth``: one image per row with columns
      ``lm_<name>_u, lm_<name>_v`` (an empty cell is a hidden landmark); the row is the one
      whose ``path`` or ``image_id`` matches ``image`` (its file name or stem). A manifest with
      a ``path`` or ``image_id`` column must name ``image`` even when it has one row, so that
      the landmarks of another image are never used; a one-row manifest without those columns
      (or with ``image`` None) is taken as it is.

    Parameters
    ----------
    path : path-like
    names : sequence of str
        Landmark names, in the order of the rows returned.
    image : path-like, optional
        The image the landmarks are for (manifests).

    Returns
    -------
    (L, 2) ndarray

    Raises
    ------
    ValueError
        :class:`shbmm._util.validation.ConfigError`, one line naming the file and the row or
        column that is wrong: unknown or repeated names, cells that are not numbers, a
        repeated column, no row or several rows for the image, a row of another image.
    """
    path = Path(path)
    df = read_csv_rows(path)
    names = list(names)
    if {"name", "u", "v"} <= set(df.columns):
        return _name_table(path, df, names)
    cols = [f"lm_{n}_{c}" for n in names for c in ("u", "v")]
    if not any(c in df.columns for c in cols):
        fail(
            None,
            str(path),
            "expected columns name,u,v or manifest columns lm_<name>_u, lm_<name>_v",
        )
    row, number = manifest_row(path, df, image)
    out = np.full((len(names), 2), np.nan)
    for i, n in enumerate(names):
        for j, c in enumerate("uv"):
            col = f"lm_{n}_{c}"
            if col in df.columns and not pd.isna(row[col]):
                value = pd.to_numeric(row[col], errors="coerce")
                if pd.isna(value):
                    problem = f"{col}: expected a number or an empty cell, got {row[col]!r}"
                    fail(path, f"row {number}", problem)
                out[i, j] = value
    return out
