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
from functools import partial

import numpy as np

from shbmm._util.validation import (
    check_bool,
    check_choice,
    check_fields,
    check_float,
    check_int,
    fail,
)
from shbmm.fitting.pose import PoseShape, fit_pose_shape
from shbmm.geometry import sh
from shbmm.geometry.camera import to_screen
from shbmm.geometry.mesh import vertex_normals
from shbmm.geometry.raster import visible_vertices
from shbmm.model import SHBMM

__all__ = [
    "Fit",
    "FitSettings",
    "Sampling",
    "bilinear_sample",
    "estimate_beta_ell",
    "fit_image",
    "gauge_vector",
    "lighting_error",
    "prepare_sampling",
]


@dataclass(frozen=True)
class FitSettings:
    """Settings of :func:`fit_image` (all keyword; defaults are the project's).

    Parameters
    ----------
    order : {0, 1, 2}
        SH order used (at most the model's).
    n_beta, n_alpha : int or None
        β and α components used (default all of the model's).
    noise_share : float
        SD of what the model cannot explain (the MAP likelihood's noise) as a share of the median
        sample. It is much larger than sensor noise because unmodelled texture and shape errors
        are spatially correlated; with ``prior_weight`` it sets how strongly β is pulled toward
        the mean face, and so how little β can absorb shading or shadows. Being relative, it
        keeps the fit equivariant: twice the image gives twice ℓ and the same β.
    prior_weight : float
        Multiplies the prior precision ``1/σ_b²`` (0 gives plain least squares).
    gauge : bool
        Hold the reconstruction's mean albedo at the mean face's (removes the scale ambiguity).
    max_iter : int
        Iterations of the ℓ / β alternation.
    xi_image, xi_beta : float
        Stopping thresholds ξ_I (relative change of the residual norm) and ξ_β (‖δβ‖ relative to
        the prior scale ‖σ_b‖).
    shadow_k, highlight_k : float
        Thresholds, in robust residual SDs, below / above which a sample is a cast shadow /
        highlight and leaves the solves.
    floor : float
        The thresholds never come closer to zero than this many levels.
    shadow_ratio : float
        A sample darker than this share of the model's prediction is a cast shadow whatever its
        absolute residual (a shadow takes a light away; in dim regions that is few levels).
    reweight_iter : int
        The thresholds are re-applied after each of the first ``reweight_iter`` iterations, then
        the sample set is frozen so that the iteration converges.
    dark_level, saturation_level : float
        Samples at or below / at or above these levels never enter the solves.
    min_cos : float
        Vertices whose camera-frame normal makes cos < ``min_cos`` with the view axis are not
        sampled (grazing silhouettes).
    landmark_sigma : float
        Landmark noise SD (pixels) for the shape prior of stage 1.

    Raises
    ------
    ValueError
        ``<field>: <problem>`` for a field of the wrong type (booleans are not numbers) or out of
        range: ``noise_share, shadow_k, highlight_k, landmark_sigma > 0``; ``prior_weight, xi_*,
        floor >= 0``; ``n_beta, max_iter >= 1``; ``n_alpha, reweight_iter >= 0``; ``shadow_ratio``
        in [0, 1], ``min_cos`` in [-1, 1]; ``dark_level < saturation_level``, all finite. Integer
        values of float fields are stored as floats.
    """

    order: int = 2
    n_beta: int | None = None
    n_alpha: int | None = None
    noise_share: float = 0.3
    prior_weight: float = 1.0
    gauge: bool = True
    max_iter: int = 30
    xi_image: float = 1e-4
    xi_beta: float = 1e-4
    shadow_k: float = 3.0
    highlight_k: float = 3.0
    floor: float = 6.0
    reweight_iter: int = 4
    shadow_ratio: float = 0.6
    dark_level: float = 1.0
    saturation_level: float = 254.5
    min_cos: float = 0.2
    landmark_sigma: float = 1.0

    def __post_init__(self):
        """Check every field's type and range (ValueError ``<field>: <problem>``)."""
        positive = partial(check_float, low=0, low_open=True)
        non_negative, count = partial(check_float, low=0), partial(check_int, low=0)
        check_fields(self, {
            "order": partial(check_choice, allowed=(0, 1, 2)),
            "n_beta": partial(check_int, low=1, none=True),
            "n_alpha": partial(count, none=True),
            "noise_share": positive,
            "prior_weight": non_negative,
            "gauge": check_bool,
            "max_iter": partial(check_int, low=1),
            "xi_image": non_negative,
            "xi_beta": non_negative,
            "shadow_k": positive,
            "highlight_k": positive,
            "floor": non_negative,
            "reweight_iter": count,
            "shadow_ratio": partial(check_float, low=0, high=1),
            "dark_level": check_float,
            "saturation_level": check_float,
            "min_cos": partial(check_float, low=-1, high=1),
            "landmark_sigma": positive,
        })  # fmt: skip
        if self.saturation_level <= self.dark_level:
            fail(None, "saturation_level", f"expected more than dark_level={self.dark_level}, "
                 f"got {self.saturation_level}")  # fmt: skip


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

    def arrays(self) -> dict[str, np.ndarray]:
        """Everything as arrays, for ``fit.npz``."""
        out = {k: np.asarray(getattr(self, k)) for k in (
            "alpha", "beta", "ell", "ell_model", "scale", "rotation", "t2d", "visible", "inliers",
            "samples", "rendered", "residual_rms", "residual_rms_all", "used_share", "iterations",
            "converged", "cond_ell", "cond_beta", "thresholds")}  # fmt: skip
        out["translation"] = np.asarray(self.t2d)  # Eq. 4's t2d under the name users expect
        out["rotation_sd"] = np.float64(self.pose.rotation_sd if self.pose else np.nan)
        out["reason"] = np.array(self.reason)
        out.update({f"time_{k}": np.float64(v) for k, v in self.timings.items()})
        return out


def bilinear_sample(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear image values at sub-pixel positions.

    Parameters
    ----------
    image : (H, W) ndarray
    uv : (p, 2) ndarray
        (u, v) positions, pixel centres at integers (``shbmm.geometry.raster`` convention).

    Returns
    -------
    (p,) ndarray
        NaN where a position lies outside the image's pixel centres.
    """
    img = np.asarray(image, dtype=float)
    h, w = img.shape
    u, v = uv[:, 0], uv[:, 1]
    ok = (u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1)
    u0 = np.clip(np.floor(u), 0, w - 2).astype(int)
    v0 = np.clip(np.floor(v), 0, h - 2).astype(int)
    fu, fv = np.clip(u - u0, 0, 1), np.clip(v - v0, 0, 1)
    val = (
        img[v0, u0] * (1 - fu) * (1 - fv)
        + img[v0, u0 + 1] * fu * (1 - fv)
        + img[v0 + 1, u0] * (1 - fu) * fv
        + img[v0 + 1, u0 + 1] * fu * fv
    )
    return np.where(ok, val, np.nan)


def gauge_vector(model: SHBMM, n_beta: int | None = None) -> np.ndarray:
    """(kb,) vector g with ``g·β`` = change of the mean reconstructed albedo ``√(4π) b00``."""
    k = model.shb_basis.shape[1] if n_beta is None else n_beta
    t = model.n_terms
    b00 = model.shb_basis[0::t, :k]  # rows of the b00 term of every vertex
    return np.sqrt(4 * np.pi) * b00.mean(0).astype(float)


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


def _robust_sd(r: np.ndarray) -> float:
    return float(1.4826 * np.median(np.abs(r - np.median(r)))) if len(r) else 0.0


def estimate_beta_ell(
    samples: np.ndarray,
    mean_basis: np.ndarray,
    basis: np.ndarray,
    sigma: np.ndarray,
    *,
    settings: FitSettings = FitSettings(),
    gauge: np.ndarray | None = None,
) -> dict:
    """The paper's alternation for β and ℓ on sampled vertices (Sec. 3.2, Eq. 7).

    Parameters
    ----------
    samples : (v,) ndarray
        Image values at the sampled vertices.
    mean_basis : (v, T) ndarray
        ``b̄`` at those vertices (in the frame ℓ is wanted in).
    basis : (v, T, k) ndarray
        ``B`` at those vertices.
    sigma : (k,) ndarray
        Prior SDs of β.
    gauge : (k,) ndarray, optional
        Constraint ``gauge·β = 0`` (see :func:`gauge_vector`).

    Returns
    -------
    dict
        ``beta, ell, inliers (v,), rendered (v,), iterations, converged, reason, cond_ell,
        cond_beta``.
    """
    s = settings
    y = np.asarray(samples, dtype=float)
    v, t, k = basis.shape
    usable = (y > s.dark_level) & (y < s.saturation_level) & np.isfinite(y)
    if gauge is not None and np.linalg.norm(gauge) > 0:  # β = N γ spans {g·β = 0}
        q, _ = np.linalg.qr(np.column_stack([gauge, np.eye(k)]))
        null = q[:, 1:k]
    else:
        null = np.eye(k)
    noise = s.noise_share * float(np.median(y[usable])) if usable.any() else 1.0
    prec = s.prior_weight * noise**2 / np.asarray(sigma, float) ** 2  # in level² units
    prior = null.T @ (prec[:, None] * null)
    beta = np.zeros(k)
    inl = usable.copy()
    r_prev = None
    converged, reason, it = False, "", 0
    cond_ell = cond_beta = np.nan
    ell = np.zeros(t)
    flat = basis.reshape(v * t, k)  # b = b̄ + B β as one matrix product
    by_term = basis.transpose(1, 0, 2).reshape(t, v * k)  # (T, v k): A = (B δβ) ℓ as one GEMV
    prior_scale = np.linalg.norm(np.asarray(sigma, float))
    low = high = np.inf
    for it in range(1, s.max_iter + 1):
        b = mean_basis + (flat @ beta.astype(flat.dtype)).reshape(v, t)
        if inl.sum() < max(3 * t, 20):
            reason = f"only {int(inl.sum())} usable samples (need {max(3 * t, 20)})"
            break
        ell, *_, sv = np.linalg.lstsq(b[inl], y[inl], rcond=None)  # step 2: b ℓ = I
        cond_ell = float(sv[0] / sv[-1]) if sv[-1] > 0 else np.inf
        r = y - b @ ell  # step 3: δI
        res = float(np.sqrt(np.mean(r[inl] ** 2)))
        if r_prev is not None:
            change = abs(float(np.sqrt(np.mean(r_prev[inl] ** 2))) - res)
            if change <= s.xi_image * max(res, 1e-9):
                converged = True
                break
        if it <= s.reweight_iter:  # thresholds: cast shadows below, highlights above
            sd = max(_robust_sd(r[inl]), 1e-6)
            low, high = max(s.shadow_k * sd, s.floor), max(s.highlight_k * sd, s.floor)
            inl = usable & (r > -low) & (r < high) & (y >= s.shadow_ratio * (y - r))
        # δI = (B δβ) ℓ, solved with the prior and with ℓ re-fitted to the new basis (Wiberg):
        # the columns of A are taken orthogonal to b, so δβ does not redo what ℓ already did.
        a = (ell.astype(by_term.dtype) @ by_term).reshape(v, k)[inl]  # (v', k), model dtype
        q, _ = np.linalg.qr(b[inl])
        qa = (q.T.astype(a.dtype) @ a).astype(float)
        gram = (a.T @ a).astype(float) - qa.T @ qa
        lhs = null.T @ gram @ null + prior
        rhs = null.T @ (a.T @ r[inl].astype(a.dtype)).astype(float) - prior @ (null.T @ beta)
        cond_beta = float(np.linalg.cond(lhs))
        dbeta = null @ np.linalg.solve(lhs, rhs)
        beta = beta + dbeta  # step 4
        step = float(np.linalg.norm(dbeta) / prior_scale)
        r_prev = r
        if step < s.xi_beta:
            converged = True
            break
    else:
        reason = f"no convergence in {s.max_iter} iterations"
    b = mean_basis + (flat @ beta.astype(flat.dtype)).reshape(v, t)
    if inl.sum() > t:
        ell = np.linalg.lstsq(b[inl], y[inl], rcond=None)[0]
    return {
        "beta": beta, "ell": ell, "inliers": inl, "rendered": b @ ell, "iterations": it,
        "converged": converged and not reason, "reason": reason, "cond_ell": cond_ell,
        "cond_beta": cond_beta, "thresholds": (float(low), float(high)),
    }  # fmt: skip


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
        The settings it was prepared with (``n_alpha``, ``landmark_sigma``, ``min_cos`` matter).
    """

    pose: PoseShape
    screen: np.ndarray | None
    visible: np.ndarray | None
    shape: tuple[int, int]
    seconds: dict
    settings: FitSettings


def _pose_failed(pose: PoseShape) -> bool:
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
            np.asarray(landmarks, float), model, n_shape=s.n_alpha, landmark_sigma=s.landmark_sigma
        )
    seconds = {"pose": time.perf_counter() - t0}
    shape = tuple(int(x) for x in shape)
    if _pose_failed(pose):
        return Sampling(pose, None, None, shape, seconds, s)
    t0 = time.perf_counter()
    verts = model.shape(pose.alpha)
    screen = to_screen(verts, scale=pose.scale, rotation=pose.rotation, t2d=pose.t2d)
    ncam = vertex_normals(verts, model.triangles) @ pose.rotation.T
    vis = visible_vertices(screen, model.triangles, shape, normals=ncam)
    vis &= ncam[:, 2] >= s.min_cos
    seconds["sample"] = time.perf_counter() - t0
    return Sampling(pose, screen, vis, shape, seconds, s)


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


def _check_sampling(sampling: Sampling, shape, s: FitSettings) -> None:
    if sampling.shape != tuple(shape):
        raise ValueError(f"sampling: prepared for images of {sampling.shape}, got {tuple(shape)}")
    for k in ("n_alpha", "landmark_sigma", "min_cos"):
        if getattr(sampling.settings, k) != getattr(s, k):
            raise ValueError(f"sampling: prepared with another settings.{k}")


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
        Never raises on dark, saturated or flat images or bad landmark sets: ``converged`` is
        False and ``reason`` says why. Raises ValueError for settings the model cannot meet.
    """
    s = settings or FitSettings()
    if s.order > model.order:
        raise ValueError(f"settings.order: the model has SH order {model.order}, got {s.order}")
    kb_max = model.shb_basis.shape[1]
    if s.n_beta is not None and not 1 <= s.n_beta <= kb_max:
        raise ValueError(f"settings.n_beta: expected 1 to {kb_max}, got {s.n_beta}")
    timings: dict[str, float] = {}
    img = np.asarray(image, dtype=float)
    problem = _image_problem(img, s)
    if problem:
        return _failed(problem, model, s, None, timings)
    if sampling is None:
        sampling = prepare_sampling(landmarks, model, img.shape, settings=s, pose=pose)
        timings = dict(sampling.seconds)
    else:
        _check_sampling(sampling, img.shape, s)
        timings = {"pose": 0.0, "sample": 0.0}
    pose = sampling.pose
    if _pose_failed(pose):
        return _failed(f"pose: {pose.reason}", model, s, pose, timings)
    t0 = time.perf_counter()
    vals = bilinear_sample(img, sampling.screen[:, :2])
    vis = sampling.visible & np.isfinite(vals)
    timings["sample"] += time.perf_counter() - t0
    t0 = time.perf_counter()
    t = sh.n_terms(s.order)
    kb = kb_max if s.n_beta is None else s.n_beta
    d = sh.sh_rotation(pose.rotation, order=s.order)  # Y(R n) = D Y(n)
    idx = np.flatnonzero(vis)
    mt = model.n_terms
    b3 = model.shb_basis.reshape(model.n_vertices, mt, -1)
    mean_v = model.mean_shb[idx, :t].astype(float)
    basis_v = np.ascontiguousarray(b3[idx, :t, :kb])  # float32 models stay float32: half the bytes
    est = estimate_beta_ell(
        vals[idx],
        mean_v,
        basis_v,
        model.shb_sigma[:kb],
        settings=s,
        gauge=gauge_vector(model, kb) if s.gauge else None,
    )
    timings["solve"] = time.perf_counter() - t0
    n = model.n_vertices
    samples = np.full(n, np.nan)
    samples[idx] = vals[idx]
    inl = np.zeros(n, bool)
    inl[idx] = est["inliers"]
    rendered = np.full(n, np.nan)
    rendered[idx] = est["rendered"]
    r = samples[idx] - rendered[idx]
    ell_model = est["ell"]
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
        residual_rms=float(np.sqrt(np.mean(r[est["inliers"]] ** 2)))
        if est["inliers"].any()
        else np.nan,
        residual_rms_all=float(np.sqrt(np.mean(r**2))),
        used_share=float(est["inliers"].mean()),
        iterations=est["iterations"],
        converged=est["converged"],
        reason=est["reason"],
        cond_ell=est["cond_ell"],
        cond_beta=est["cond_beta"],
        thresholds=est["thresholds"],
        timings=timings,
        settings=s,
        pose=pose,
    )
