"""Image folders as real data sets lay them out: Extended Yale B / CroppedYale and CMU-PIE.

Each function lists a folder's image files as rows of the image table (``subject, pose,
illumination, kind, azimuth, elevation, subset, file``) without decoding them; files whose
names do not parse are returned apart, each with its reason, so nothing is dropped silently.
:mod:`shbmm.data.disk` then reads and checks every listed file.

Conventions
-----------
- **Yale B** (REFERENCE.md): ``yaleB<ss>_P<pp>A<±aaa>E<±ee>.pgm`` (``yaleB03_P06A+035E+40.pgm``),
  the ambient image ``yaleB<ss>_P<pp>_Ambient.pgm``; any sub-folder layout (CroppedYale has
  ``yaleB01/ ... yaleB39/``). Subject ``yaleB03``, pose ``P06``, illumination ``A+035E+40``
  with its azimuth, elevation and subset 1-5 (the Yale-B rig's table,
  :mod:`shbmm.scene.rigs`), ambient ``ambient`` (kind ``ambient``, subset 0). A light outside
  the 64 and ``.bad`` files (circulated copies mark known-corrupt images so) are listed apart.
- **CMU-PIE style**: the file stem matched in full by a regular expression with the named
  groups ``subject``, ``camera`` and ``flash`` (default ``<subject>_<camera>_<flash>``, as
  ``04000_27_11``); pose is ``poses[camera]`` when given, else ``c<camera>``; illumination
  ``f<flash>`` (two digits at least); kind ``ambient`` for the flashes in ``ambient``
  (default ``01``, PIE's no-flash image), ``single`` otherwise; azimuth and elevation NaN (the
  PIE flash positions are not in our references).
"""

from __future__ import annotations

import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from shbmm.scene.rigs import get_rig

__all__ = ["IMAGE_SUFFIXES", "PIE_PATTERN", "parse_yale_name", "pie_files", "yale_files"]

#: File suffixes taken as images (lower case).
IMAGE_SUFFIXES = (".pgm", ".png", ".jpg", ".jpeg", ".ppm", ".pnm", ".tif", ".tiff", ".bmp")
#: Default PIE file-name pattern (matched against the whole stem).
PIE_PATTERN = r"(?P<subject>\d+)_(?P<camera>\d+)_(?P<flash>\d+)"
_YALE = re.compile(
    r"(?P<subject>yaleB\d{2})_(?P<pose>P\d{2})(?:A(?P<a>[+-]\d{3})E(?P<e>[+-]\d{2})"
    r"|_(?P<ambient>Ambient))"
)
COLUMNS = ["subject", "pose", "illumination", "kind", "azimuth", "elevation", "subset", "file"]


def _images(root: Path) -> list[Path]:
    """Image files (and ``.bad`` ones) under ``root``, sorted, relative to it."""
    if not root.is_dir():
        raise ValueError(f"{root}: expected a folder of images")
    files = (p for p in root.rglob("*") if p.is_file())
    keep = [p for p in files if p.suffix.lower() in (*IMAGE_SUFFIXES, ".bad")]
    return sorted(p.relative_to(root) for p in keep)


def parse_yale_name(name: str) -> dict | None:
    """The row fields of a Yale B file name (``yaleB03_P06A+035E+40.pgm``), None if it is not
    one; a light outside the Yale B 64 gives subset -1."""
    m = _YALE.fullmatch(Path(name).name.split(".")[0])
    if m is None:
        return None
    row = {"subject": m["subject"], "pose": m["pose"]}
    if m["ambient"]:
        return row | {
            "illumination": "ambient",
            "kind": "ambient",
            "azimuth": np.nan,
            "elevation": np.nan,
            "subset": 0,
        }
    a, e = int(m["a"]), int(m["e"])
    ill = f"A{a:+04d}E{e:+03d}"
    known = get_rig("yaleb").illuminations.get(ill)
    return row | {
        "illumination": ill,
        "kind": "single",
        "azimuth": float(a),
        "elevation": float(e),
        "subset": known.subset if known else -1,
    }


def yale_files(root: str | os.PathLike) -> tuple[pd.DataFrame, list[dict]]:
    """The Yale B images under ``root``.

    Returns
    -------
    table : pandas.DataFrame
        Columns :data:`COLUMNS` (``file`` relative to ``root``, POSIX), one row per image.
    rejected : list of dict
        ``{"image": file, "reason": ...}`` for images whose names are not Yale B's, lights
        outside the 64 and ``.bad`` files.
    """
    root = Path(root)
    rows, rejected = [], []
    for rel in _images(root):
        name = rel.as_posix()
        row = parse_yale_name(rel.name)
        if rel.suffix.lower() == ".bad":
            rejected.append({"image": name, "reason": "read: marked bad (.bad) in this copy"})
        elif row is None:
            rejected.append(
                {
                    "image": name,
                    "reason": "read: not a Yale B file name "
                    "(yaleB<ss>_P<pp>A<+aaa>E<+ee>.pgm or yaleB<ss>_P<pp>_Ambient.pgm)",
                }
            )
        elif row["subset"] < 0:
            rejected.append(
                {
                    "image": name,
                    "reason": f"read: light {row['illumination']} is "
                    "not one of the 64 Yale B lights",
                }
            )
        else:
            rows.append(row | {"file": name})
    return pd.DataFrame(rows, columns=COLUMNS), rejected


def pie_files(
    root: str | os.PathLike,
    *,
    pattern: str = PIE_PATTERN,
    poses: Mapping[str, str] | None = None,
    ambient: Sequence[str] = ("01",),
) -> tuple[pd.DataFrame, list[dict]]:
    """The CMU-PIE-style images under ``root`` (module docstring).

    Parameters
    ----------
    pattern : str
        Regular expression matched against each file's whole stem, with the named groups
        ``subject``, ``camera`` and ``flash``.
    poses : mapping of str to str, optional
        Camera (as in the file name) -> pose name; other cameras give ``c<camera>``.
    ambient : sequence of str
        Flashes (as in the file name) that are the no-flash image.

    Returns
    -------
    table, rejected
        As :func:`yale_files`; ``rejected`` lists the image files the pattern does not match.
    """
    root = Path(root)
    try:
        rx = re.compile(pattern)
    except re.error as exc:
        raise ValueError(f"pattern: not a regular expression ({exc})") from None
    missing = {"subject", "camera", "flash"} - set(rx.groupindex)
    if missing:
        raise ValueError(
            f"pattern: expected the named groups subject, camera and flash; "
            f"missing {sorted(missing)}"
        )
    poses = {str(k): str(v) for k, v in (poses or {}).items()}
    amb = {str(a).lstrip("0") or "0" for a in ambient}
    rows, rejected = [], []
    for rel in _images(root):
        m = rx.fullmatch(rel.name.split(".")[0]) if rel.suffix.lower() != ".bad" else None
        if m is None:
            why = (
                "marked bad (.bad)"
                if rel.suffix.lower() == ".bad"
                else f"the file name does not match the pattern {pattern!r}"
            )
            rejected.append({"image": rel.as_posix(), "reason": f"read: {why}"})
            continue
        cam, flash = m["camera"], m["flash"]
        is_amb = (flash.lstrip("0") or "0") in amb
        rows.append(
            {
                "subject": m["subject"],
                "pose": poses.get(cam, f"c{cam}"),
                "illumination": f"f{int(flash):02d}" if flash.isdigit() else f"f{flash}",
                "kind": "ambient" if is_amb else "single",
                "azimuth": np.nan,
                "elevation": np.nan,
                "subset": 0,
                "file": rel.as_posix(),
            }
        )
    return pd.DataFrame(rows, columns=COLUMNS), rejected
