"""Fit the SHBMM parameters (α, β, ℓ) to one image under unknown lighting (Sec. 3 of [1]_).

Stages
------
1. **Pose and shape** from 2D landmarks (:func:`shbmm.fitting.pose.fit_pose_shape`, Eq. 4-5).
2. **Sampling**: the fitted shape is rasterised into the image with
   :func:`shbmm.geometry.raster.rasterize`;
   every model vertex that is visible (in the image, facing the camera, not hidden) and not seen
   at a grazing angle takes the image value at its projection (bilinear).
3. **β and ℓ** (Sec. 3.2) by the paper's iteration: β₀ = 0; ℓᵢ by least squares from
   ``b_{i-1} ℓ = I``; δβ from the image error ``δI = (B δβ) ℓᵢ``, here as a MAP solve with the
   prior β ~ N(0, diag σ_b²); until ``‖δI‖ < ξ_I`` or ``‖δβ‖ < ξ_β``. Two thresholds keep cast
   shadows (image far below the model) and highlights (far above) out of the solves; saturated
   and black samples never enter.

The SH basis of the model is stored in the model frame (exemplar normals of a frontal head); for a
head turned by ``R`` the camera-frame basis is ``b D(R)ᵀ`` with ``D = sh_rotation(R)``, so the fit
solves for ``ℓ_model = D(R)ᵀ ℓ`` and reports both.

The bilinear model ``(b̄ + Bβ) ℓ`` is not identifiable in one direction: a brighter albedo under a
dimmer light renders the same image. The fit fixes that gauge explicitly: the mean albedo of the
reconstruction ``√(4π) b00`` over the model's vertices is held at the mean face's (a linear
constraint ``g·β = 0``), so the overall brightness of a face goes into ℓ and β only holds what an
image can tell apart (see :func:`gauge_vector`). Errors of ℓ against the truth are therefore
measured up to scale (:func:`lighting_error`), the scale being unknowable from one image.

References
----------
.. [1] L. Zhang, S. Wang, D. Samaras, "Face Synthesis and Recognition from a Single Image under
   Arbitrary Unknown Lighting using a Spherical Harmonic Basis Morphable Model", CVPR 2005.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from shbmm.fitting.batch import estimate_beta_ell_batch
from shbmm.fitting.gram import sample_gram
from shbmm.fitting.plausibility import fit_problem, frame_problem
from shbmm.fitting.pose import PoseShape, fit_pose_shape
from shbmm.fitting.sampling import (
    Sampling,
    bilinear_sample,
    check_sampling,
    pose_failed,
    prepare_sampling,
)
from shbmm.fitting.settings import FitSettings
from shbmm.fitting.solver import estimate_beta_ell, gauge_vector
from shbmm.geometry import sh
from shbmm.model import SHBMM

__all__ = [
    "Fit",
    "fit_image",
    "fit_images",
    "lighting_error",
]


@dataclass(frozen=True)
class Fit:
    """Result of :func:`fit_image`; per-vertex arrays follow the model's vertex order.

    Attributes
    ----------
    alpha, beta : (ks,), (kb,) ndarray
    ell : (T,) ndarray
        Lighting in the camera frame; ``ell_model = D(R)ᵀ ell`` in the model frame.
    scale, rotation, t2d : float, (3, 3), (2,)
        Pose of Eq. 4.
    visible : (n,) bool
        Vertices sampled.
    inliers : (n,) bool
        Samples used by the last solve (not shadow, highlight, saturated or black).
    samples : (n,) float
        Image value at each vertex (NaN where not sampled).
    rendered : (n,) float
        ``(b̄ + Bβ) ℓ`` in the camera frame at every vertex (NaN where not sampled).
    residual_rms, residual_rms_all : float
        RMS of ``samples - rendered`` over the inliers and over every sample (levels).
    used_share : float
        Inliers / samples.
    iterations : int
    converged : bool
    reason : str
        Why not converged ('' when converged).
    cond_ell, cond_beta : float
        Condition numbers of the last ℓ and β systems.
    thresholds : (float, float)
        Residual levels below −low / above +high that marked cast shadows / highlights.
    timings : dict
        Seconds per stage: pose, sample, solve.
    settings : FitSettings
    """

    alpha: np.ndarray
    beta: np.ndarray
    ell: np.ndarray
    ell_model: np.ndarray
    scale: float
    rotation: np.ndarray
    t2d: np.ndarray
    visible: np.ndarray
    inliers: np.ndarray
    samples: np.ndarray
    rendered: np.ndarray
    residual_rms: float
    residual_rms_all: float
    used_share: float
    iterations: int
    converged: bool
    reason: str
    cond_ell: float
    cond_beta: float
    thresholds: tuple[float, float] = (np.inf, np.inf)
    timings: dict = field(default_factory=dict)
    settings: FitSettings = field(default_factory=FitSettings)
    pose: PoseShape | None = field(default=None, repr=False)

    @property
    def error(self) -> np.ndarray:
        """(n,) error image E = I − (b̄ + Bβ) ℓ at the vertices (NaN where not sampled)."""
        return self.samples - self.rendered

    @property
    def posed(self) -> bool:
        """A pose was fitted (False for dark, saturated or flat images and too few landmarks):
        the fit can be drawn, de-lit and re-lit."""
        return self.pose is not None and bool(self.scale > 0)

    def arrays(self) -> dict[str, np.ndarray]:
        """Everything as arrays, for ``fit.npz``."""
        out = {
            k: np.asarray(getattr(self, k))
            for k in (
                "alpha",
                "beta",
                "ell",
                "ell_model",
                "scale",
                "rotation",
                "t2d",
                "visible",
                "inliers",
                "samples",
                "rendered",
                "residual_rms",
                "residual_rms_all",
                "used_share",
                "iterations",
                "converged",
                "cond_ell",
                "cond_beta",
                "thresholds",
            )
        }
        out["translation"] = np.asarray(self.t2d)  # Eq. 4's t2d under the name users expect
        out["rotation_sd"] = np.float64(self.pose.rotation_sd if self.pose else np.nan)
        out["reason"] = np.array(self.reason)
        out.update({f"time_{k}": np.float64(v) for k, v in self.timings.items()})
        return out


def lighting_error(
    ell: np.ndarray, truth: np.ndarray, *, normals: np.ndarray | None = None
) -> tuple[float, float]:
    """Relative error of an estimated lighting vector: ``(up to scale, raw)``.

    Parameters
    ----------
    ell, truth : (T,) ndarray
        Estimated and true lighting in the same frame (``truth`` may have more terms).
    normals : (p, 3) ndarray, optional
        Measure the error as irradiance on these normals (e.g. the visible face's): over the
        normals a face shows, several lighting vectors give nearly the same shading, so the
        coefficient error overstates what matters. Without normals the error is taken on the
        coefficients.

    Returns
    -------
    (float, float)
        ``min_c ‖c·e − t‖ / ‖t‖`` (the part an image can determine, the global scale being
        unknowable from one image) and ``‖e − t‖ / ‖t‖``, where ``e, t`` are the coefficients or
        the irradiances.
    """
    e, t = np.asarray(ell, float), np.asarray(truth, float)[: len(ell)]
    if normals is not None:
        y = sh.sh_basis(np.asarray(normals, float))[:, : len(e)]
        e, t = y @ e, y @ t
    c = (e @ t) / max(e @ e, 1e-300)
    nt = np.linalg.norm(t)
    return float(np.linalg.norm(c * e - t) / nt), float(np.linalg.norm(e - t) / nt)


def _failed(reason: str, model: SHBMM, s: FitSettings, pose: PoseShape | None, timings) -> Fit:
    n = model.n_vertices
    kb = model.shb_basis.shape[1] if s.n_beta is None else s.n_beta
    nan = np.full(n, np.nan)
    t = sh.n_terms(s.order)
    return Fit(
        alpha=pose.alpha if pose is not None else np.zeros(model.shape_basis.shape[1]),
        beta=np.zeros(kb),
        ell=np.zeros(t),
        ell_model=np.zeros(t),
        scale=pose.scale if pose is not None else np.nan,
        rotation=pose.rotation if pose is not None else np.eye(3),
        t2d=pose.t2d if pose is not None else np.full(2, np.nan),
        visible=np.zeros(n, bool),
        inliers=np.zeros(n, bool),
        samples=nan,
        rendered=nan,
        residual_rms=np.nan,
        residual_rms_all=np.nan,
        used_share=0.0,
        iterations=0,
        converged=False,
        reason=reason,
        cond_ell=np.nan,
        cond_beta=np.nan,
        timings=timings,
        settings=s,
        pose=pose,
    )


def _image_problem(img: np.ndarray, s: FitSettings) -> str:
    if img.ndim != 2 or min(img.shape) < 8:
        return f"image: expected a 2-D grey image of at least 8x8 pixels, got shape {img.shape}"
    if not np.isfinite(img).all():
        return "image: contains NaN or infinite values"
    if np.percentile(img, 99) <= s.dark_level + 2:
        return "image too dark: 99 % of pixels are within 2 levels of black"
    if np.mean(img >= s.saturation_level) > 0.5:
        return "image saturated: more than half of the pixels are at the saturation level"
    if np.std(img) < 0.5:
        return "image flat: intensity SD below half a level"
    return ""


def fit_image(
    image: np.ndarray,
    landmarks: np.ndarray,
    model: SHBMM,
    *,
    settings: FitSettings | None = None,
    pose: PoseShape | None = None,
    sampling: Sampling | None = None,
) -> Fit:
    """Fit (α, β, ℓ) and the pose to one image.

    Parameters
    ----------
    image : (H, W) array_like
        Linear intensities on the 0-255 scale (undo any camera gamma first).
    landmarks : (L, 2) array_like
        Image (u, v) of the model's landmarks (``model.mesh.landmark_names`` order), NaN rows for
        missing or hidden ones.
    model : SHBMM
    settings : FitSettings, optional
    pose : PoseShape, optional
        A pose and shape already fitted to these landmarks (skips stage 1).
    sampling : Sampling, optional
        From :func:`prepare_sampling` for these landmarks, model, settings and image size
        (skips stage 1 and the geometry of stage 2; ``timings`` then count only this image's
        work). The result is the same as without it.

    Returns
    -------
    Fit
        Never raises on dark, saturated, flat or non-finite images or bad landmark sets:
        ``converged`` is False and ``reason`` says why. Landmarks that are no face's
        (coincident, collinear, piled on one position, more than half of the usable ones
        outside the image, inconsistent with the fitted face or placing it mostly outside
        the frame: :func:`shbmm.fitting.plausibility.consistency_problem`) and poses outside
        the plausible ranges
        (:mod:`shbmm.fitting.plausibility`) give an unposed fit (``posed`` False) whose
        ``reason`` starts ``pose:`` or ``landmarks:``. A converged fit has finite β, ℓ and
        residual. Raises ValueError for settings the model cannot meet and for landmarks of
        the wrong shape or type (:func:`shbmm.fitting.pose.fit_pose_shape`).
    """
    s = checked_settings(settings, model)
    timings: dict[str, float] = {}
    img = np.asarray(image, dtype=float)
    problem = _image_problem(img, s)
    if problem:
        return _failed(problem, model, s, None, timings)
    if sampling is None:
        t0 = time.perf_counter()
        if pose is None:  # as prepare_sampling would, but checked before the geometry
            pose = fit_pose_shape(
                np.asarray(landmarks, float),
                model,
                n_shape=s.n_alpha,
                landmark_sigma=s.landmark_sigma,
                reference_scale=s.landmark_reference_scale,
            )
        timings = {"pose": time.perf_counter() - t0}
        problem = fit_problem(landmarks, pose, model, img.shape)
        if problem:  # degenerate landmarks, most outside the image, implausible pose
            return _failed(problem, model, s, None if np.isfinite(pose.scale) else pose, timings)
        sampling = prepare_sampling(landmarks, model, img.shape, settings=s, pose=pose)
        timings = dict(sampling.seconds) | timings
    else:
        check_sampling(sampling, img.shape, s)
        timings = {"pose": 0.0, "sample": 0.0}
    pose = sampling.pose
    if pose_failed(pose):
        return _failed(f"pose: {pose.reason}", model, s, pose, timings)
    problem = fit_problem(landmarks, pose, model, img.shape)
    if problem:  # a shared sampling's pose, or landmarks outside this image
        return _failed(problem, model, s, None if np.isfinite(pose.scale) else pose, timings)
    t0 = time.perf_counter()
    vals = bilinear_sample(img, sampling.screen[:, :2])
    vis = sampling.visible & np.isfinite(vals)
    timings["sample"] += time.perf_counter() - t0
    t0 = time.perf_counter()
    idx = np.flatnonzero(vis)
    if not idx.size:  # nothing to solve on (and no empty means: NaN with warnings)
        return _failed(NO_SAMPLES, model, s, None, timings)
    problem = frame_problem(sampling.screen, img.shape)
    if problem:  # the landmarks put most of the face outside this image
        return _failed(f"landmarks: {problem}", model, s, None, timings)
    est = estimate_beta_ell(vals[idx], **_model_terms(model, idx, s), settings=s)
    timings["solve"] = time.perf_counter() - t0
    return assemble_fit(pose, vis, vals, idx, est, model, s, timings)


NO_SAMPLES = "sampling: no vertex of the fitted face is visible in the image"


def checked_settings(settings: FitSettings | None, model: SHBMM) -> FitSettings:
    s = settings or FitSettings()
    if s.order > model.order:
        raise ValueError(f"settings.order: the model has SH order {model.order}, got {s.order}")
    kb_max = model.shb_basis.shape[1]
    if s.n_beta is not None and not 1 <= s.n_beta <= kb_max:
        raise ValueError(f"settings.n_beta: expected 1 to {kb_max}, got {s.n_beta}")
    return s


def _model_terms(model: SHBMM, idx: np.ndarray, s: FitSettings) -> dict:
    """The solver's model arguments at the sampled vertices ``idx``: ``mean_basis, basis,
    sigma, gauge`` (float32 models stay float32: half the bytes)."""
    t = sh.n_terms(s.order)
    kb = model.shb_basis.shape[1] if s.n_beta is None else s.n_beta
    b3 = model.shb_basis.reshape(model.n_vertices, model.n_terms, -1)
    return {
        "mean_basis": model.mean_shb[idx, :t].astype(float),
        "basis": np.ascontiguousarray(b3[idx, :t, :kb]),
        "sigma": model.shb_sigma[:kb],
        "gauge": gauge_vector(model, kb) if s.gauge else None,
    }


def assemble_fit(pose, vis, vals, idx, est: dict, model: SHBMM, s: FitSettings, timings) -> Fit:
    """A :class:`Fit` from the solver's result ``est`` on the samples ``vals[idx]``."""
    n = model.n_vertices
    samples = np.full(n, np.nan)
    samples[idx] = vals[idx]
    inl = np.zeros(n, bool)
    inl[idx] = est["inliers"]
    rendered = np.full(n, np.nan)
    rendered[idx] = est["rendered"]
    r = samples[idx] - rendered[idx]
    ell_model = est["ell"]
    d = sh.sh_rotation(pose.rotation, order=s.order)  # Y(R n) = D Y(n)
    rms = float(np.sqrt(np.mean(r[est["inliers"]] ** 2))) if est["inliers"].any() else np.nan
    converged, reason = est["converged"], est["reason"]
    finite = np.isfinite(est["beta"]).all() and np.isfinite(ell_model).all() and np.isfinite(rms)
    if converged and not finite:  # never report a fit with NaN or infinite results
        converged, reason = False, "the solve gave non-finite beta, ell or residual"
    return Fit(
        alpha=pose.alpha,
        beta=est["beta"],
        ell=d @ ell_model,
        ell_model=ell_model,
        scale=pose.scale,
        rotation=pose.rotation,
        t2d=pose.t2d,
        visible=vis,
        inliers=inl,
        samples=samples,
        rendered=rendered,
        residual_rms=rms,
        residual_rms_all=float(np.sqrt(np.mean(r**2))),
        used_share=float(est["inliers"].mean()),
        iterations=est["iterations"],
        converged=converged,
        reason=reason,
        cond_ell=est["cond_ell"],
        cond_beta=est["cond_beta"],
        thresholds=est["thresholds"],
        timings=timings,
        settings=s,
        pose=pose,
    )


def fit_images(
    images,
    landmarks: np.ndarray,
    model: SHBMM,
    *,
    settings: FitSettings | None = None,
    sampling: Sampling | None = None,
    conditions: bool = True,
) -> list[Fit]:
    """Fit many images of one face in one pose (its lightings) together.

    The images share the landmarks, so the pose, the sampled vertices and what depends on the
    sampled basis alone are computed once (:func:`shbmm.fitting.batch.estimate_beta_ell_batch`).
    Each result equals :func:`fit_image`'s to rounding (``tests/fitting/test_batch.py``).

    Parameters
    ----------
    images : sequence of (H, W) array_like
        Linear intensities on the 0-255 scale, all of one size.
    landmarks : (L, 2) array_like
        As for :func:`fit_image`, shared by every image.
    model : SHBMM
    settings : FitSettings, optional
    sampling : Sampling, optional
        From :func:`prepare_sampling` for these landmarks, model, settings and size.
    conditions : bool
        Compute each fit's ``cond_ell`` and ``cond_beta`` (two eigenvalue decompositions an
        image); False leaves them NaN (the runner, whose cache stores neither).

    Returns
    -------
    list of Fit
        One per image, in order; ``timings`` share the batch's pose, sampling and solve time
        equally among its images.
    """
    s = checked_settings(settings, model)
    imgs = [np.asarray(im, dtype=float) for im in images]
    if not imgs:
        return []
    if len({im.shape for im in imgs}) > 1:
        raise ValueError(f"images: expected one size, got {sorted({im.shape for im in imgs})}")
    problems = [_image_problem(im, s) for im in imgs]
    fits: list[Fit | None] = [_failed(p, model, s, None, {}) if p else None for p in problems]
    todo = [i for i, p in enumerate(problems) if not p]
    if not todo:
        return fits
    shared = {"pose": 0.0, "sample": 0.0}  # the batch's shared stages, split over its images
    if sampling is None:
        sampling = prepare_sampling(landmarks, model, imgs[todo[0]].shape, settings=s)
        shared |= {k: v / len(todo) for k, v in sampling.seconds.items()}
    else:
        check_sampling(sampling, imgs[todo[0]].shape, s)
    pose = sampling.pose
    problem = (
        f"pose: {pose.reason}"
        if pose_failed(pose)
        else fit_problem(landmarks, pose, model, imgs[todo[0]].shape)
    )
    if problem:  # degenerate landmarks, most outside the images, implausible pose
        kept = pose if pose_failed(pose) or not np.isfinite(pose.scale) else None
        return [f or _failed(problem, model, s, kept, shared) for f in fits]
    t0 = time.perf_counter()
    vals = bilinear_sample(np.stack([imgs[i] for i in todo]), sampling.screen[:, :2])
    vis = sampling.visible & np.isfinite(vals).all(0)  # finite images: the same for every one
    idx = np.flatnonzero(vis)
    t_sample = (time.perf_counter() - t0) / len(todo)
    if not idx.size:
        return [f or _failed(NO_SAMPLES, model, s, None, shared) for f in fits]
    problem = frame_problem(sampling.screen, imgs[todo[0]].shape)
    if problem:  # the landmarks put most of the face outside these images
        return [f or _failed(f"landmarks: {problem}", model, s, None, shared) for f in fits]
    t0 = time.perf_counter()
    terms = _model_terms(model, idx, s)
    _, t, kb = terms["basis"].shape  # the settings' SH terms and β size
    ests = estimate_beta_ell_batch(
        vals[:, idx],
        **terms,
        settings=s,
        conditions=conditions,
        gram=sample_gram(model, idx, t, kb),
    )
    t_solve = (time.perf_counter() - t0) / len(todo)
    for i, v, est in zip(todo, vals, ests, strict=True):
        times = shared | {"sample": shared["sample"] + t_sample, "solve": t_solve}
        fits[i] = assemble_fit(pose, vis, v, idx, est, model, s, times)
    return fits
