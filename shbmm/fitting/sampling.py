"""Stages 1 and 2 of the image fit: pose and shape from landmarks, then which model vertices are
sampled where (:func:`prepare_sampling`), and the image values there (:func:`bilinear_sample`).

Every image with the same landmarks, model, settings and size shares one :class:`Sampling`
(the lightings of one subject and pose), so a batch prepares it once.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from scipy.sparse import csr_array

from shbmm.fitting.pose import PoseShape, fit_pose_shape
from shbmm.fitting.settings import FitSettings
from shbmm.geometry.camera import to_screen
from shbmm.geometry.mesh import vertex_normals
from shbmm.geometry.occlusion import visible_vertices
from shbmm.model import SHBMM

__all__ = ["Sampling", "bilinear_sample", "check_sampling", "pose_failed", "prepare_sampling"]


def bilinear_sample(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear image values at sub-pixel positions.

    Parameters
    ----------
    image : (H, W) or (m, H, W) ndarray
        One image, or a stack sampled at the same positions.
    uv : (p, 2) ndarray
        (u, v) positions, pixel centres at integers (``shbmm.geometry.raster`` convention).

    Returns
    -------
    (p,) or (m, p) ndarray
        NaN where a position lies outside the image's pixel centres.

    Notes
    -----
    The four weights of every position make one sparse (p, H W) matrix, applied to all the
    images at once (faster than four gathers per image); a NaN pixel makes NaN every position
    it weighs in, as its product would.
    """
    img = np.asarray(image, dtype=float)
    h, w = img.shape[-2:]
    u, v = uv[:, 0], uv[:, 1]
    ok = (u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1)
    u0 = np.clip(np.floor(u), 0, w - 2).astype(int)
    v0 = np.clip(np.floor(v), 0, h - 2).astype(int)
    fu, fv = np.clip(u - u0, 0, 1), np.clip(v - v0, 0, 1)
    i00 = v0 * w + u0
    cols = np.stack([i00, i00 + 1, i00 + w, i00 + w + 1], axis=1).ravel()
    weights = np.stack([(1 - fu) * (1 - fv), fu * (1 - fv), (1 - fu) * fv, fu * fv], axis=1)
    mat = csr_array(
        (weights.ravel(), cols, np.arange(0, 4 * len(uv) + 1, 4)), shape=(len(uv), h * w)
    )
    val = (mat @ img.reshape(-1, h * w).T).T  # (m, p)
    return np.where(ok, val, np.nan).reshape((*img.shape[:-2], len(uv)))


@dataclass(frozen=True)
class Sampling:
    """Stages 1 and 2 of :func:`fit_image` without the image values: the pose and which vertices
    are sampled where. Every image with the same landmarks, model, settings and size shares it
    (the lightings of one subject and pose), so a batch prepares it once.

    Attributes
    ----------
    pose : PoseShape
    screen : (n, 3) ndarray or None
        Vertex (u, v, z) of the fitted shape; None when no pose could be fitted.
    visible : (n,) ndarray of bool or None
        Vertices in the image, facing the camera, not hidden and not grazing (``min_cos``).
    shape : (int, int)
        Image size it was prepared for.
    seconds : dict
        Time of the ``pose`` and ``sample`` (geometry) stages.
    settings : FitSettings
        The settings it was prepared with (``n_alpha``, ``landmark_sigma``,
        ``landmark_reference_scale``, ``min_cos`` matter).
    """

    pose: PoseShape
    screen: np.ndarray | None
    visible: np.ndarray | None
    shape: tuple[int, int]
    seconds: dict
    settings: FitSettings


def pose_failed(pose: PoseShape) -> bool:
    return not pose.converged and pose.n_used < 4


def prepare_sampling(
    landmarks: np.ndarray,
    model: SHBMM,
    shape: tuple[int, int],
    *,
    settings: FitSettings | None = None,
    pose: PoseShape | None = None,
) -> Sampling:
    """Pose, shape and the sampled vertices for images of size ``shape`` with these landmarks.

    Parameters are those of :func:`fit_image`; ``shape`` is the images' (H, W).
    """
    s = settings or FitSettings()
    t0 = time.perf_counter()
    if pose is None:
        pose = fit_pose_shape(
            np.asarray(landmarks, float),
            model,
            n_shape=s.n_alpha,
            landmark_sigma=s.landmark_sigma,
            reference_scale=s.landmark_reference_scale,
        )
    seconds = {"pose": time.perf_counter() - t0}
    shape = tuple(int(x) for x in shape)
    if pose_failed(pose):
        return Sampling(pose, None, None, shape, seconds, s)
    t0 = time.perf_counter()
    verts = model.shape(pose.alpha)
    screen = to_screen(verts, scale=pose.scale, rotation=pose.rotation, t2d=pose.t2d)
    ncam = vertex_normals(verts, model.triangles) @ pose.rotation.T
    vis = visible_vertices(screen, model.triangles, shape, normals=ncam)
    vis &= ncam[:, 2] >= s.min_cos
    seconds["sample"] = time.perf_counter() - t0
    return Sampling(pose, screen, vis, shape, seconds, s)


def check_sampling(sampling: Sampling, shape, s: FitSettings) -> None:
    if sampling.shape != tuple(shape):
        raise ValueError(f"sampling: prepared for images of {sampling.shape}, got {tuple(shape)}")
    for k in ("n_alpha", "landmark_sigma", "landmark_reference_scale", "min_cos"):
        if getattr(sampling.settings, k) != getattr(s, k):
            raise ValueError(f"sampling: prepared with another settings.{k}")
