"""The features of an image table, row-aligned with its image ids, and how a run fills them.

:class:`Features` is what the recognizers of a run read; :class:`FeatureRows` fills it in place
as fit-cache entries arrive, in any order, memory-mapping the large matrices of big runs.
"""

from __future__ import annotations

import dataclasses
import tempfile
from pathlib import Path
from typing import ClassVar

import numpy as np

from shbmm._util.io import release, scratch_array

__all__ = ["LARGE", "MEMMAP_BYTES", "FeatureRows", "Features"]

#: The large arrays of a fit-cache entry, which a run reads only when a recognizer needs them
#: (:func:`shbmm.pipeline.recognition.unused_arrays`); every entry's other arrays are small.
LARGE = ("delit", "image", "samples", "inliers")
#: Size (bytes) of a run's de-lit, raw-pixel and vertex-sample matrices beyond which they are
#: memory-mapped files rather than arrays in memory (the paper's Table 1: in memory).
MEMMAP_BYTES = 1 << 30


@dataclasses.dataclass
class Features:
    """Recognition features of every image of a table, row-aligned with ``image_ids``.

    Attributes
    ----------
    image_ids : list of str
    beta, alpha : (m, kb), (m, ks) ndarray
    delit : (m, n) float32 ndarray or None
        De-lit value (Eq. 13) per model vertex, NaN where the vertex was not seen.
    raw : (m, H*W) float32 ndarray or None
        The image itself (for raw-pixel baselines). This and the other large arrays
        (:data:`LARGE`) are None when the run read them for no recognizer.
    converged : (m,) bool ndarray
    reasons : list of str
    fit_seconds : (m,) ndarray
        Time the fit took when it was computed (also for fits now read from the cache).
    cached : (m,) bool ndarray
    ell : (m, T) ndarray or None
        Fitted lighting in the camera frame.
    samples : (m, n) float32 ndarray or None
        Image value at each model vertex where the fit sampled it (NaN elsewhere).
    inliers : (m, n) bool ndarray or None
        The samples the fit's last solve used (not cast shadow, highlight or saturated).
    anchors : (m, 3, 2) float32 ndarray or None
        Right eye, left eye and mouth centre in the image
        (:func:`shbmm.fitting.anchors.anchor_points`; NaN for a failed fit).
    repaired : list of str
        One line per damaged cache entry that was removed and refitted.
    keys : list of str
        Each image's fit-cache key (what its features are a function of), or empty.
    """

    image_ids: list[str]
    beta: np.ndarray
    alpha: np.ndarray
    delit: np.ndarray | None
    raw: np.ndarray | None
    converged: np.ndarray
    reasons: list[str]
    fit_seconds: np.ndarray
    cached: np.ndarray
    ell: np.ndarray | None = None
    samples: np.ndarray | None = None
    inliers: np.ndarray | None = None
    anchors: np.ndarray | None = None
    repaired: list[str] = dataclasses.field(default_factory=list)
    keys: list[str] = dataclasses.field(default_factory=list)

    def index(self) -> dict[str, int]:
        """image_id -> row."""
        return {k: i for i, k in enumerate(self.image_ids)}


class FeatureRows:
    """The :class:`Features` of a table, filled in place as entries arrive (any order): each
    entry is copied into its row of arrays allocated once, so no list of entries is kept and
    stacked (which held every image twice). When the de-lit and raw-pixel matrices together
    exceed :data:`MEMMAP_BYTES`, they are :func:`~shbmm._util.io.scratch_array` memory maps
    (in ``<cache>/scratch``) whose pages are released as they fill, so memory stays flat.
    """

    _ARRAYS: ClassVar = {
        "beta": "beta",
        "alpha": "alpha",
        "delit": "delit",
        "image": "raw",
        "samples": "samples",
        "inliers": "inliers",
        "ell": "ell",
    }  # entry key -> Features field
    _MAPPED: ClassVar = ("delit", "raw", "samples")  # the large ones

    def __init__(self, image_ids: list, cache: Path | None, skip=()):
        """``skip``: entry arrays (of :data:`LARGE`) not kept; their Features fields are None."""
        self.fields = {k: v for k, v in self._ARRAYS.items() if k not in skip}
        self.ids, self.row = image_ids, {k: i for i, k in enumerate(image_ids)}
        self.scratch = (cache if cache is not None else Path(tempfile.gettempdir())) / "scratch"
        self.mapped = False
        m = len(image_ids)
        self.arrays: dict = {}
        self.converged, self.cached = np.zeros(m, bool), np.zeros(m, bool)
        self.seconds, self.reasons, self.keys = np.zeros(m), [""] * m, [""] * m
        self.done = 0

    def put(self, image_id: str, entry: dict, cached: bool, key: str) -> None:
        i = self.row[image_id]
        if not self.arrays:
            big = sum(
                np.ravel(entry[k]).nbytes for k in ("delit", "image", "samples") if k in self.fields
            )
            self.mapped = len(self.ids) * big > MEMMAP_BYTES
        for field, name in self.fields.items():
            a = np.ravel(entry[field])
            if name not in self.arrays:
                shape = (len(self.ids), a.size)
                self.arrays[name] = (
                    scratch_array(shape, a.dtype, self.scratch)
                    if self.mapped and name in self._MAPPED
                    else np.empty(shape, a.dtype)
                )
            self.arrays[name][i] = a
        if "anchors" not in self.arrays:
            self.arrays["anchors"] = np.full((len(self.ids), 3, 2), np.nan, np.float32)
        self.arrays["anchors"][i] = entry["anchors"]
        self.converged[i], self.cached[i] = bool(entry["converged"]), cached
        self.seconds[i], self.reasons[i] = float(entry["seconds"]), str(entry["reason"])
        self.keys[i] = key
        self.done += 1
        if self.mapped and self.done % 256 == 0:
            for name in self._MAPPED:
                if name in self.arrays:
                    release(self.arrays[name])

    def features(self, repaired: list) -> Features:
        if self.done != len(self.ids):  # pragma: no cover - every item returns all its rows
            raise RuntimeError(f"{len(self.ids) - self.done} images have no features")
        arrays = {name: self.arrays.get(name) for name in (*self._ARRAYS.values(), "anchors")}
        return Features(
            image_ids=self.ids,
            converged=self.converged,
            reasons=self.reasons,
            fit_seconds=self.seconds,
            cached=self.cached,
            repaired=repaired,
            keys=self.keys,
            **arrays,
        )
