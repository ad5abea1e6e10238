"""Pose and shape from 2D landmarks: the scaled-orthographic fit of Sec. 3.1 (Eq. 4-5) of [1]_.

Model (Eq. 4, with the projection of :mod:`shbmm.geometry.camera`, image v pointing down)::

    x_i = f P R (s_mean_i + S_i alpha) + t2d,        P = [[1, 0, 0], [0, -1, 0]]

for the landmark vertices ``i``. The 3D translation ``t3d`` of Eq. 4 is not identifiable apart
from ``t2d`` under orthographic projection and is fixed at 0 (the model origin).

Estimate (MAP with the PCA prior ``alpha ~ N(0, diag(shape_sigma**2))``)::

    min  ||x - proj(s_mean + S alpha)||^2 / landmark_sigma^2 + ||alpha / shape_sigma||^2
    over f > 0, R in SO(3), t2d, alpha

Algorithm
---------
1. Pose of the mean shape by a linear affine-camera least-squares fit; the 2x3 affine part is
   projected to the nearest scaled rotation (SVD). A weak-perspective view of a shallow object
   has a mirror twin (the depth axis reflected through the image plane); both candidates are
   refined (Gauss-Newton on ``log f``, an axis-angle increment of ``R`` and ``t2d``) and the one
   with the lower residual is kept.
2. ``method='alternate'`` (the paper's scheme) alternates (a) that pose refinement with
   ``alpha`` fixed and (b) the regularised linear solve of Eq. 5 for ``alpha`` with the pose
   fixed. ``method='joint'`` (default) takes damped Gauss-Newton (Levenberg-Marquardt) steps on
   pose and ``alpha`` together, the ``alpha`` block of the Jacobian being ``f P R S_f`` of
   Eq. 5. Both minimise the same objective, but ``alpha`` is coupled with scale (face size) and
   rotation (depth against yaw), so alternation zig-zags: on the synthetic scene it needs
   hundreds of rounds to settle to 1e-9 where the joint solve takes about five steps.
   Either stops when the objective changes by less than ``tol`` (relative) in one iteration.

Identifiability
---------------
Only ``f`` times the face size is observed; the prior decides how much size goes into ``alpha``,
so ``scale`` is off by the subject's size relative to the mean. Depth trades against rotation out
of the image plane, so with an imperfect shape model the rotation is off by a degree or two even
for exact landmarks (``tests/fitting/test_pose.py`` states the measured figures).

References
----------
.. [1] L. Zhang, S. Wang, D. Samaras, "Face Synthesis and Recognition from a Single Image under
   Arbitrary Unknown Lighting using a Spherical Harmonic Basis Morphable Model", CVPR 2005.
.. [2] V. Blanz, T. Vetter, "Face recognition based on fitting a 3D morphable model",
   IEEE TPAMI 25(9), 2003. doi:10.1109/TPAMI.2003.1227983
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

from shbmm._util.validation import check_int
from shbmm.fitting.plausibility import consistency_problem, landmark_problem, pose_problem
from shbmm.geometry.camera import angles_from_rotation, to_screen

__all__ = ["MIN_LANDMARKS", "PoseShape", "fit_pose_shape", "rotation_error"]

MIN_LANDMARKS = 4
"""Fewest usable landmarks a fit accepts (the affine camera has 8 unknowns)."""

_P = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # camera frame -> image (v down)


@dataclass(frozen=True)
class PoseShape:
    """Result of :func:`fit_pose_shape`.

    Attributes
    ----------
    scale : float
        ``f``, pixels per millimetre (NaN when no pose could be fitted).
    rotation : (3, 3) ndarray
        ``R``, model to camera frame.
    t2d : (2,) ndarray
        Image position (u, v) of the model origin, pixels.
    alpha : (k,) ndarray
        Shape parameters (mm along the orthonormal basis columns), ``k = n_shape``.
    residual_rms : float
        Root mean square of the 2D landmark distance (pixels) over the landmarks used.
    n_used : int
        Landmarks used (finite rows).
    iterations : int
        Iterations of step 2 (joint steps or alternations) run.
    converged : bool
    reason : str
        Why the fit did not converge; '' when it did.
    cond : float
        2-norm condition number of the last regularised alpha system (NaN if none was solved).
    rotation_sd : float
        Posterior SD (degrees) of the rotation angle, ``sqrt(trace)`` of the rotation block of
        the inverse Gauss-Newton Hessian (Laplace approximation, ``alpha`` marginalised under
        its prior), at the *assumed* landmark SD (:attr:`landmark_sigma`, not the residual):
        how far landmarks of that accuracy and the shape prior pin the pose down. At 1 px it
        is about 1 degree frontally and 2-4 off-frontal on the synthetic scene (depth trades
        against yaw and pitch). Infinite when the Hessian is not positive definite.
    landmark_sigma : float
        The landmark SD (pixels) the fit weighed the data with: ``landmark_sigma`` as given, or
        scaled with the face's size when ``reference_scale`` was given (NaN if no fit ran).
    residuals : (L,) ndarray or None
        Distance (pixels) of each landmark row from the fitted shape's projection (NaN for
        unused rows), for the consistency test of
        :func:`shbmm.fitting.plausibility.consistency_problem`; None when no pose was fitted.
    """

    scale: float
    rotation: np.ndarray
    t2d: np.ndarray
    alpha: np.ndarray
    residual_rms: float
    n_used: int
    iterations: int
    converged: bool
    reason: str = ""
    cond: float = float("nan")
    rotation_sd: float = float("nan")
    landmark_sigma: float = float("nan")
    residuals: np.ndarray | None = field(default=None, repr=False)

    @property
    def angles(self) -> tuple[float, float, float]:
        """(yaw, pitch, roll) in degrees, conventions of :mod:`shbmm.geometry.camera`."""
        return angles_from_rotation(self.rotation)

    def screen(self, model) -> np.ndarray:
        """(n, 3) screen coordinates (u, v, z) of the fitted shape ``model.shape(alpha)``."""
        if not np.isfinite(self.scale):
            raise ValueError(f"fit has no pose to project with: {self.reason}")
        return to_screen(
            model.shape(self.alpha), scale=self.scale, rotation=self.rotation, t2d=self.t2d
        )


def rotation_error(R_fit: np.ndarray, R_true: np.ndarray) -> float:
    """Angle (degrees) of the rotation ``R_fit @ R_true.T``."""
    c = (np.trace(np.asarray(R_fit) @ np.asarray(R_true).T) - 1.0) / 2.0
    return float(np.rad2deg(np.arccos(np.clip(c, -1.0, 1.0))))


def _rodrigues(w: np.ndarray) -> np.ndarray:
    """(3, 3) rotation ``exp([w]x)`` of an axis-angle vector ``w`` (3,)."""
    theta = float(np.linalg.norm(w))
    k = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    if theta < 1e-12:
        return np.eye(3) + k
    return np.eye(3) + np.sin(theta) / theta * k + (1.0 - np.cos(theta)) / theta**2 * (k @ k)


def _affine_pose(x: np.ndarray, Y: np.ndarray):
    """Scaled-rotation candidates from the affine least-squares fit ``x ~ A Y + b``.

    Returns a list of ``(scale, R, t2d)`` (the SVD projection and its mirror twin).
    """
    yc, xc = Y - Y.mean(0), x - x.mean(0)
    a = np.linalg.lstsq(yc, xc, rcond=None)[0].T  # (2, 3)
    u, sv, vt = np.linalg.svd(np.diag([1.0, -1.0]) @ a)  # = f (r1; r2)
    scale = float(sv.mean())
    rows = u @ vt[:2]  # nearest pair of orthonormal rows (r1, r2)
    # Mirror twin: reflect the rows across the plane of the shape's two main directions.
    m = np.linalg.svd(yc, full_matrices=False)[2][-1]
    twin = rows - 2.0 * np.outer(rows @ m, m)
    out = []
    for r in (rows, twin):
        R = np.vstack([r, np.cross(r[0], r[1])])
        t = x.mean(0) - scale * (Y.mean(0) @ R.T) @ _P.T
        out.append((scale, R, t))
    return out


def _objective(x, Y, scale, R, t, alpha, prior, sig2):
    """(objective, residual (L, 2)) of the state; ``Y`` are the 3D landmark points (L, 3)."""
    r = x - (scale * (Y @ R.T) @ _P.T + t)
    return float(np.sum(r * r)) / sig2 + float(alpha**2 @ prior), r


def _alpha_system(scale, R, basis, prior, sig2):
    """Design ``A = f P R S_f`` (2L, k) of Eq. 5 and its regularised normal matrix (k, k)."""
    A = np.einsum("ij,ljk->lik", scale * _P @ R, basis).reshape(-1, basis.shape[2])
    return A, A.T @ A / sig2 + np.diag(prior)


def _normal_equations(x, Y, basis, prior, sig2, state, r):
    """Gauss-Newton ``(H, g)`` of the MAP objective over ``(log f, w, t2d[, alpha])``.

    ``Y`` (L, 3) are the current 3D landmark points, ``r`` (L, 2) the residual; ``basis`` None
    leaves ``alpha`` out. Rotations are increments ``exp([w]x) R``.
    """
    scale, R, _, alpha = state
    n, k = len(x), 0 if basis is None else basis.shape[2]
    Z = Y @ R.T  # (L, 3) camera frame
    j = np.zeros((n, 2, 6 + k))
    j[:, :, 0] = scale * Z[:, :2] * [1.0, -1.0]  # d/d log f
    # d/dw of P exp([w]x) Z at w = 0 is P (-[Z]x): u row (0, Z2, -Z1), v row (Z2, 0, -Z0).
    j[:, 0, 2], j[:, 0, 3] = scale * Z[:, 2], -scale * Z[:, 1]
    j[:, 1, 1], j[:, 1, 3] = scale * Z[:, 2], -scale * Z[:, 0]
    j[:, 0, 4] = j[:, 1, 5] = 1.0
    if k:
        j[:, :, 6:] = np.einsum("ij,ljk->lik", scale * _P @ R, basis)  # Eq. 5
    j = j.reshape(-1, 6 + k)
    H = j.T @ j / sig2
    g = j.T @ r.ravel() / sig2
    if k:
        H[6:, 6:] += np.diag(prior)
        g[6:] -= prior * alpha
    return H, g


def _levenberg_marquardt(x, mean, basis, prior, sig2, state, *, free_alpha, n_iter, tol):
    """Minimise the MAP objective over ``(log f, R, t2d)`` and, if ``free_alpha``, ``alpha``.

    ``state`` is ``(scale, R, t, alpha)``; rotations are updated as ``exp([w]x) R``. Returns
    ``(state, objective, iterations, converged)``.
    """
    scale, R, t, alpha = state
    k = basis.shape[2] if free_alpha else 0
    Y = mean + basis @ alpha
    obj, r = _objective(x, Y, scale, R, t, alpha, prior, sig2)
    lam = 1e-6
    for it in range(1, n_iter + 1):
        H, g = _normal_equations(x, Y, basis if k else None, prior, sig2, (scale, R, t, alpha), r)
        while True:  # raise the damping until the step lowers the objective
            d = np.linalg.solve(H + lam * np.diag(np.diag(H) + 1e-12), g)
            s2, R2, t2 = scale * np.exp(d[0]), _rodrigues(d[1:4]) @ R, t + d[4:6]
            a2 = alpha + d[6:] if k else alpha
            Y2 = mean + basis @ a2 if k else Y
            obj2, r2 = _objective(x, Y2, s2, R2, t2, a2, prior, sig2)
            if obj2 <= obj or lam > 1e8:
                break
            lam *= 10.0
        if obj2 > obj:
            return (scale, R, t, alpha), obj, it, True  # no descent left: stationary
        change = (obj - obj2) / max(obj, 1e-300)
        u, _, vt = np.linalg.svd(R2)  # keep R proper despite round-off
        scale, R, t, alpha, Y, obj, r = s2, u @ vt, t2, a2, Y2, obj2, r2
        lam = max(lam / 10.0, 1e-9)
        if change < tol or obj < 1e-24:
            return (scale, R, t, alpha), obj, it, True
    return (scale, R, t, alpha), obj, n_iter, False


def _as_float(value, name) -> np.ndarray:
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected numbers, got {value!r}") from None


def _checked_args(
    landmarks,
    model,
    landmark_vertices,
    n_shape,
    landmark_sigma,
    max_iter,
    tol,
    method,
    reference_scale=None,
):
    """Validated arguments of :func:`fit_pose_shape`: ``(x_all, idx, ks, sigma_l, max_iter)``."""
    x_all = _as_float(landmarks, "landmarks")
    if x_all.ndim != 2 or x_all.shape[1] != 2:
        raise ValueError(f"landmarks: expected shape (L, 2), got {x_all.shape}")
    n_vert = len(model.mean_shape)
    ks_all = model.shape_basis.shape[1]
    if landmark_vertices is None:
        idx = np.asarray(model.mesh.landmark_vertices)
    else:
        idx = np.asarray(landmark_vertices)
        if idx.ndim != 1 or not np.issubdtype(idx.dtype, np.integer):
            raise ValueError(f"landmark_vertices: expected a 1-D integer array, got {idx!r}")
        if idx.size and (idx.min() < 0 or idx.max() >= n_vert):
            raise ValueError(f"landmark_vertices: expected indices in [0, {n_vert - 1}]")
    if len(idx) != len(x_all):
        raise ValueError(
            f"landmark_vertices: expected one vertex per landmark row ({len(x_all)}), "
            f"got {len(idx)}"
        )
    ks = ks_all if n_shape is None else check_int(None, "n_shape", n_shape, low=0, high=ks_all)
    sigma_l = _as_float(landmark_sigma, "landmark_sigma")
    if sigma_l.ndim or not np.isfinite(sigma_l) or sigma_l <= 0:
        raise ValueError(f"landmark_sigma: expected a positive number, got {landmark_sigma!r}")
    sigma_l = float(sigma_l)
    max_iter = check_int(None, "max_iter", max_iter, low=1)
    if reference_scale is not None:
        ref = _as_float(reference_scale, "reference_scale")
        if ref.ndim or not np.isfinite(ref) or ref <= 0:
            raise ValueError(
                f"reference_scale: expected a positive number or None, got {reference_scale!r}"
            )
    if method not in ("joint", "alternate"):
        raise ValueError(f"method: expected 'joint' or 'alternate', got {method!r}")
    if _as_float(tol, "tol").ndim or not np.isfinite(tol) or tol < 0:
        raise ValueError(f"tol: expected a non-negative number, got {tol!r}")

    return x_all, idx, ks, sigma_l, max_iter


def _alternate(x, mean, basis, prior, sig2, state, obj, *, n_iter, tol):
    """The paper's alternation of step 2: (b) α with the pose fixed, (a) the pose with α fixed.

    Returns ``(state, objective, iterations, converged)``.
    """
    ks = basis.shape[2]
    alpha = state[3]
    converged = False
    for it in range(1, n_iter + 1):  # noqa: B007 (the count is reported)
        scale, R, t, _ = state
        if ks:  # (b) alpha with the pose fixed: regularised normal equations of Eq. 5
            A, H = _alpha_system(scale, R, basis, prior, sig2)
            b = (x - (scale * (mean @ R.T) @ _P.T + t)).ravel()
            alpha = np.linalg.solve(H, A.T @ b / sig2)
        pose = (scale, R, t, alpha)  # (a) pose with alpha fixed
        state, new, *_ = _levenberg_marquardt(
            x, mean, basis, prior, sig2, pose, free_alpha=False, n_iter=10, tol=1e-12
        )
        change, obj = abs(obj - new) / max(obj, 1e-300), new
        if change < tol or obj < 1e-24:
            converged = True
            break
    return state, obj, it, converged


def _rotation_sd(H: np.ndarray) -> float:
    """Posterior SD (degrees) of the rotation from the Gauss-Newton Hessian over (scale,
    rotation, translation, α): the square root of the trace of the rotation block of its inverse
    (α marginalised under its prior); ``inf`` when the pose is not determined."""
    try:
        c = scipy.linalg.cho_factor(H)
        cov = scipy.linalg.cho_solve(c, np.eye(len(H))[:, 1:4])[1:4]
        tr = float(np.trace(cov))
        return float(np.rad2deg(np.sqrt(tr))) if np.isfinite(tr) and tr > 0 else float("inf")
    except np.linalg.LinAlgError:  # not positive definite: the pose is not determined
        return float("inf")


def fit_pose_shape(
    landmarks: np.ndarray,
    model,
    *,
    landmark_vertices: np.ndarray | None = None,
    n_shape: int | None = None,
    landmark_sigma: float = 1.0,
    max_iter: int = 20,
    tol: float = 1e-4,
    method: str = "joint",
    reference_scale: float | None = None,
) -> PoseShape:
    """Fit scale, rotation, 2D translation and shape parameters to image landmarks (Eq. 4-5).

    Parameters
    ----------
    landmarks : (L, 2) array_like
        Image (u, v) of each landmark in pixels, in the order of ``landmark_vertices``; rows with
        a NaN (missing or hidden landmarks) are dropped.
    model : SHBMM
        Shape model: ``mean_shape`` (n, 3), ``shape_basis`` (3n, ks), ``shape_sigma`` (ks,).
    landmark_vertices : (L,) array_like of int, optional
        Model vertex of each landmark row; default ``model.mesh.landmark_vertices`` (the
        order of ``model.mesh.landmark_names``).
    n_shape : int, optional
        Shape components to fit, 0 to ``ks`` (default all; 0 fits the pose of the mean shape).
    landmark_sigma : float
        Standard deviation (pixels) of the landmark error per coordinate; weighs the data
        term against the PCA prior.
    max_iter : int
        Most iterations of step 2 (joint steps or alternations).
    tol : float
        Stop when the objective changes by less than this fraction.
    method : {'joint', 'alternate'}
        Joint damped Gauss-Newton, or the paper's alternation of pose and ``alpha``.
    reference_scale : float, optional
        Scale (px/mm) at which ``landmark_sigma`` is in pixels; the SD used is
        ``landmark_sigma * f0 / reference_scale``, ``f0`` the scale of the mean shape's pose
        (step 1). Landmark errors grow with the face's size in pixels, so a fixed pixel SD
        would trust the landmarks of a large face more against the shape prior: with it the
        fit is the same at every resolution (landmarks scaled, same pose and ``alpha``).
        None: ``landmark_sigma`` is in image pixels whatever the face's size.

    Returns
    -------
    PoseShape
        With ``converged=False`` and a ``reason`` (and NaN pose when none could be fitted) for
        data that cannot be fitted: fewer than :data:`MIN_LANDMARKS` usable landmarks, model
        vertices on a line, or image landmarks that are no face's (coincident, piled on one
        position, collinear, coordinates beyond ±1e6 px:
        :func:`shbmm.fitting.plausibility.landmark_problem`). A pose outside the plausible
        ranges (:func:`shbmm.fitting.plausibility.pose_problem`: ``|yaw|`` <= 95°,
        ``|pitch|`` <= 60°, ``|roll|`` <= 60°, positive scale) is returned as fitted with
        ``converged=False`` and a reason starting ``implausible``; landmarks the fitted face
        does not reproduce (a gross outlier or a median residual beyond the thresholds of
        :func:`shbmm.fitting.plausibility.consistency_problem`) likewise, the reason starting
        ``inconsistent``.

    Raises
    ------
    ValueError
        For arguments of the wrong shape, type or range; the message names the argument.

    Notes
    -----
    Objective and algorithm: module docstring. An iteration costs ``O(L ks^2 + ks^3)``.

    Examples
    --------
    >>> from shbmm.geometry.camera import Camera
    >>> from shbmm.model import build_model
    >>> model = build_model(8, resolution=31)
    >>> camera = Camera(yaw=30)
    >>> truth = camera.screen(model.mean_shape)[model.mesh.landmark_vertices, :2]
    >>> fit = fit_pose_shape(truth, model)
    >>> fit.converged, round(fit.angles[0], 6), round(fit.scale, 6)
    (True, 30.0, 0.58)
    """
    x_all, idx, ks, sigma_l, max_iter = _checked_args(
        landmarks,
        model,
        landmark_vertices,
        n_shape,
        landmark_sigma,
        max_iter,
        tol,
        method,
        reference_scale,
    )
    used = np.isfinite(x_all).all(1)
    n_used = int(used.sum())
    x, vid = x_all[used], idx[used]

    def failure(reason):
        nan = float("nan")
        rot, t = np.full((3, 3), nan), np.full(2, nan)
        return PoseShape(nan, rot, t, np.zeros(ks), nan, n_used, 0, False, reason)

    if n_used < MIN_LANDMARKS:
        return failure(f"{n_used} usable landmarks, need at least {MIN_LANDMARKS}")
    mean = np.asarray(model.mean_shape, dtype=float)[vid]  # (L, 3)
    rows = (3 * vid[:, None] + np.arange(3)).ravel()
    basis = np.asarray(model.shape_basis[rows, :ks], dtype=float).reshape(len(vid), 3, ks)
    prior = 1.0 / np.asarray(model.shape_sigma[:ks], dtype=float) ** 2
    if np.linalg.matrix_rank(mean - mean.mean(0), tol=1e-6 * np.abs(mean).max()) < 2:
        return failure("the landmarks' model vertices lie on a line")
    problem = landmark_problem(x)  # coincident, piled up, collinear (shbmm.fitting.plausibility)
    if problem:
        return failure(problem)

    # 1. Pose of the mean shape; keep the better of the mirror twins.
    alpha = np.zeros(ks)
    sig2 = sigma_l**2
    fits = [
        _levenberg_marquardt(
            x, mean, basis, prior, sig2, (f, R, t, alpha), free_alpha=False, n_iter=50, tol=1e-12
        )
        for f, R, t in _affine_pose(x, mean)
    ]
    state, obj = min(fits, key=lambda c: c[1])[:2]
    if reference_scale is not None and np.isfinite(state[0]) and state[0] > 0:
        # the SD in pixels grows with the face (objective of step 1 is only rescaled by it)
        sigma_l *= float(state[0]) / float(reference_scale)
        obj *= sig2 / sigma_l**2
        sig2 = sigma_l**2
    # 2. Pose and shape.
    if method == "joint":
        state, obj, it, converged = _levenberg_marquardt(
            x, mean, basis, prior, sig2, state, free_alpha=True, n_iter=max_iter, tol=tol
        )
    else:
        state, obj, it, converged = _alternate(
            x, mean, basis, prior, sig2, state, obj, n_iter=max_iter, tol=tol
        )
    scale, R, t, alpha = state
    _, r = _objective(x, mean + basis @ alpha, scale, R, t, alpha, prior, sig2)
    cond = float(np.linalg.cond(_alpha_system(scale, R, basis, prior, sig2)[1])) if ks else np.nan
    rms = float(np.sqrt(np.sum(r * r) / n_used))
    if not (np.isfinite([scale, rms]).all() and np.isfinite(R).all() and np.isfinite(alpha).all()):
        return failure("the pose fit gave non-finite values")
    late = "" if converged else f"max_iter={max_iter} reached before the objective settled"
    dist = np.full(len(x_all), np.nan)
    dist[used] = np.sqrt(np.sum(r * r, axis=1))
    # e.g. pitch beyond 60°: not a view of a face; a landmark far off any face the model makes
    reason = pose_problem(scale, R) or consistency_problem(x_all, dist) or late
    converged = converged and not reason
    H, _ = _normal_equations(x, mean + basis @ alpha, basis, prior, sig2, state, r)
    sd = _rotation_sd(H)
    return PoseShape(
        float(scale), R, t, alpha, rms, n_used, it, converged, reason, cond, sd, sigma_l, dist
    )
