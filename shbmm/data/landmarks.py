"""Reading landmark files: a ``name,u,v`` table or a manifest with ``lm_<name>_u/v`` columns."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

__all__ = ["read_landmarks"]


def read_landmarks(
    path: str | os.PathLike, names: Sequence[str], *, image: str | os.PathLike | None = None
) -> np.ndarray:
    """Landmarks (L, 2) in the order of ``names`` from a CSV file; NaN rows where absent.

    Two layouts are read:

    * one landmark per row with columns ``name, u, v`` (names as in
      :attr:`shbmm.geometry.mesh.FaceMesh.landmark_names`);
    * a manifest as written by ``shbmm synth``: one image per row with columns
      ``lm_<name>_u, lm_<name>_v``; the row is the one whose ``path`` or ``image_id`` matches
      ``image`` (its file name), or the only row.

    Raises
    ------
    ValueError
        Naming the file and the row or column that is wrong.
    """
    path = Path(path)
    try:
        df = pd.read_csv(path)
    except FileNotFoundError:
        raise ValueError(f"{path}: landmark file not found") from None
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: not a readable CSV file ({exc})") from None
    names = list(names)
    out = np.full((len(names), 2), np.nan)
    if {"name", "u", "v"} <= set(df.columns):
        index = {n: i for i, n in enumerate(names)}
        for row, (name, u, v) in enumerate(df[["name", "u", "v"]].itertuples(index=False), 2):
            if name not in index:
                raise ValueError(
                    f"{path}, row {row}: unknown landmark name {name!r}; expected "
                    f"one of {names[:6]}... ({len(names)} names)"
                )
            try:
                out[index[name]] = float(u), float(v)
            except (TypeError, ValueError):
                raise ValueError(f"{path}, row {row}: u and v must be numbers") from None
        return out
    cols = [f"lm_{n}_{c}" for n in names for c in ("u", "v")]
    if not any(c in df.columns for c in cols):
        raise ValueError(
            f"{path}: expected columns name,u,v or manifest columns lm_<name>_u, lm_<name>_v"
        )
    if len(df) > 1:
        if image is None:
            raise ValueError(
                f"{path}: a manifest with {len(df)} rows needs the image to pick a row"
            )
        key = Path(image).name
        hit = np.zeros(len(df), dtype=bool)
        for c in ("path", "image_id"):
            if c in df.columns:
                hit |= (
                    df[c]
                    .astype(str)
                    .map(
                        lambda p: Path(p).name == key or Path(p).stem == key or p == Path(key).stem
                    )
                    .to_numpy()
                )
        if hit.sum() != 1:
            raise ValueError(f"{path}: {int(hit.sum())} rows match image {key!r} (expected 1)")
        df = df[hit]
    row = df.iloc[0]
    for i, n in enumerate(names):
        for j, c in enumerate("uv"):
            col = f"lm_{n}_{c}"
            if col in df.columns:
                out[i, j] = pd.to_numeric(row[col], errors="coerce")
    return out
