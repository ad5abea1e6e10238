"""The synthetic backend: a work item's images rendered by the scene, then fitted.

The single-light images an item needs are rendered with one raster and many shadings
(:func:`shbmm.data.synthetic.render_subject`), its multi-light images composed from them
(ambient counted once, :func:`shbmm.data.multilight.combine`), and all fitted together
(:func:`shbmm.pipeline.entries.fit_entries`). A synthetic image is keyed by its recipe
(:func:`shbmm.pipeline.fitcache.recipe`): a warm run renders nothing.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from shbmm.data.multilight import combine
from shbmm.data.synthetic import detected_landmarks, render_subject
from shbmm.fitting.settings import FitSettings
from shbmm.pipeline import fitcache
from shbmm.pipeline.entries import fit_entries, store_entries
from shbmm.pipeline.items import WorkItem, lights_needed
from shbmm.pipeline.stages import tick
from shbmm.scene.render import RenderOptions
from shbmm.scene.rigs import get_rig

__all__ = ["SyntheticImages", "compose", "compute", "render_item"]


def compose(row: dict, by_name: dict, ambient: str) -> np.ndarray:
    """The float32 image of a table row from the renders of its item (multi-light: ambient plus
    the weighted flashes)."""
    if row["kind"] == "multi":
        singles = np.stack([by_name[p].image for p in row["parents"]])
        img = combine(singles, by_name[ambient].image, row["weights"])
    else:
        img = by_name[row["illumination"]].image
    return np.asarray(img, dtype=np.float32)


def render_item(item: WorkItem, rows, options: RenderOptions, rig, resolution: int):
    """Render the single-light images ``rows`` need, one raster for all.

    Returns
    -------
    (list of Rendering, dict, ndarray)
        The renders, illumination -> render, and the (L, 2) landmarks the fit is given (the
        same under every light; noisy as ``options`` say).
    """
    names = lights_needed(rows, rig.ambient)
    renders = render_subject(
        item.seed, rig, item.pose, names, options=options, resolution=resolution
    )
    landmarks = detected_landmarks(renders[0].landmarks, options, rig.name, item.seed, item.pose)
    return renders, dict(zip(names, renders, strict=True)), landmarks


def compute(item: WorkItem, todo, model, settings, options, store, clock) -> dict:
    """Render what the rows ``todo`` (``(index, row, key)``) need, fit them together and store
    their entries; returns index -> entry. Stage times go to ``clock``."""
    rig = options.sized(get_rig(item.rig))  # [render] image_size
    t = time.perf_counter()
    _, by_name, landmarks = render_item(
        item, [r for _, r, _ in todo], options, rig, options.mesh or model.resolution
    )  # the scene's mesh
    images = [compose(row, by_name, rig.ambient) for _, row, _ in todo]
    tick(clock, "render", t, len(images))
    return store_entries(todo, fit_entries(images, landmarks, model, settings, clock), store, clock)


@dataclasses.dataclass(frozen=True)
class SyntheticImages:
    """Images rendered by the scene (``options``) and fitted with ``settings``.

    Every backend has this interface: :meth:`keys` (an item's fit-cache keys and store) and
    :meth:`compute` (its entries not cached, fitted and stored).
    """

    settings: FitSettings
    options: RenderOptions

    def keys(self, item: WorkItem, model, cache, code: dict):
        """The fit-cache keys of an item's rows and its store (None without a cache)."""
        return fitcache.lookup(item, model, self.settings, self.options, cache, code)

    def compute(self, item: WorkItem, todo, model, store, clock: dict) -> dict:
        """Index -> entry of the rows ``todo`` (``(index, row, key)``), stored in ``store``."""
        return compute(item, todo, model, self.settings, self.options, store, clock)
