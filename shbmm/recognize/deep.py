"""A deep face-recognition baseline: dlib's ResNet face descriptor on its own 5-point alignment.

dlib's ``face_recognition_model_v1`` (``dlib_face_recognition_resnet_model_v1.dat``, from the
``face_recognition_models`` package; King [1]_) maps a face to a 128-D descriptor in which, on
the photographs it was trained on, two images of one person are usually closer than 0.6
(Euclidean). It aligns the face itself (``get_face_chip``: the least-squares similarity that
puts 5 landmarks at the places of its mean face, a 150 × 150 chip with ``padding`` 0.25 around
it) from a ``full_object_detection`` of 5 points in the order of dlib's
``shape_predictor_5_face_landmarks``: the subject's left eye outer and inner corner, the right
eye outer and inner corner, the bottom of the nose (iBUG 46, 43, 37, 40, 34:
:data:`~shbmm.data.ibug.DLIB5_IN_IBUG68`).

Conventions
-----------
- **The 5 points** come from the landmarks the harness has for each image, not from a detector:
  on the synthetic renders (a head without hair or ears) dlib's HOG detector misses most
  side-lit and turned faces (``shbmm landmarks-report``), and a fit's pose aligns them all.
  The features of a run hold each image's three alignment anchors (right eye centre, left eye
  centre, mouth centre, :func:`shbmm.fitting.anchors.anchor_points`, projected by the pose
  fitted to the image's landmarks), the same the 2-D baselines crop by. :func:`dlib_points`
  places dlib's 5 points by the least-squares similarity that maps the anchors of the canonical
  iBUG layout (:data:`~shbmm.data.ibug.IBUG68_CANONICAL`: the mean of each eye's six points, of
  the eight inner-lip points) onto the image's anchors; :func:`five_from_ibug68` takes them
  from 68 detected points instead. dlib then aligns on them as on a detector's.
- The points are rounded to whole pixels (a ``full_object_detection`` holds integers).
- **Images** are the harness's grey levels (linear, 0-255), rounded and clipped to ``uint8``
  and repeated into the three channels dlib wants. No jitter (``num_jitters=0``).
- A row without anchors (a failed fit) has a NaN descriptor: it matches nothing.
- dlib is imported only when a descriptor is computed; without it one error line names
  ``python -m pip install 'shbmm[detect]'``.

References
----------
.. [1] D. E. King, "Dlib-ml: A Machine Learning Toolkit", JMLR 10, 2009; the ResNet face
   descriptor: "High Quality Face Recognition with Deep Metric Learning", dlib blog, 2017
   (99.38 % on LFW), http://blog.dlib.net/2017/02/high-quality-face-recognition-with-deep.html
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from shbmm._util.validation import check_float, check_int, fail
from shbmm.data.detect import dlib_modules, dlib_versions, require_dlib, to_uint8
from shbmm.data.ibug import DLIB5_IN_IBUG68, IBUG68_CANONICAL
from shbmm.recognize.align import similarity_transform

__all__ = [
    "DESCRIPTOR_SIZE",
    "DLIB_MATCH_THRESHOLD",
    "deep_features",
    "deep_settings",
    "dlib_points",
    "face_descriptors",
    "five_from_ibug68",
]

#: Length of dlib's face descriptor.
DESCRIPTOR_SIZE = 128
#: dlib's own decision threshold: Euclidean distances below it are "the same person" on LFW.
DLIB_MATCH_THRESHOLD = 0.6
#: Padding of dlib's face chip around the 5 points (its default), and its side in pixels.
PADDING = 0.25
CHIP_SIZE = 150

#: (3, 2) canonical anchors (mm, y up): right eye centre, left eye centre, mouth centre, as
#: :mod:`shbmm.fitting.anchors` averages them on an iBUG-68 model.
CANONICAL_ANCHORS = np.stack(
    [
        IBUG68_CANONICAL[36:42].mean(0),
        IBUG68_CANONICAL[42:48].mean(0),
        IBUG68_CANONICAL[60:68].mean(0),
    ]
)
#: (5, 2) canonical positions (mm, y up) of dlib's 5 points, in dlib's order.
CANONICAL_FIVE = IBUG68_CANONICAL[list(DLIB5_IN_IBUG68)]


def five_from_ibug68(landmarks) -> np.ndarray:
    """dlib's 5 points from 68 iBUG points.

    Parameters
    ----------
    landmarks : (68, 2) or (m, 68, 2) array_like
        iBUG 68 points in iBUG order (:mod:`shbmm.data.ibug`).

    Returns
    -------
    (5, 2) or (m, 5, 2) ndarray
        Rows :data:`~shbmm.data.ibug.DLIB5_IN_IBUG68`: left eye outer, inner corner, right eye
        outer, inner corner, below the nose.
    """
    p = np.asarray(landmarks, dtype=float)
    if p.shape[-2:] != (68, 2):
        fail(None, "landmarks", f"expected (..., 68, 2) iBUG points, got shape {p.shape}")
    return p[..., list(DLIB5_IN_IBUG68), :]


def dlib_points(anchors) -> np.ndarray:
    """dlib's 5 points placed by the alignment anchors of each image (module Conventions).

    Parameters
    ----------
    anchors : (m, 3, 2) array_like
        ``Features.anchors``: right eye, left eye, mouth centre ``(u, v)`` in pixels.

    Returns
    -------
    (m, 5, 2) ndarray
        NaN rows where the anchors are not finite.
    """
    a = np.asarray(anchors, dtype=float)
    if a.ndim != 3 or a.shape[1:] != (3, 2):
        fail(None, "anchors", f"expected (m, 3, 2) anchors, got shape {a.shape}")
    flip = np.array([1.0, -1.0])  # canonical y is up, image v is down
    out = np.full((len(a), 5, 2), np.nan)
    for i in np.flatnonzero(np.isfinite(a).all(axis=(1, 2))):
        m = similarity_transform(CANONICAL_ANCHORS * flip, a[i])
        out[i] = (CANONICAL_FIVE * flip) @ m[:, :2].T + m[:, 2]
    return out


@lru_cache(maxsize=1)
def _descriptor():
    """dlib and its ResNet face descriptor, loaded once per process."""
    require_dlib(None, "dlib-resnet")
    dlib, models = dlib_modules()
    return dlib, dlib.face_recognition_model_v1(models.face_recognition_model_location())


def _uint8_rgb(image: np.ndarray) -> np.ndarray:
    grey = to_uint8(np.nan_to_num(image))
    return np.ascontiguousarray(np.repeat(grey[:, :, None], 3, axis=2))


def face_descriptors(images, points, *, padding: float = PADDING, jitters: int = 0) -> np.ndarray:
    """dlib's 128-D ResNet descriptor of each image, aligned by dlib on its 5 points.

    Parameters
    ----------
    images : (m, H, W) array_like
        Grey levels on the 0-255 scale (rounded and clipped to uint8, repeated into RGB).
    points : (m, 5, 2) array_like
        dlib's 5 points ``(u, v)`` of each image (:func:`dlib_points`,
        :func:`five_from_ibug68`); a row with NaN gives a NaN descriptor.
    padding : float, default=0.25
        dlib's chip padding around the points.
    jitters : int, default=0
        dlib's ``num_jitters`` (0: the chip once).

    Returns
    -------
    (m, 128) float32 ndarray
    """
    x = np.asarray(images, dtype=np.float32)
    p = np.asarray(points, dtype=float)
    if x.ndim != 3 or p.shape != (len(x), 5, 2):
        fail(
            None,
            "points",
            f"expected (m, H, W) images and (m, 5, 2) points, got {x.shape}, {p.shape}",
        )
    padding = check_float(None, "padding", padding, low=0)
    jitters = check_int(None, "jitters", jitters, low=0)
    out = np.full((len(x), DESCRIPTOR_SIZE), np.nan, np.float32)
    ok = np.flatnonzero(np.isfinite(p).all(axis=(1, 2)))
    if not len(ok):
        return out
    dlib, net = _descriptor()
    for i in ok:  # a full_object_detection holds whole pixels, as dlib's shape predictor's
        q = np.rint(p[i]).astype(int)
        box = dlib.rectangle(*map(int, q.min(0)), *map(int, q.max(0)))
        shape = dlib.full_object_detection(box, [dlib.point(int(u), int(v)) for u, v in q])
        out[i] = net.compute_face_descriptor(_uint8_rgb(x[i]), shape, jitters, padding)
    return out


def deep_features(kind: str, raw, anchors) -> np.ndarray:
    """The ``(m, 128)`` feature matrix of a deep baseline kind (``'dlib_resnet'``).

    Parameters
    ----------
    kind : str
        ``'dlib_resnet'`` (:data:`~shbmm.recognize.presets.DEEP_KINDS`).
    raw : (m, H*W) array_like
        ``Features.raw``: each image flattened, ``H == W``.
    anchors : (m, 3, 2) array_like
        ``Features.anchors`` (NaN rows give NaN descriptors).

    Returns
    -------
    (m, 128) float32 ndarray
    """
    if kind != "dlib_resnet":
        fail(None, "kind", f"unknown deep feature kind {kind!r}", ["dlib_resnet"])
    if anchors is None:
        fail(
            None, "anchors", "the features have no alignment anchors: the deep baseline needs them"
        )
    raw = np.asarray(raw, dtype=np.float32)
    side = math.isqrt(raw.shape[1]) if raw.ndim == 2 else 0
    if raw.ndim != 2 or side * side != raw.shape[1]:
        fail(None, "raw", f"expected (m, H*W) rows of square images, got shape {raw.shape}")
    return face_descriptors(raw.reshape(len(raw), side, side), dlib_points(anchors))


def deep_settings() -> dict:
    """``provenance.crop.kinds.dlib_resnet`` of results.json: the model, alignment and input."""
    return {
        "model": "dlib_face_recognition_resnet_model_v1.dat (face_recognition_models)",
        "descriptor": DESCRIPTOR_SIZE,
        "alignment": "dlib get_face_chip on 5 points (iBUG 46, 43, 37, 40, 34)",
        "points_from": "similarity of the canonical iBUG anchors onto the image's anchors",
        "chip": CHIP_SIZE,
        "padding": PADDING,
        "jitters": 0,
        "input": "grey levels rounded, clipped to uint8, repeated to RGB",
        "threshold": DLIB_MATCH_THRESHOLD,
        "versions": dlib_versions(),
    }
