"""How well dlib's detector finds the synthetic faces and their 68 landmarks, against the truth.

The renders know where every iBUG-68 point is (the model vertex of each,
:func:`shbmm.data.ibug.ibug_vertices`, projected; points the head hides are left out), so the
detector's error is measured exactly: the 300-W measure (mean point distance over the
inter-ocular distance, :func:`shbmm.data.detect.landmark_error`) by pose and light, and the
share of images where no face is found. It says where ``[data] landmarks = "detect"`` can be
trusted and where the harness falls back on a pose's pooled landmarks
(:mod:`shbmm.data.disk`) or skips the image.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np
import pandas as pd

from shbmm.data.detect import Detector, inter_ocular, landmark_error
from shbmm.data.disk import pool_landmarks
from shbmm.data.synthetic import render_subject, true_ibug_points
from shbmm.scene.rigs import get_rig

__all__ = ["detection_accuracy", "detection_summary"]


def detection_accuracy(
    rig: str = "yaleb",
    *,
    subjects: Sequence[int] = (0, 1, 2),
    poses: Sequence[str] | None = None,
    illuminations: Sequence[str] | None = None,
    detector: Detector | None = None,
    side: int = 128,
    resolution: int = 113,
) -> pd.DataFrame:
    """Detect every render of the subjects under the rig's poses and lights; one row each.

    Parameters
    ----------
    rig : str
        A synthetic rig (:func:`shbmm.scene.rigs.get_rig`).
    subjects : sequence of int
        Subject seeds.
    poses, illuminations : sequences of str, optional
        Default: all the rig's (the ambient image left out).
    detector : Detector, optional
        Default ``Detector()`` (HOG, upsample 1, 68 points).
    side : int
        Square image size in pixels (the face fills the same share at any size).
    resolution : int
        Face mesh resolution of the renders.

    Returns
    -------
    pandas.DataFrame
        ``subject, pose, illumination, subset, azimuth, elevation, found, faces, error_px,
        error_iod, iod_px, ms`` (errors NaN where no face was found, shares NaN where an eye
        is hidden) and ``pooled_iod``: the error of the median of the subject and pose's
        detections (what ``pooling = "subject-pose"`` fits with).
    """
    det = detector or Detector()
    r = get_rig(rig).resized(side)
    poses = list(poses or r.poses)
    ills = [n for n in (illuminations or r.illuminations) if r.illuminations[n].kind != "ambient"]
    rows = []
    for s in subjects:
        for pose in poses:
            renders = render_subject(s, r, pose, ills, resolution=resolution)
            truth = true_ibug_points(renders[0].geometry)
            found_points = []
            for ill, rendering in zip(ills, renders, strict=True):
                t = time.perf_counter()
                found = det.detect(rendering.image)
                ms = 1e3 * (time.perf_counter() - t)
                info = r.illuminations[ill]
                err = (np.nan, np.nan) if found is None else landmark_error(found.points, truth)
                found_points.append(None if found is None else found.points)
                rows.append(
                    {
                        "subject": s,
                        "pose": pose,
                        "illumination": ill,
                        "subset": int(info.subset),
                        "azimuth": float(info.azimuth),
                        "elevation": float(info.elevation),
                        "found": found is not None,
                        "faces": 0 if found is None else found.faces,
                        "error_px": err[0],
                        "error_iod": err[1],
                        "iod_px": inter_ocular(truth),
                        "ms": ms,
                    }
                )
            pooled, _ = pool_landmarks(found_points)
            share = np.nan if pooled is None else landmark_error(pooled, truth)[1]
            for row in rows[len(rows) - len(ills) :]:
                row["pooled_iod"] = share
    return pd.DataFrame(rows)


def detection_summary(rows: pd.DataFrame, by: Sequence[str] = ("pose", "subset")) -> pd.DataFrame:
    """Per group: images, share found, median and 90th-percentile error (share of the
    inter-ocular distance, found faces only), median px, the pooled landmarks' median error
    and ms an image.

    Parameters
    ----------
    rows : pandas.DataFrame
        :func:`detection_accuracy`'s.
    by : sequence of str
        Columns to group by.
    """
    g = rows.groupby(list(by), sort=True)
    return pd.DataFrame(
        {
            "images": g.size(),
            "found": g["found"].mean(),
            "median_iod": g["error_iod"].median(),
            "p90_iod": g["error_iod"].quantile(0.9),
            "median_px": g["error_px"].median(),
            "pooled_iod": g["pooled_iod"].median(),
            "ms": g["ms"].median(),
        }
    ).reset_index()
