"""Alignment anchors of a fitted face and the similarity-aligned crops that 2-D baselines see.

Conventions
-----------
- **Anchors** are three image points ``(u, v)`` in pixels, in this order: the subject's right eye
  centre, left eye centre and mouth centre (:func:`shbmm.fitting.anchors.anchor_points`: the
  pose fitted from the image's landmarks projects them, so they exist in every posed image,
  also where a landmark itself is hidden, as the far eye of a profile).
- **Crops** (:func:`aligned_crops`) map the anchors by the least-squares similarity transform
  (rotation, uniform scale, translation; Umeyama 1991) onto fixed positions of a ``size × size``
  crop (:data:`CROP_ANCHORS`, in units of the crop side) and resample bilinearly with OpenCV.
  Pixels outside the image are 0. The settings are :func:`crop_settings` (written into
  results.json provenance by the runner).

References
----------
.. [1] S. Umeyama, "Least-squares estimation of transformation parameters between two point
   patterns", IEEE TPAMI 13(4), 1991. :doi:`10.1109/34.88573`
"""

from __future__ import annotations

import numpy as np

from shbmm._util.validation import check_int, fail

__all__ = ["CROP_ANCHORS", "CROP_SIZE", "aligned_crops", "crop_settings", "similarity_transform"]

#: Default crop side (pixels).
CROP_SIZE = 64
#: Where the anchors land in the crop, as fractions of its side: right eye, left eye, mouth
#: (the subject's right eye is on the image's left).
CROP_ANCHORS = np.array([[0.30, 0.36], [0.70, 0.36], [0.50, 0.78]])


def similarity_transform(src, dst) -> np.ndarray:
    """Least-squares similarity ``dst ≈ s R src + t`` (Umeyama [1]_, no reflection).

    Parameters
    ----------
    src, dst : (k, 2) array_like
        Corresponding points, ``k >= 2``, finite.

    Returns
    -------
    (2, 3) ndarray
        ``[s R | t]``, the matrix :func:`cv2.warpAffine` takes.
    """
    src, dst = np.asarray(src, float), np.asarray(dst, float)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 2 or len(src) < 2:
        fail(None, "src", f"expected two (k, 2) arrays with k >= 2, got {src.shape}, {dst.shape}")
    if not (np.isfinite(src).all() and np.isfinite(dst).all()):
        fail(None, "src", "points must be finite")
    ms, md = src.mean(0), dst.mean(0)
    a, b = src - ms, dst - md
    u, sv, vt = np.linalg.svd(b.T @ a / len(src))
    d = np.diag([1.0, np.sign(np.linalg.det(u @ vt)) or 1.0])
    rot = u @ d @ vt
    var = (a**2).sum() / len(src)
    if var <= 0:
        fail(None, "src", "the points coincide: no scale")
    s = float(np.trace(np.diag(sv) @ d) / var)
    return np.hstack([s * rot, (md - s * rot @ ms)[:, None]])


def crop_settings(size: int = CROP_SIZE) -> dict:
    """The crop's settings as results.json provenance records them."""
    return {
        "size": int(size),
        "anchors": ["right eye", "left eye", "mouth"],
        "positions": CROP_ANCHORS.tolist(),
        "transform": "similarity (least squares)",
        "interpolation": "bilinear",
        "outside": 0.0,
        "anchors_from": "fitted pose of the image's landmarks",
    }


def aligned_crops(images, anchors, *, size: int = CROP_SIZE) -> np.ndarray:
    """Similarity-aligned crops of a stack of images.

    Parameters
    ----------
    images : (m, H, W) array_like
        Linear intensities.
    anchors : (m, 3, 2) array_like
        :func:`~shbmm.fitting.anchors.anchor_points` of each image; a row with NaN gives a
        crop of NaN.
    size : int, default=CROP_SIZE
        Crop side in pixels.

    Returns
    -------
    (m, size, size) float32 ndarray
    """
    import cv2

    size = check_int(None, "size", size, low=8)
    images = np.asarray(images, dtype=np.float32)
    anchors = np.asarray(anchors, dtype=float)
    if images.ndim != 3 or anchors.shape != (len(images), 3, 2):
        fail(
            None,
            "anchors",
            f"expected (m, H, W) images and (m, 3, 2) anchors, got {images.shape}, {anchors.shape}",
        )
    out = np.full((len(images), size, size), np.nan, np.float32)
    dst = CROP_ANCHORS * size
    for i in np.flatnonzero(np.isfinite(anchors).all(axis=(1, 2))):  # one warp per image
        m = similarity_transform(anchors[i], dst)
        out[i] = cv2.warpAffine(
            images[i],
            m,
            (size, size),
            flags=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=0.0,
        )
    return out
