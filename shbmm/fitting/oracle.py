"""Oracle fits: the image fit given one or more stages' truth (oracle substitution).

An error budget asks what each stage of the fit costs: fit once as usual, once with one stage
replaced by the truth of a synthetic render, and compare. The stages a fit can be given
(:class:`Oracles`):

``pose``
    The true scale, rotation and image position of the model origin (the render's camera);
    α is then the MAP solve of Eq. 5 with the pose held (linear in α).
``alpha``
    The true shape projected onto the model's shape basis, ``α = Sᵀ (s − s̄)`` (orthonormal
    columns); the pose is then fitted to the landmarks with that shape held
    (:func:`shbmm.fitting.pose.fit_pose_shape` of the projected shape, ``n_shape = 0``).
``ell``
    The true order-2 lighting in the camera frame (the render's ``ell``, the SH projection of
    its lights, gain included). β is the closed-form MAP solve of ``(b̄ + Bβ) ℓ = I`` with ℓ
    held, with the fit's shadow / highlight thresholds re-applied ``reweight_iter`` times; the
    gauge constraint is dropped, ℓ's scale being known (so β also holds the face's overall
    albedo, which the lighting-scale ambiguity otherwise hides). The fit returns exactly the
    given ℓ.
``ell_visible``
    ℓ as the fit would find it if it knew the identity: the robust least-squares fit of the
    subject's own harmonic images to the image on the visible samples (the fit's thresholds),
    the best order-2 ℓ for this image rather than the SH projection of the lights over the
    whole sphere; β and the de-lit image as for ``ell`` (the model's span, ℓ held). Separates
    "the true ℓ is not the order-2 ℓ of the visible face" from "ℓ is known".
``ell_gauge``
    With ``ell`` or ``ell_visible``: the given ℓ in the fit's gauge, scaled by the subject's
    mean albedo over the model's (the mean ``b00`` of its own harmonic images over the model's
    mean's), and β solved with the gauge constraint (:func:`shbmm.fitting.solver.gauge_vector`),
    as the plain fit does: β then holds no overall albedo, which the fitted ℓ absorbs.
``own_basis``
    The subject's own harmonic images ``albedo · Y(n)`` (model frame) instead of the model's
    span ``b̄ + Bβ``: ℓ is the robust least-squares fit on them (same thresholds), the
    rendering and so the de-lit image (Eq. 13) use them, and β is the MAP fit of the model's
    span with that ℓ held (as for ``ell``). What it removes is the identity outside the model's
    span: its effect on ℓ, the inliers and the de-lit values.

The landmarks the synthetic scene hands the fit are exact (the projections of the face's
landmark vertices); noisy ones are a render option, ``RenderOptions.landmark_noise``
(:func:`shbmm.data.synthetic.detected_landmarks`), used by the budget's landmark row.

With no oracle on, :func:`fit_images_oracle` is :func:`shbmm.fitting.fit.fit_images` (the same
call); with only ``pose``/``alpha`` it is ``fit_images`` on the oracle's sampling.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from shbmm._util.validation import check_bool, check_fields, fail
from shbmm.fitting.fit import Fit, assemble_fit, checked_settings, fit_images
from shbmm.fitting.pose import PoseShape, fit_pose_shape
from shbmm.fitting.sampling import prepare_sampling
from shbmm.fitting.settings import FitSettings
from shbmm.fitting.solver import gauge_vector, null_space_basis, robust_sd
from shbmm.geometry import sh
from shbmm.model import SHBMM

__all__ = [
    "Oracles",
    "Truth",
    "beta_given_ell",
    "ell_given_basis",
    "fit_images_oracle",
    "true_alpha",
]


@dataclass(frozen=True)
class Oracles:
    """Which stages of the fit are given the truth (module docstring); all off by default.

    Parameters
    ----------
    pose, alpha, ell, own_basis : bool

    Raises
    ------
    ValueError
        ``<field>: <problem>`` for a switch that is not true/false.
    """

    pose: bool = False
    alpha: bool = False
    ell: bool = False
    own_basis: bool = False
    ell_visible: bool = False
    ell_gauge: bool = False

    def __post_init__(self):
        """Check every field (ValueError ``<field>: <problem>``), and the ℓ oracles' one rule:
        one source of ℓ (``ell_visible`` fits its own), a gauge only for a given ℓ."""
        names = ("pose", "alpha", "ell", "own_basis", "ell_visible", "ell_gauge")
        check_fields(self, dict.fromkeys(names, check_bool))
        if self.ell_visible and (self.ell or self.own_basis):
            fail(None, "ell_visible", "expected it without ell and own_basis (one source of ℓ)")
        if self.ell_gauge and not (self.ell or self.ell_visible):
            fail(None, "ell_gauge", "expected ell or ell_visible with it (the ℓ it scales)")

    @property
    def active(self) -> bool:
        """Any field differs from the default (a fit that is not the plain one)."""
        return self != Oracles()

    def document(self) -> dict:
        """The fields that differ from the default (for cache keys and provenance)."""
        base = Oracles()
        return {
            f.name: getattr(self, f.name)
            for f in dataclasses.fields(self)
            if getattr(self, f.name) != getattr(base, f.name)
        }


@dataclass(frozen=True)
class Truth:
    """What a synthetic render knows of one face in one pose, and of each image's light.

    Attributes
    ----------
    scale : float
        Pixels per mm.
    rotation : (3, 3) ndarray
        Model to camera frame.
    t2d : (2,) ndarray
        Image (u, v) of the model origin.
    vertices : (n, 3) ndarray
        The face's vertices (model frame, mm), in the model's vertex order.
    basis : (n, T) ndarray
        Its harmonic images ``albedo · Y(n)`` in the model frame.
    ells : (m, 9) ndarray
        Each image's order-2 lighting, camera frame.
    """

    scale: float
    rotation: np.ndarray
    t2d: np.ndarray
    vertices: np.ndarray
    basis: np.ndarray
    ells: np.ndarray


def true_alpha(vertices: np.ndarray, model: SHBMM, n_alpha: int | None = None) -> np.ndarray:
    """The shape ``vertices`` (n, 3) projected onto the model's shape basis: (ks,) α =
    ``Sᵀ (s − s̄)`` over the first ``n_alpha`` (default all) orthonormal columns."""
    k = model.shape_basis.shape[1] if n_alpha is None else n_alpha
    d = (np.asarray(vertices, float) - model.mean_shape).ravel()
    return np.asarray(model.shape_basis[:, :k], float).T @ d


def _alpha_given_pose(landmarks, model: SHBMM, truth: Truth, s: FitSettings) -> PoseShape:
    """The MAP α of Eq. 5 with the true pose held: linear least squares with the PCA prior."""
    lm = np.asarray(landmarks, float)
    used = np.isfinite(lm).all(1)
    vid = np.asarray(model.mesh.landmark_vertices)[used]
    k = model.shape_basis.shape[1] if s.n_alpha is None else s.n_alpha
    proj = truth.scale * np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]) @ truth.rotation  # (2, 3)
    rows = (3 * vid[:, None] + np.arange(3)).ravel()
    basis = np.asarray(model.shape_basis[rows, :k], float).reshape(len(vid), 3, k)
    jac = np.einsum("ij,ljk->lik", proj, basis).reshape(-1, k)  # (2L, k)
    r = (lm[used] - model.mean_shape[vid] @ proj.T - truth.t2d).ravel()
    prior = s.sigma_px(truth.scale) ** 2 / np.asarray(model.shape_sigma[:k], float) ** 2
    alpha = np.linalg.solve(jac.T @ jac + np.diag(prior), jac.T @ r)
    res = r - jac @ alpha
    rms = float(np.sqrt(np.sum(res**2) / max(len(vid), 1)))
    return PoseShape(
        truth.scale, truth.rotation, truth.t2d, alpha, rms, len(vid), 0, True, rotation_sd=0.0
    )


def _oracle_pose(landmarks, model: SHBMM, truth: Truth, o: Oracles, s: FitSettings):
    """The pose and shape of the sampling: None (fitted as usual) unless ``pose``/``alpha``."""
    if o.pose and o.alpha:
        alpha = true_alpha(truth.vertices, model, s.n_alpha)
        n_used = int(np.isfinite(landmarks).all(1).sum())
        return PoseShape(
            truth.scale, truth.rotation, truth.t2d, alpha, 0.0, n_used, 0, True, rotation_sd=0.0
        )
    if o.pose:
        return _alpha_given_pose(landmarks, model, truth, s)
    if o.alpha:
        alpha = true_alpha(truth.vertices, model, s.n_alpha)
        held = dataclasses.replace(model, mean_shape=model.shape(alpha))
        pose = fit_pose_shape(
            np.asarray(landmarks, float),
            held,
            n_shape=0,
            landmark_sigma=s.landmark_sigma,
            reference_scale=s.landmark_reference_scale,
        )
        return dataclasses.replace(pose, alpha=alpha)
    return None


def _thresholds(y, rendered, usable, inl, s: FitSettings):
    """The fit's shadow / highlight test (:mod:`shbmm.fitting.batch`): new inliers, (low, high)."""
    r = y - rendered
    sd = max(robust_sd(r[inl]), 1e-6)
    low, high = max(s.shadow_k * sd, s.floor), max(s.highlight_k * sd, s.floor)
    lit = y >= s.shadow_ratio * rendered
    return usable & (r > -low) & (r < high) & lit, (float(low), float(high))


def _usable(y: np.ndarray, s: FitSettings) -> np.ndarray:
    return (y > s.dark_level) & (y < s.saturation_level) & np.isfinite(y)


def beta_given_ell(
    samples,
    mean_basis,
    basis,
    sigma,
    ell_model,
    *,
    settings: FitSettings | None = None,
    inliers=None,
    lit: np.ndarray | None = None,
    gauge: np.ndarray | None = None,
) -> dict:
    """The MAP β of ``(b̄ + Bβ) ℓ = I`` with ℓ held (no gauge by default: ℓ fixes the scale).

    Parameters
    ----------
    samples : (v,) ndarray
        Image values at the sampled vertices (NaN where unusable).
    mean_basis, basis : (v, T), (v, T, k) ndarray
        ``b̄`` and ``B`` there.
    sigma : (k,) ndarray
        Prior SDs of β.
    ell_model : (T,) ndarray
        The lighting, model frame.
    settings : FitSettings, optional
        ``noise_share, prior_weight`` (the prior's weight, as in the fit) and the thresholds.
    inliers : (v,) bool, optional
        Hold this sample set (else the thresholds are re-applied ``reweight_iter`` times).
    lit : (v, k) ndarray, optional
        ``Σ_t ℓ_t B_t`` if already computed (then ``basis`` may be None).
    gauge : (k,) ndarray, optional
        Hold ``gauge·β = 0`` (:func:`shbmm.fitting.solver.gauge_vector`), as the plain fit does.

    Returns
    -------
    dict
        The keys of :func:`shbmm.fitting.solver.estimate_beta_ell`: ``beta, ell, inliers,
        rendered, iterations, converged, reason, cond_ell, cond_beta, thresholds``.
    """
    s = settings or FitSettings()
    y = np.asarray(samples, float)
    ell = np.asarray(ell_model, float)
    usable = _usable(y, s)
    y0 = np.where(np.isfinite(y), y, 0.0)
    a = np.tensordot(np.asarray(basis, float), ell, axes=(1, 0)) if lit is None else lit  # (v, k)
    r0 = y0 - np.asarray(mean_basis, float) @ ell
    noise = s.noise_share * float(np.median(y[usable])) if usable.any() else 1.0
    prec = s.prior_weight * noise**2 / np.asarray(sigma, float) ** 2
    inl = usable.copy() if inliers is None else np.asarray(inliers, bool) & usable
    null = null_space_basis(gauge, a.shape[1])  # (k, k'): β = N γ
    prior = null.T @ (prec[:, None] * null)
    thresholds, it, lhs = (np.inf, np.inf), 0, prior
    beta = np.zeros(a.shape[1])
    for it in range(1, (0 if inliers is not None else s.reweight_iter) + 2):
        ai = a[inl] @ null
        lhs = ai.T @ ai + prior
        beta = null @ np.linalg.solve(lhs, ai.T @ r0[inl])
        rendered = y0 - r0 + a @ beta
        if inliers is not None or it > s.reweight_iter:
            break
        new, thresholds = _thresholds(y0, rendered, usable, inl, s)
        if np.array_equal(new, inl):
            break
        inl = new
    rendered = y0 - r0 + a @ beta
    return {
        "beta": beta,
        "ell": ell,
        "inliers": inl,
        "rendered": rendered,
        "iterations": it,
        "converged": bool(np.isfinite(beta).all()),
        "reason": "",
        "cond_ell": np.nan,
        "cond_beta": float(np.linalg.cond(lhs)),
        "thresholds": thresholds,
    }


def ell_given_basis(samples, basis, *, settings: FitSettings | None = None, ell=None) -> dict:
    """ℓ (T,) by least squares on a known per-vertex basis ``b`` (v, T), with the fit's shadow /
    highlight thresholds re-applied ``reweight_iter`` times (``ell`` given: held, only the
    thresholds are applied).

    Returns
    -------
    dict
        ``ell, inliers (v,), rendered (v,), thresholds, cond_ell, iterations``.
    """
    s = settings or FitSettings()
    y = np.asarray(samples, float)
    b = np.asarray(basis, float)
    usable = _usable(y, s)
    y0 = np.where(np.isfinite(y), y, 0.0)
    inl, thresholds, it = usable.copy(), (np.inf, np.inf), 0
    held = ell is not None
    ell = np.asarray(ell, float) if held else np.zeros(b.shape[1])
    for it in range(1, s.reweight_iter + 2):
        if not held:
            ell = np.linalg.lstsq(b[inl], y0[inl], rcond=None)[0]
        if it > s.reweight_iter:
            break
        new, thresholds = _thresholds(y0, b @ ell, usable, inl, s)
        if np.array_equal(new, inl):
            break
        inl = new
    return {
        "ell": ell,
        "inliers": inl,
        "rendered": b @ ell,
        "thresholds": thresholds,
        "cond_ell": float(np.linalg.cond(b[inl])),
        "iterations": it,
    }


def fit_images_oracle(
    images,
    landmarks: np.ndarray,
    model: SHBMM,
    truth: Truth,
    *,
    oracles: Oracles,
    settings: FitSettings | None = None,
) -> list[Fit]:
    """:func:`shbmm.fitting.fit.fit_images` with the stages ``oracles`` names given the truth.

    Parameters
    ----------
    images : sequence of (H, W) array_like
        The lightings of one face in one pose.
    landmarks : (L, 2) array_like
        Shared by every image (``landmark_noise`` is the caller's to add).
    model : SHBMM
    truth : Truth
        Of this face and pose; ``truth.ells`` one row per image.
    oracles : Oracles
    settings : FitSettings, optional

    Returns
    -------
    list of Fit
        One per image. With ``ell`` each fit's ``ell`` is the given one, exactly; with
        ``own_basis`` its ``rendered`` and ``inliers`` are the own basis's. A fit the plain
        fit could not pose or sample stays failed as it was.
    """
    s = checked_settings(settings, model)
    lm = np.asarray(landmarks, float)
    pose = _oracle_pose(lm, model, truth, oracles, s)
    sampling = None
    if pose is not None and len(images):
        sampling = prepare_sampling(lm, model, np.shape(images[0]), settings=s, pose=pose)
    fits = fit_images(images, lm, model, settings=s, sampling=sampling)
    if not (oracles.ell or oracles.own_basis or oracles.ell_visible):
        return fits
    t = sh.n_terms(s.order)
    kb = model.shb_basis.shape[1] if s.n_beta is None else s.n_beta
    b3 = model.shb_basis.reshape(model.n_vertices, model.n_terms, -1)
    gauge, albedo = None, 1.0
    if oracles.ell_gauge:  # the fit's gauge: ℓ holds the face's albedo over the model's mean
        gauge = gauge_vector(model, kb)
        albedo = float(np.mean(truth.basis[:, 0]) / np.mean(model.mean_shb[:, 0]))
    out, shared = [], {}
    for i, fit in enumerate(fits):
        if not fit.visible.any() or fit.pose is None:
            out.append(fit)
            continue
        idx = np.flatnonzero(fit.visible)
        if idx.tobytes() not in shared:  # the batch's images share it: index the basis once
            bt = np.ascontiguousarray(b3[idx, :t, :kb].transpose(0, 2, 1))  # (v, k, T)
            shared = {idx.tobytes(): (bt, model.mean_shb[idx, :t].astype(float))}
        bt, mean = shared[idx.tobytes()]
        vals = fit.samples[idx]
        d = sh.sh_rotation(fit.rotation, order=s.order)
        given = d.T @ truth.ells[i, :t] if oracles.ell else None
        inl = None
        if oracles.own_basis or oracles.ell_visible:
            own = ell_given_basis(vals, truth.basis[idx, :t], settings=s, ell=given)
            given = own["ell"]
            inl = own["inliers"] if oracles.own_basis else None
        given = given * albedo
        lit = (bt @ given.astype(bt.dtype)).astype(float)  # (v, k): Σ_t ℓ_t B_t
        est = beta_given_ell(
            vals,
            mean,
            None,
            model.shb_sigma[:kb],
            given,
            settings=s,
            inliers=inl,
            lit=lit,
            gauge=gauge,
        )
        if oracles.own_basis:
            est |= {k: own[k] for k in ("rendered", "thresholds", "cond_ell")}
        new = assemble_fit(fit.pose, fit.visible, fit.samples, idx, est, model, s, fit.timings)
        if oracles.ell and not oracles.ell_gauge:
            new = dataclasses.replace(new, ell=np.array(truth.ells[i, :t], float))
        out.append(new)
    return out
