"""Work items: one (subject, pose) of an image table, the unit the engine fits together.

The images of one subject in one pose share a pose fit and a sampled basis
(:func:`shbmm.fitting.fit.fit_images`), one raster (synthetic renders) and one cache lock, so
the engine hands them to a worker together.
"""

from __future__ import annotations

import dataclasses

import pandas as pd

__all__ = ["WorkItem", "lights_needed", "work_items"]


@dataclasses.dataclass(frozen=True, eq=False)
class WorkItem:
    """One (subject, pose) of an image table.

    Attributes
    ----------
    seed : int
        The subject's seed.
    pose : str
    rig : str
        The rig's name (``"pie"``, ``"yale"``; a disk data set's rig).
    singles : tuple of str
        The single-light illuminations its rows need (multi-light rows' parents included).
    rows : tuple of dict
        Its image-table rows (``image_id``, ``kind``, ``illumination``, and ``parents`` /
        ``weights`` for multi-light rows; ``path``, ``sha256``, ``landmarks`` for files).
    """

    seed: int
    pose: str
    rig: str
    singles: tuple[str, ...]
    rows: tuple[dict, ...]

    @property
    def on_disk(self) -> bool:
        """Whether its images are files (rows with a ``path`` and their bytes' hash)."""
        first = self.rows[0]
        return "sha256" in first and isinstance(first.get("path"), str)


def work_items(table: pd.DataFrame) -> list[WorkItem]:
    """Group an image table into (subject, pose) work items, in a fixed order."""
    items = []
    for (seed, pose), grp in table.groupby(["seed", "pose"], sort=True):
        rows = grp.to_dict("records")
        singles = sorted({p for r in rows for p in r.get("parents", (r["illumination"],))})
        items.append(
            WorkItem(int(seed), str(pose), str(grp["rig"].iloc[0]), tuple(singles), tuple(rows))
        )
    return items


def lights_needed(rows, ambient: str) -> list[str]:
    """The single-light images that ``rows`` are made of, sorted: a single-light or ambient
    row's own illumination, a multi-light row's parents and the ``ambient`` image it adds to."""
    return sorted(
        {
            p
            for r in rows
            for p in ((*r["parents"], ambient) if r["kind"] == "multi" else (r["illumination"],))
        }
    )
