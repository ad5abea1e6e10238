"""Feature matrices of the 2-D baselines, all on the same similarity-aligned crops.

Every 2-D baseline sees :func:`~shbmm.recognize.align.aligned_crops` of the input image (the
anchors come from the pose fitted to the image's landmarks, as for the SHBMM fit), then one
normalisation or descriptor (:data:`~shbmm.recognize.presets.CROP_KINDS`):

==============  ==========================================================================
kind            feature row of an image
==============  ==========================================================================
``crop``        the crop's pixels (linear grey levels)
``histeq``      :func:`~shbmm.recognize.photometric.histeq` of the crop
``tan_triggs``  :func:`~shbmm.recognize.photometric.tan_triggs` of the crop, Bob's defaults
``sqi``         :func:`~shbmm.recognize.photometric.self_quotient` of the crop
``lbp``         :func:`~shbmm.recognize.lbp.lbp_histograms` (u2, P = 8, R = 2, 7 × 7 grid)
``lbph``        :func:`~shbmm.recognize.opencv_face.lbph_histograms` (OpenCV's defaults)
==============  ==========================================================================

A row whose crop has NaN (its fit failed, so it has no anchors) is NaN: it matches nothing.

References
----------
.. [1] S. Umeyama, "Least-squares estimation of transformation parameters between two point
   patterns", IEEE TPAMI 13(4), 1991. :doi:`10.1109/34.88573`
"""

from __future__ import annotations

import math

import numpy as np

from shbmm._util.validation import check_choice, fail
from shbmm.recognize.align import CROP_SIZE, aligned_crops, crop_settings
from shbmm.recognize.deep import deep_settings
from shbmm.recognize.lbp import LBP_GRID, LBP_POINTS, LBP_RADIUS, lbp_histograms
from shbmm.recognize.opencv_face import lbph_histograms
from shbmm.recognize.photometric import SQI_SIGMAS, histeq, self_quotient, tan_triggs
from shbmm.recognize.presets import CROP_KINDS, DEEP_KINDS, RECOGNIZERS

__all__ = ["baseline_features", "baseline_settings", "crop_provenance", "crops_of"]

#: Feature kinds computed from aligned crops (module table).


def crops_of(raw, anchors, *, size: int = CROP_SIZE) -> np.ndarray:
    """Aligned crops of flattened square images.

    Parameters
    ----------
    raw : (m, H*W) array_like
        ``Features.raw``: each image flattened, ``H == W``.
    anchors : (m, 3, 2) array_like
        ``Features.anchors`` (NaN rows give NaN crops).
    size : int, default=CROP_SIZE

    Returns
    -------
    (m, size, size) float32 ndarray
    """
    raw = np.asarray(raw, dtype=np.float32)
    if anchors is None:
        fail(
            None,
            "anchors",
            "the features have no alignment anchors (fit cache older than "
            "format 4?): the 2-D baselines need them",
        )
    side = math.isqrt(raw.shape[1]) if raw.ndim == 2 else 0
    if raw.ndim != 2 or side * side != raw.shape[1]:
        fail(None, "raw", f"expected (m, H*W) rows of square images, got shape {raw.shape}")
    return aligned_crops(raw.reshape(len(raw), side, side), anchors, size=size)


def baseline_features(kind: str, raw, anchors, *, size: int = CROP_SIZE) -> np.ndarray:
    """The ``(m, d)`` feature matrix of one 2-D baseline kind.

    Parameters
    ----------
    kind : str
        One of :data:`CROP_KINDS`.
    raw, anchors, size
        As :func:`crops_of`.

    Returns
    -------
    (m, d) float32 ndarray
        NaN rows where the crop is undefined.
    """
    kind = check_choice(None, "kind", kind, CROP_KINDS)
    crops = crops_of(raw, anchors, size=size)
    ok = ~np.isnan(crops).any(axis=(1, 2))
    good = np.maximum(crops[ok], 0)  # bilinear resampling of non-negative images stays >= 0
    if kind == "crop":
        rows = good.reshape(len(good), -1)
    elif kind == "histeq":
        rows = histeq(good).reshape(len(good), -1)
    elif kind == "tan_triggs":
        rows = tan_triggs(good).reshape(len(good), -1)
    elif kind == "sqi":
        rows = self_quotient(good).reshape(len(good), -1)
    elif kind == "lbp":
        rows = lbp_histograms(good).reshape(len(good), -1)
    else:
        rows = lbph_histograms(good)
    out = np.full((len(crops), rows.shape[1] if rows.ndim == 2 else 0), np.nan, np.float32)
    out[ok] = rows
    return out


def baseline_settings(kinds=CROP_KINDS, *, size: int = CROP_SIZE) -> dict:
    """``provenance.crop`` of results.json: the crop and each kind's settings."""
    kinds = [check_choice(None, "kind", k, CROP_KINDS) for k in dict.fromkeys(kinds)]
    each = {
        "crop": {},
        "histeq": {"levels": "8-bit, cv2.equalizeHist"},
        "tan_triggs": {
            "gamma": 0.2,
            "sigma0": 1.0,
            "sigma1": 2.0,
            "size": 5,
            "threshold": 10.0,
            "alpha": 0.1,
            "as": "bob.bio.face TanTriggs",
        },
        "sqi": {
            "sigmas": list(SQI_SIGMAS),
            "radius": "ceil(2 sigma)",
            "weights": "majority side of the window mean",
            "fusion": "mean of logs",
        },
        "lbp": {
            "points": LBP_POINTS,
            "radius": LBP_RADIUS,
            "grid": LBP_GRID,
            "patterns": "u2",
            "cell": "histogram / pixel count",
        },
        "lbph": {"radius": 1, "neighbors": 8, "grid": [8, 8], "as": "cv2.face LBPH"},
    }
    return crop_settings(size) | {"kinds": {k: each[k] for k in kinds}}


def crop_provenance(names) -> dict | None:
    """``provenance.crop`` for the recognizers ``names`` (``"<preset>/<metric>"``): the crop,
    the settings of their feature kinds (a deep kind's: :func:`~shbmm.recognize.deep.deep_settings`)
    and what their learners trained on; None if none of them is a 2-D or deep baseline."""
    specs = {n: RECOGNIZERS[n.partition("/")[0]] for n in names}
    kinds = [s.features for s in specs.values() if s.features in CROP_KINDS]
    deep = [s.features for s in specs.values() if s.features in DEEP_KINDS]
    if not (kinds or deep):
        return None
    out = baseline_settings(kinds)
    out["kinds"] |= {k: deep_settings() for k in deep}  # dlib's own chip, by the same anchors
    from shbmm.recognize.learned import make_learner

    for name, spec in specs.items():
        learner = spec.learn or spec.gallery_learn
        if spec.features in CROP_KINDS and learner is not None:
            out["kinds"][name] = {
                "learner": learner,
                "trained_on": "world set" if spec.learn else "each gallery",
                **make_learner(learner).get_params(),
            }
    return out
