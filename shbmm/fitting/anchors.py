"""Alignment anchors of a fitted face: its eyes and mouth in the image.

The three anchors are, in this order, the subject's right eye centre, left eye centre and mouth
centre, each the mean of a group of landmark vertices of the model (:func:`anchor_groups`),
projected by the pose and shape fitted from the image's landmarks (:func:`anchor_points`). They
go into every fit-cache entry; :mod:`shbmm.recognize.align` crops 2-D baselines' images by them.
"""

from __future__ import annotations

import numpy as np

from shbmm._util.validation import fail
from shbmm.geometry.camera import to_screen

__all__ = ["anchor_groups", "anchor_points"]

# Landmark names (of the model's landmark set) whose vertices are averaged into each anchor.
_GROUPS = {
    "shbmm": (("ps_r",), ("ps_l",), ("sto",)),
    # iBUG 68 (1-based): 37-42 the subject's right eye, 43-48 the left, 61-68 the inner lips
    "ibug68": (
        tuple(f"ib{i:02d}" for i in range(37, 43)),
        tuple(f"ib{i:02d}" for i in range(43, 49)),
        tuple(f"ib{i:02d}" for i in range(61, 69)),
    ),
}


def anchor_groups(mesh) -> tuple[np.ndarray, ...]:
    """Vertex indices averaged into each of the three anchors, from the mesh's landmark names.

    Parameters
    ----------
    mesh : FaceMesh
        ``model.mesh``; its ``landmarks`` (name -> vertex) are the model's own set or iBUG 68.

    Returns
    -------
    tuple of three (k,) int ndarray
    """
    names = mesh.landmarks
    for groups in _GROUPS.values():
        if all(n in names for g in groups for n in g):
            return tuple(np.array([names[n] for n in g]) for g in groups)
    fail(
        None,
        "mesh.landmarks",
        "no eye and mouth landmarks to align crops with",
        ["the model's own set (ps_r, ps_l, sto)", "iBUG 68 (ib37..ib68)"],
    )


def anchor_points(pose, model) -> np.ndarray:
    """Image positions of the anchors under a fitted pose and shape.

    Parameters
    ----------
    pose : PoseShape or None
        ``Fit.pose``; None or unposed gives NaN.
    model : SHBMM

    Returns
    -------
    (3, 2) float32 ndarray
        ``(u, v)`` of the right eye, left eye and mouth centres (NaN without a pose): the mean
        of each group's vertices of ``model.shape(pose.alpha)`` under ``to_screen`` (only those
        vertices are computed).
    """
    if pose is None or not np.isfinite(pose.scale):
        return np.full((3, 2), np.nan, np.float32)
    groups = anchor_groups(model.mesh)
    rows = np.concatenate(groups)
    a = np.asarray(pose.alpha, dtype=float)
    coords = (3 * rows[:, None] + np.arange(3)).ravel()  # the basis rows of these vertices
    pts = model.mean_shape[rows] + (model.shape_basis[coords, : len(a)] @ a).reshape(-1, 3)
    uv = to_screen(pts, scale=pose.scale, rotation=pose.rotation, t2d=pose.t2d)[:, :2]
    ends = np.cumsum([len(g) for g in groups])[:-1]
    return np.stack([u.mean(0) for u in np.split(uv, ends)]).astype(np.float32)
