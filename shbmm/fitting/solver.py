"""The β/ℓ estimation of one image's samples (Zhang, Wang & Samaras 2005, Sec. 3.2, Eq. 7).

The paper's alternation: β₀ = 0; ℓ by least squares from ``b(β) ℓ = I``; the residual δI;
δβ from ``(B δβ) ℓ = δI`` with the MAP prior of β (its PCA variances) and the gauge constraint
that fixes the global albedo/light scale; repeat until the residual or β stops changing.
Shadowed and highlighted samples are excluded by robust thresholds on the residual.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from shbmm.fitting.settings import FitSettings

if TYPE_CHECKING:
    from shbmm.model import SHBMM

__all__ = ["estimate_beta_ell", "gauge_vector"]


def gauge_vector(model: SHBMM, n_beta: int | None = None) -> np.ndarray:
    """(kb,) vector g with ``g·β`` = change of the mean reconstructed albedo ``√(4π) b00``."""
    k = model.shb_basis.shape[1] if n_beta is None else n_beta
    t = model.n_terms
    b00 = model.shb_basis[0::t, :k]  # rows of the b00 term of every vertex
    return np.sqrt(4 * np.pi) * b00.mean(0).astype(float)


def fast_median(a: np.ndarray) -> float:
    """``numpy.median`` of a 1-D float array, the same number, from one partition at the
    middle when ``a`` is finite (``numpy.median`` partitions at both middle elements and at
    the maximum, to find NaN); ``numpy.nanmedian``'s when not. NaN for an empty array."""
    n, h = len(a), len(a) // 2
    if not n or not np.isfinite(a).all():
        return float(np.nanmedian(a)) if n else np.nan
    p = np.partition(a, h)  # p[h] is the h-th smallest, p[:h] the ones below it
    return float(p[h] if n % 2 else (p[:h].max() + p[h]) / 2)  # as numpy.mean of the two


def robust_sd(r: np.ndarray) -> float:
    return float(1.4826 * fast_median(np.abs(r - fast_median(r)))) if len(r) else 0.0


def estimate_beta_ell(
    samples: np.ndarray,
    mean_basis: np.ndarray,
    basis: np.ndarray,
    sigma: np.ndarray,
    *,
    settings: FitSettings | None = None,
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
    s = settings or FitSettings()
    y = np.asarray(samples, dtype=float)
    v, t, k = basis.shape
    usable = (y > s.dark_level) & (y < s.saturation_level) & np.isfinite(y)
    null = null_space_basis(gauge, k)
    noise = s.noise_share * fast_median(y[usable]) if usable.any() else 1.0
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
            sd = max(robust_sd(r[inl]), 1e-6)
            low, high = max(s.shadow_k * sd, s.floor), max(s.highlight_k * sd, s.floor)
            inl = usable & (r > -low) & (r < high) & (y >= s.shadow_ratio * (y - r))
        a = (ell.astype(by_term.dtype) @ by_term).reshape(v, k)[inl]  # (v', k), model dtype
        dbeta, cond_beta = _beta_step(a, b[inl], r[inl], null, prior, beta)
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
        "beta": beta,
        "ell": ell,
        "inliers": inl,
        "rendered": b @ ell,
        "iterations": it,
        "converged": converged and not reason,
        "reason": reason,
        "cond_ell": cond_ell,
        "cond_beta": cond_beta,
        "thresholds": (float(low), float(high)),
    }


def null_space_basis(gauge: np.ndarray | None, k: int) -> np.ndarray:
    """(k, k') basis N of the β allowed by the gauge: β = N γ spans {g·β = 0} (k' = k − 1), or
    the identity without a gauge."""
    if gauge is not None and np.linalg.norm(gauge) > 0:
        q, _ = np.linalg.qr(np.column_stack([gauge, np.eye(k)]))
        return q[:, 1:k]
    return np.eye(k)


def _beta_step(a, b, r, null, prior, beta):
    """One MAP step δβ of ``(B δβ) ℓ = δI`` (step 4), with ℓ re-fitted to the new basis.

    Parameters
    ----------
    a : (v', k) ndarray
        ``A = ℓ·B`` at the inlier samples (model dtype).
    b : (v', T) ndarray
        The current basis ``b̄ + B β`` there.
    r : (v',) ndarray
        Residual δI there.
    null : (k, k') ndarray
        Gauge null space (:func:`null_space_basis`).
    prior : (k', k') ndarray
        Prior precision in the null-space coordinates.
    beta : (k,) ndarray
        The current β.

    Returns
    -------
    dbeta : (k,) ndarray
    cond : float
        Condition number of the normal matrix.

    Notes
    -----
    Wiberg-style: the columns of A are taken orthogonal to b, so δβ does not redo what ℓ
    already did.
    """
    q, _ = np.linalg.qr(b)
    qa = (q.T.astype(a.dtype) @ a).astype(float)
    gram = (a.T @ a).astype(float) - qa.T @ qa
    lhs = null.T @ gram @ null + prior
    rhs = null.T @ (a.T @ r.astype(a.dtype)).astype(float) - prior @ (null.T @ beta)
    return null @ np.linalg.solve(lhs, rhs), float(np.linalg.cond(lhs))
