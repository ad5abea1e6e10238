"""The β/ℓ estimation of many images that share their sampled vertices, by normal equations.

The images of one subject and pose (its lightings) share the pose, the visible vertices and so
the sampled SH basis ``B`` (v × T × k) and ``b̄`` (v × T). What depends on the basis alone is
computed once per batch over the shared sample set V:

- ``G = Bᵀ B``, the (T k) × (T k) Gram matrix of every pair of SH terms' bases (``B_iᵀ B_j``),
- ``C_ji = b̄_jᵀ B_i`` and ``M = b̄ᵀ b̄``,

and once per image ``P_i = B_iᵀ y`` and ``b̄ᵀ y``. Every product the alternation of
:func:`shbmm.fitting.solver.estimate_beta_ell` takes over an image's inlier samples I is then
a small contraction of these with ℓ and β (``A = Σ_i ℓ_i B_i``):

- ``bᵀb = M + Cβ + (Cβ)ᵀ + βᵀ G β`` and ``bᵀy = b̄ᵀy + P β`` (T × T, T) for the ℓ step,
- ``AᵀA = Σ_ij ℓ_i ℓ_j G_ij``, ``bᵀA`` and ``Aᵀy`` (k × k, T × k, k) for the β step, whose
  Wiberg projection ``AᵀQ QᵀA`` is ``(bᵀA)ᵀ (bᵀb)⁻¹ (bᵀA)``,
- the residual norm ``‖y − bℓ‖² = yᵀy − 2ℓᵀ bᵀy + ℓᵀ bᵀb ℓ``,

each taken over V and corrected by the same products over the image's excluded samples
E = V \\ I (shadows, highlights, dark or saturated samples: usually a small share). No image
rebuilds ``AᵀA`` over all its samples at each iteration (``O(v k²)``); the per-sample residuals
the shadow/highlight thresholds need (first ``reweight_iter`` iterations), ``b`` at each image's
excluded samples in those iterations, and the final rendering come from one matrix–matrix
product ``B β`` for all the batch's images at once.

The decisions (thresholds, inlier sets, stopping rules) are those of ``estimate_beta_ell``;
the arithmetic differs (normal equations instead of QR and least squares), so results agree to
rounding, not bit for bit (``tests/fitting/test_batch.py`` measures the difference).
"""

from __future__ import annotations

import numpy as np
from scipy.linalg.lapack import dgesv as _gesv
from scipy.linalg.lapack import dpotrf as _potrf
from scipy.linalg.lapack import dpotrs as _potrs

from shbmm.fitting.settings import FitSettings
from shbmm.fitting.solver import fast_median, null_space_basis, robust_sd

__all__ = ["estimate_beta_ell_batch"]


#: Rows of the basis converted to float64 at a time (a block stays in cache).
_ROWS = 1024


class _Shared:
    """What depends on the sampled basis only, and the images' projections on it (see the
    module docstring)."""

    def __init__(self, mean_basis: np.ndarray, basis: np.ndarray, ys: np.ndarray, gram=None):
        v, t, k = basis.shape
        self.v, self.t, self.k = v, t, k
        self.mean = np.asarray(mean_basis, dtype=float)  # (v, T)
        self.flat = np.ascontiguousarray(basis).reshape(v, t * k)  # (v, T k), model dtype
        if gram is None:  # one SYRK over the shared samples
            gram = (self.flat.T @ self.flat).astype(float)
        self.G = gram.reshape(t, k, t, k)  # G[i, a, j, b] = (B_iᵀ B_j)[a, b]
        # the same numbers laid out for the two contractions each iteration takes
        self.G_by_beta = np.ascontiguousarray(self.G.transpose(1, 0, 2, 3)).reshape(k, -1)
        # (T T, k k): AᵀA = Σ_ij ℓ_i ℓ_j G_ij is one row of (ℓ ⊗ ℓ) times this
        self.G_by_ells = np.ascontiguousarray(self.G.transpose(0, 2, 1, 3)).reshape(t * t, k * k)
        self.M = self.mean.T @ self.mean
        # C[j, i] = b̄_jᵀ B_i and each image's P[:, i] = B_iᵀ y (m, T, k; NaN samples as 0):
        # one float64 product over the basis, by row blocks (no float64 copy of the whole
        # basis). Float64, unlike G: the β step's right-hand side Aᵀy − (bᵀA)ᵀℓ is a
        # difference of near-equal terms (in float32 β moved by ~5e-5).
        left = np.vstack([self.mean.T, np.where(np.isfinite(ys), ys, 0.0)])  # (T + m, v)
        out = np.zeros((len(left), t * k))
        for a in range(0, v, _ROWS):
            out += left[:, a : a + _ROWS] @ self.flat[a : a + _ROWS].astype(float)
        self.C = out[:t].reshape(t, t, k)
        self.P = out[t:].reshape(len(ys), t, k)

    def basis_at(self, betas: np.ndarray) -> np.ndarray | None:
        """(v, T, m) ``B β`` at every sample for rows of ``betas`` (m, k), in the model's dtype:
        one matrix product over the basis for all images; None when every β is 0."""
        if not betas.any():
            return None
        flat = self.flat.reshape(self.v * self.t, self.k)
        return (flat @ betas.T.astype(flat.dtype)).reshape(self.v, self.t, len(betas))

    def shading(self, ells: np.ndarray, betas: np.ndarray) -> np.ndarray:
        """(m, v) ``(b̄ + B β) ℓ`` at every sample for rows of ``ells`` (m, T), ``betas`` (m, k).

        One matrix product over the basis for all images: ``(B β) ℓ = B vec(ℓ ⊗ β)``; none
        when every β is 0 (the first iteration's: ``b̄ ℓ``, the same numbers).
        """
        if not betas.any():
            return ells @ self.mean.T
        w = (ells[:, :, None] * betas[:, None, :]).reshape(len(ells), -1)  # (m, T k)
        return ells @ self.mean.T + (w.astype(self.flat.dtype) @ self.flat.T).astype(float)


class _Image:
    """One image's state in the lockstep alternation."""

    def __init__(self, y: np.ndarray, proj: np.ndarray, sh: _Shared, s: FitSettings, sigma):
        self.y = y
        self.usable = (y > s.dark_level) & (y < s.saturation_level) & np.isfinite(y)
        self.y0 = np.where(np.isfinite(y), y, 0.0)  # NaN samples are never inliers
        noise = s.noise_share * fast_median(y[self.usable]) if self.usable.any() else 1.0
        self.prec = s.prior_weight * noise**2 / np.asarray(sigma, float) ** 2  # diagonal
        self.prior_scale = np.linalg.norm(np.asarray(sigma, float))
        self.beta = np.zeros(sh.k)
        self.ell = np.zeros(sh.t)
        self.inl = self.usable.copy()
        self.P = proj  # (T, k): P[i] = B_iᵀ y over V
        self.q = self.y0 @ sh.mean  # b̄ᵀ y over V
        self.yy = float(self.y0 @ self.y0)
        self.rprev_sq: float | None = None
        self.it, self.converged, self.reason, self.done = 0, False, "", False
        self.n_ell: np.ndarray | None = None  # the last ℓ step's normal matrix (its cond is kept)
        self.lhs: np.ndarray | None = None  # the last β step's (in β; its cond is kept)
        self._at: np.ndarray | None = None  # the β the products over V were taken at
        self._over_v: tuple = ()
        self.low = self.high = np.inf
        self._rows = np.empty((0, sh.t * sh.k), sh.flat.dtype)  # the gathered rows' buffer
        self._sh = sh
        self._excluded(sh)

    def _excluded(self, sh: _Shared, b_at: np.ndarray | None = None) -> None:
        """The samples outside the inlier set (the corrections' rows, gathered when first
        used: :attr:`e_basis`); ``b_at`` (v, T): ``B β`` at the current β, if known
        (:meth:`_Shared.basis_at`)."""
        self._normal = None  # products over the inliers: of the old set
        e = np.flatnonzero(~self.inl)
        self.e_mean = sh.mean[e]  # (|E|, T)
        self._e_basis: np.ndarray | None = None
        self.e_y = self.y0[e]
        self.n_in = int(self.inl.sum())
        self._e = e
        self.eb_from(b_at)

    @property
    def e_basis(self) -> np.ndarray:
        """(|E|, T, k) ``B`` at the excluded samples, in the model's dtype: gathered on first
        use (the set before the first thresholds is replaced before its rows are needed)."""
        if self._e_basis is None:
            sh, e = self._sh, self._e
            if len(self._rows) < len(e):  # grown: a new buffer (the old one's pages not reused)
                self._rows = np.empty((len(e) + len(e) // 4 + 16, sh.t * sh.k), sh.flat.dtype)
            rows = self._rows[: len(e)]  # into pages touched already: no page faults per gather
            np.take(sh.flat, e, axis=0, out=rows, mode="clip")  # e is in range: none clipped
            self._e_basis = rows.reshape(len(e), sh.t, sh.k)
        return self._e_basis

    def eb_from(self, b_at: np.ndarray | None) -> None:
        """``b`` at the excluded samples at the current β from ``b_at`` (v, T), ``B β`` at
        every sample (None: β is 0), instead of a pass over the excluded rows."""
        if b_at is None:
            self._eb_at(self.beta)  # b̄ itself at β = 0
        else:
            self._eb = (self.beta, self.e_mean + b_at[self._e])

    def _eb_at(self, beta: np.ndarray) -> None:
        """``b`` at the excluded samples at ``beta`` (|E|, T), kept for :meth:`normal`: taken
        when the rows have just been gathered or read, while they are in cache."""
        if not beta.any():  # β₀ = 0: b̄ (the same numbers, without a pass over the rows)
            self._eb = (beta, self.e_mean.copy())
            return
        flat = self.e_basis.reshape(-1, self.e_basis.shape[2])  # (|E| T, k): one product
        self._eb = (beta, self.e_mean + (flat @ beta.astype(flat.dtype)).reshape(self.e_mean.shape))

    def set_inliers(self, inl: np.ndarray, sh: _Shared, b_at: np.ndarray | None = None) -> None:
        if not np.array_equal(inl, self.inl):
            self.inl = inl
            self._excluded(sh, b_at)

    def at_beta(self, sh: _Shared, gb: np.ndarray, beta: np.ndarray | None = None) -> None:
        """The products over V at ``beta`` (default the current β), given ``gb = β · G``."""
        beta = self.beta if beta is None else beta
        h = gb.reshape(sh.t, sh.t, sh.k)  # H[j, i, c] = Σ_a β_a G[j, a, i, c]
        cb = sh.C @ beta  # (T, T): C[j, i]·β
        self._over_v = (sh.M + cb + cb.T + h @ beta, self.q + self.P @ beta, h)
        self._at = beta

    def normal(self, sh: _Shared, beta: np.ndarray):
        """``(N, g, yy, H, eb)``: bᵀb, bᵀy and yᵀy over the inliers at ``beta``;
        H[j, i] = βᵀG_ji; ``eb`` (|E|, T) is b at the excluded samples (or None).

        Computed once per β and inlier set: the ℓ step and the β step of an iteration share it.
        """
        if self._normal is not None and self._normal[0] is beta:
            return self._normal[1]
        if self._at is not beta:  # the products over V depend on β only: once per iteration
            self.at_beta(sh, beta @ sh.G_by_beta, beta)
        n, g, h = self._over_v
        yy, eb = self.yy, None
        if len(self.e_y):
            if self._eb[0] is not beta:
                self._eb_at(beta)
            eb = self._eb[1]  # (|E|, T)
            n = n - eb.T @ eb
            g = g - eb.T @ self.e_y
            yy = yy - float(self.e_y @ self.e_y)
        self._normal = (beta, (n, g, yy, h, eb))
        return self._normal[1]

    def lighting(self, sh: _Shared) -> tuple[float, float]:
        """Step 2 (ℓ from ``b ℓ = I``) and 3: the residual RMS over the inliers."""
        n, g, yy, _, _ = self.normal(sh, self.beta)
        self.n_ell = n  # its condition number is taken once, of the last step's (``cond_ell``)
        self.ell = _solve_psd(n, g)
        sq = max(yy - 2 * self.ell @ g + self.ell @ n @ self.ell, 0.0)
        return float(np.sqrt(sq / self.n_in)), sq

    def beta_step(self, sh: _Shared, u, ata_v: np.ndarray, take_eb: bool) -> float:
        """Step 4 on the current inliers at the current β and ℓ, given ``ata_v`` (k, k), the
        ``AᵀA = Σ_ij ℓ_i ℓ_j G_ij`` over V, and ``u`` the unit gauge (None: none); returns
        ‖δβ‖ / ‖σ_b‖. ``take_eb``: take ``b`` at the excluded samples at the new β now (else
        the next iteration takes it from ``B β``)."""
        n, g, yy, h, eb = self.normal(sh, self.beta)
        ell = self.ell
        # the residual before this step over these inliers: the next iteration's r_prev
        self.rprev_sq = max(yy - 2 * ell @ g + ell @ n @ ell, 0.0)
        ata = ata_v
        s_ba = ell @ (sh.C + h)  # (T, k): bᵀA, [j, c] = Σ_i ℓ_i (C + H)[j, i, c]
        a_y = ell @ self.P  # Aᵀy
        if len(self.e_y):
            ea32 = ell.astype(self.e_basis.dtype) @ self.e_basis  # (|E|, k): A at E
            ata = ata - (ea32.T @ ea32).astype(float)  # in the model's dtype, as G itself
            ea = ea32.astype(float)
            s_ba = s_ba - eb.T @ ea
            a_y = a_y - ea.T @ self.e_y
        gram = ata - s_ba.T @ _solve_psd(n, s_ba)
        a_r = a_y - s_ba.T @ ell  # Aᵀ(y − bℓ)
        lhs = gram
        lhs.flat[:: len(lhs) + 1] += self.prec  # + the prior precision (diagonal in β)
        self.lhs = lhs
        dbeta = _gauged_solve(lhs, a_r - self.prec * self.beta, u)
        self.beta = self.beta + dbeta
        if take_eb:
            self._eb_at(self.beta)  # the next ℓ step's, while the excluded rows are in cache
        return float(np.linalg.norm(dbeta) / self.prior_scale)


def _gauged_solve(m: np.ndarray, c: np.ndarray, u: np.ndarray | None) -> np.ndarray:
    """``x`` of ``m x = c`` on the β with ``u·x = 0`` (``m`` symmetric, PSD; ``u`` unit or None).

    The same ``x`` as ``N (Nᵀ m N)⁻¹ Nᵀ c`` for a basis ``N`` of that subspace (the one-image
    solver's, :func:`shbmm.fitting.solver.null_space_basis`), from the bordered system
    ``[m u; uᵀ 0] [x; λ] = [c; 0]`` by one LU (LAPACK's ``gesv``), without the two products
    that project ``m`` (a large share of the β step's time)."""
    if u is None:
        return np.linalg.solve(m, c)
    k = len(c)
    a = np.zeros((k + 1, k + 1))
    a[:k, :k], a[:k, k], a[k, :k] = m, u, u
    b = np.zeros(k + 1)
    b[:k] = c
    _, _, x, info = _gesv(a, b)
    return x[:k] if info == 0 else np.linalg.lstsq(a, b, rcond=None)[0][:k]


def _cond(a: np.ndarray | None, *, root: bool = False) -> float:
    """2-norm condition number of a symmetric positive semi-definite matrix (its eigenvalue
    ratio; inf when singular, NaN for None); ``root``: of its square root (ℓ's design matrix)."""
    if a is None:
        return np.nan
    w = np.linalg.eigvalsh(a)
    if w[0] <= 0:
        return np.inf
    return float(np.sqrt(w[-1] / w[0]) if root else w[-1] / w[0])


def _solve_psd(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a⁻¹ b`` for a symmetric positive semi-definite ``a`` (least squares when singular).

    Cholesky by LAPACK's ``potrf``/``potrs`` called directly: the routines and so the numbers
    of ``scipy.linalg.cho_factor``/``cho_solve``, without their per-call wrappers (half the
    time at these sizes)."""
    c, info = _potrf(a, lower=False, clean=False)
    if info == 0:
        x, info = _potrs(c, b, lower=False)
        if info == 0:
            return x
    return np.linalg.lstsq(a, b, rcond=None)[0]


def estimate_beta_ell_batch(
    samples: np.ndarray,
    mean_basis: np.ndarray,
    basis: np.ndarray,
    sigma: np.ndarray,
    *,
    settings: FitSettings | None = None,
    gauge: np.ndarray | None = None,
    gram: np.ndarray | None = None,
    conditions: bool = True,
) -> list[dict]:
    """:func:`shbmm.fitting.solver.estimate_beta_ell` for images sharing their samples.

    Parameters
    ----------
    samples : (m, v) ndarray
        Each image's values at the shared sampled vertices (NaN where unusable).
    mean_basis : (v, T) ndarray
        ``b̄`` at those vertices.
    basis : (v, T, k) ndarray
        ``B`` at those vertices (float32 models stay float32 for the shared products).
    sigma : (k,) ndarray
        Prior SDs of β.
    settings : FitSettings, optional
    gauge : (k,) ndarray, optional
        Constraint ``gauge·β = 0``.
    gram : (T k, T k) ndarray, optional
        ``BᵀB`` over these samples, ``basis`` flattened to rows (v, T k), if the caller has it
        (:func:`shbmm.fitting.gram.sample_gram`); default: computed here.
    conditions : bool
        Compute ``cond_ell`` and ``cond_beta`` (False: NaN, two eigenvalue decompositions an
        image saved).

    Returns
    -------
    list of dict
        One per image, with the keys of ``estimate_beta_ell``: ``beta, ell, inliers (v,),
        rendered (v,), iterations, converged, reason, cond_ell, cond_beta, thresholds``.
    """
    s = settings or FitSettings()
    ys = np.atleast_2d(np.asarray(samples, dtype=float))
    v, t, k = basis.shape
    if ys.shape[1] != v:
        raise ValueError(f"samples: expected shape (m, {v}), got {ys.shape}")
    if gram is not None and np.shape(gram) != (t * k, t * k):
        raise ValueError(f"gram: expected shape ({t * k}, {t * k}), got {np.shape(gram)}")
    sh = _Shared(mean_basis, basis, ys, gram)
    null = null_space_basis(gauge, k)
    u = None if null.shape[1] == k else gauge / np.linalg.norm(gauge)  # as the null space's
    imgs = [_Image(y, p, sh, s, sigma) for y, p in zip(ys, sh.P, strict=True)]
    need = max(3 * t, 20)
    for it in range(1, s.max_iter + 1):
        active = [x for x in imgs if not x.done]
        if not active:
            break
        gbs = np.stack([x.beta for x in active]) @ sh.G_by_beta  # one pass over G for all
        for im, gb in zip(active, gbs, strict=True):
            im.at_beta(sh, gb)
        reweight = it <= s.reweight_iter  # thresholds: cast shadows below, highlights above
        if reweight:  # B β at every sample, for the residuals and b at E (ℓ step and new E)
            bb = sh.basis_at(np.stack([im.beta for im in active]))
            at = [None if bb is None else bb[:, :, j] for j in range(len(active))]  # (v, T) each
            for im, b_at in zip(active, at, strict=True):
                im.eb_from(b_at)
        stepping = []  # images that take a β step this iteration
        for im in active:
            im.it = it
            if im.n_in < need:
                im.reason, im.done = f"only {im.n_in} usable samples (need {need})", True
                continue
            res, _ = im.lighting(sh)  # steps 2 and 3
            if im.rprev_sq is not None:
                change = abs(float(np.sqrt(im.rprev_sq / im.n_in)) - res)
                if change <= s.xi_image * max(res, 1e-9):
                    im.converged = im.done = True
                    continue
            stepping.append(im)
        if not stepping:
            break
        if reweight:  # the residuals y − (b̄ + B β) ℓ, (B β) ℓ for every active image at once
            ells = np.stack([im.ell for im in active])
            bl = None if bb is None else np.einsum("vtm,mt->mv", bb, ells.astype(bb.dtype))
            lin, rows = ells @ sh.mean.T, {id(im): j for j, im in enumerate(active)}
            for im in stepping:
                j = rows[id(im)]
                b = lin[j] + (0.0 if bl is None else bl[j])
                _reweight(im, im.y0 - b, s, sh, at[j])
        ells = np.stack([im.ell for im in stepping])
        ll = (ells[:, :, None] * ells[:, None, :]).reshape(len(stepping), -1)  # (m, T T)
        atas = (ll @ sh.G_by_ells).reshape(len(stepping), k, k)  # one pass over G for all
        for im, ata_v in zip(stepping, atas, strict=True):  # step 4
            if im.beta_step(sh, u, ata_v, take_eb=it >= s.reweight_iter) < s.xi_beta:
                im.converged = im.done = True
    out = []
    for im in imgs:
        if not im.done:
            im.reason = f"no convergence in {s.max_iter} iterations"
        if im.n_in > t:
            n, g, _, _, _ = im.normal(sh, im.beta)
            im.ell = _solve_psd(n, g)
    final = sh.shading(np.stack([im.ell for im in imgs]), np.stack([im.beta for im in imgs]))
    for im, rendered in zip(imgs, final, strict=True):
        lhs = None if im.lhs is None or not conditions else null.T @ im.lhs @ null
        out.append(
            {
                "beta": im.beta,
                "ell": im.ell,
                "inliers": im.inl,
                "rendered": rendered,
                "iterations": im.it,
                "converged": im.converged and not im.reason,
                "reason": im.reason,
                "cond_ell": _cond(im.n_ell if conditions else None, root=True),
                "cond_beta": _cond(lhs),
                "thresholds": (float(im.low), float(im.high)),
            }
        )
    return out


def _reweight(im: _Image, r: np.ndarray, s: FitSettings, sh: _Shared, b_at) -> None:
    """The shadow/highlight thresholds from the residuals ``r`` (v,) over the inliers;
    ``b_at`` (v, T) is ``B β`` at the image's β (None: β is 0)."""
    sd = max(robust_sd(r[im.inl]), 1e-6)
    im.low, im.high = max(s.shadow_k * sd, s.floor), max(s.highlight_k * sd, s.floor)
    lit = im.y0 >= s.shadow_ratio * (im.y0 - r)
    im.set_inliers(im.usable & (r > -im.low) & (r < im.high) & lit, sh, b_at)
