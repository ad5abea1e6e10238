"""Photometric normalisations that 2-D face baselines apply to aligned crops.

- :func:`histeq`: histogram equalisation of 8-bit grey levels (OpenCV's ``equalizeHist``).
- :func:`tan_triggs`: the Tan & Triggs chain [1]_ (gamma, difference of Gaussians, two-stage
  contrast equalisation, tanh compression) in the order and with the defaults of bob.bio.face's
  ``TanTriggs`` preprocessor [2]_, so its output can be compared with Bob's.
- :func:`self_quotient`: the multi-scale self-quotient image of Wang, Li & Wang [3]_: the log
  of the image over a *weighted* Gaussian smoothing (the kernel keeps only the side of each
  window's mean that holds most of the window, so the smoothing does not cross an edge), at
  several scales, averaged. Plain ``I / (G * I)`` is not this.

Conventions
-----------
- Images are ``(H, W)`` or a stack ``(m, H, W)`` of linear grey levels (0-255 scale),
  non-negative; every function returns float64 of the same shape (:func:`histeq`: float64 grey
  levels 0-255). One OpenCV call per image and scale; no loop per pixel.
- Tan-Triggs (Bob's order): ``I ← I^γ``; ``D = G_σ0 * I − G_σ1 * I`` (inner minus outer,
  both ``size × size`` OpenCV Gaussians with the default border, reflect-101);
  ``D ← D / mean(|D|^α)^{1/α}``; ``D ← D / mean(min(τ, |D|)^α)^{1/α}``;
  ``D ← τ tanh(D / τ)``. A DoG at rounding level (``max |D| <= 1e-12 max I^γ``: a constant
  image) is taken as zero and gives zeros (Bob would amplify the rounding noise).
- SQI: at scale ``s`` with Gaussian ``G_s`` of radius ``r_s`` (window ``(2 r_s + 1)²``, border
  mirrored), the weight of window pixel ``q`` around ``p`` is ``G_s(q − p)`` if ``q`` is on the
  majority side of the window mean ``τ_p`` (``I_q ≥ τ_p`` when at least half the window is, else
  ``I_q < τ_p``) and 0 otherwise; ``F_s(p) = Σ w I / Σ w``. The output is
  ``mean_s [log(I + 1) − log(F_s + 1)]`` (the ``+ 1`` of bob.ip.base keeps zeros finite).

References
----------
.. [1] X. Tan, B. Triggs, "Enhanced local texture feature sets for face recognition under
   difficult lighting conditions", IEEE TIP 19(6), 2010. :doi:`10.1109/TIP.2010.2042645`
.. [2] bob.bio.face, ``bob/bio/face/preprocessor/TanTriggs.py`` (``compute_tan_triggs``; the
   preprocessor's defaults gamma 0.2, sigma0 1, sigma1 2, size 5, threshold 10, alpha 0.1),
   https://gitlab.idiap.ch/bob/bob.bio.face; its ``SelfQuotientImage`` wraps bob.ip.base's.
.. [3] H. Wang, S. Z. Li, Y. Wang, "Face recognition under varying lighting conditions using
   self quotient image", IEEE FGR 2004, 819-824. :doi:`10.1109/AFGR.2004.1301635`
"""

from __future__ import annotations

import numpy as np

from shbmm._util.validation import check_float, check_int, fail

__all__ = ["SQI_SIGMAS", "histeq", "self_quotient", "tan_triggs", "weighted_gaussian"]

#: Gaussian SDs (pixels) of the self-quotient image's scales; radius ``ceil(2 σ)`` each.
SQI_SIGMAS = (1.0, 1.5, 2.0)


def _stack(image, name: str = "image") -> tuple[np.ndarray, bool]:
    """(m, H, W) float64 of a (H, W) or (m, H, W) input, and whether it was a single image."""
    x = np.asarray(image, dtype=np.float64)
    if x.ndim not in (2, 3) or min(x.shape[-2:], default=0) < 1:
        fail(None, name, f"expected an (H, W) image or an (m, H, W) stack, got shape {x.shape}")
    if not np.isfinite(x).all():
        fail(None, name, "contains NaN or ±inf")
    if (x < 0).any():
        fail(None, name, "contains negative grey levels (expected linear intensities >= 0)")
    return (x[None], True) if x.ndim == 2 else (x, False)


def histeq(image) -> np.ndarray:
    """Histogram-equalised grey levels (OpenCV ``equalizeHist`` of the 8-bit image).

    Parameters
    ----------
    image : (H, W) or (m, H, W) array_like
        Grey levels, 0-255 scale (rounded and clipped to 8 bits first).

    Returns
    -------
    ndarray of the input's shape, float64
        Equalised grey levels 0-255.
    """
    import cv2

    x, single = _stack(image)
    u8 = np.clip(np.rint(x), 0, 255).astype(np.uint8)
    out = np.stack([cv2.equalizeHist(im) for im in u8]).astype(np.float64)  # one call per image
    return out[0] if single else out


def tan_triggs(image, *, gamma=0.2, sigma0=1.0, sigma1=2.0, size=5, threshold=10.0, alpha=0.1):
    """The Tan & Triggs illumination normalisation [1]_, as bob.bio.face computes it [2]_.

    Parameters
    ----------
    image : (H, W) or (m, H, W) array_like
        Non-negative linear grey levels.
    gamma : float, default=0.2
        Gamma correction exponent (> 0).
    sigma0, sigma1 : float, default=1.0, 2.0
        SDs of the inner and outer Gaussians of the difference of Gaussians.
    size : int, default=5
        Side of both Gaussian kernels (odd).
    threshold : float, default=10.0
        τ of the contrast equalisation and of the final ``τ tanh(· / τ)``.
    alpha : float, default=0.1
        Exponent of the contrast equalisation (> 0).

    Returns
    -------
    ndarray of the input's shape, float64
        Values in ``[−threshold, threshold]`` (open in exact arithmetic; far outliers round
        to ``±threshold``).

    Examples
    --------
    >>> out = tan_triggs(np.arange(64.0).reshape(8, 8))
    >>> out.shape, bool(np.abs(out).max() < 10)
    ((8, 8), True)
    """
    import cv2

    gamma = check_float(None, "gamma", gamma, low=0, low_open=True)
    s0 = check_float(None, "sigma0", sigma0, low=0, low_open=True)
    s1 = check_float(None, "sigma1", sigma1, low=0, low_open=True)
    size = check_int(None, "size", size, low=1)
    if size % 2 == 0:
        fail(None, "size", f"expected an odd kernel side, got {size}")
    tau = check_float(None, "threshold", threshold, low=0, low_open=True)
    alpha = check_float(None, "alpha", alpha, low=0, low_open=True)
    x, single = _stack(image)
    g = np.power(x, gamma)
    k = (size, size)
    dog = np.stack([cv2.GaussianBlur(im, k, s0) - cv2.GaussianBlur(im, k, s1) for im in g])
    flat = np.abs(dog).max(axis=(1, 2)) <= 1e-12 * g.max(axis=(1, 2))  # a numerically zero DoG
    dog[flat] = 0.0
    mag = np.abs(dog)
    n1 = np.mean(mag**alpha, axis=(1, 2), keepdims=True) ** (1 / alpha)
    dog = dog / np.where(n1 > 0, n1, 1.0)
    n2 = np.mean(np.minimum(tau, np.abs(dog)) ** alpha, axis=(1, 2), keepdims=True) ** (1 / alpha)
    out = tau * np.tanh(dog / np.where(n2 > 0, n2, 1.0) / tau)
    return out[0] if single else out


def _gaussian_kernel(sigma: float, radius: int) -> np.ndarray:
    t = np.arange(-radius, radius + 1, dtype=np.float64)
    g = np.exp(-(t**2) / (2 * sigma**2))
    return np.outer(g, g)


def weighted_gaussian(image, *, sigma: float, radius: int) -> np.ndarray:
    """The SQI's weighted Gaussian smoothing ``F`` (module Conventions; Wang et al. [3]_).

    Parameters
    ----------
    image : (H, W) or (m, H, W) array_like
        Non-negative grey levels.
    sigma : float
        Gaussian SD (pixels).
    radius : int
        Window radius (window ``(2 radius + 1)²``).

    Returns
    -------
    ndarray of the input's shape, float64
    """
    sigma = check_float(None, "sigma", sigma, low=0, low_open=True)
    r = check_int(None, "radius", radius, low=1)
    x, single = _stack(image)
    kern = _gaussian_kernel(sigma, r)
    pad = np.pad(x, ((0, 0), (r, r), (r, r)), mode="symmetric")
    out = np.empty(x.shape)
    for a in range(0, len(x), _CHUNK):  # a few images at a time: the taps' sums stay in cache
        out[a : a + _CHUNK] = _weighted_chunk(pad[a : a + _CHUNK], kern, r, x.shape[1:])
    return out[0] if single else out


#: Images smoothed together by :func:`weighted_gaussian`.
_CHUNK = 16


def _weighted_chunk(pad, kern, r, shape) -> np.ndarray:
    """:func:`weighted_gaussian` of padded images ``pad`` (m, H + 2r, W + 2r): one pass over the
    window's taps, each vectorised over every image and pixel. The sums over the taps below the
    mean are the whole window's minus those above it."""
    h, w = shape
    taps = [(dy, dx) for dy in range(2 * r + 1) for dx in range(2 * r + 1)]
    mean = sum(pad[:, dy : dy + h, dx : dx + w] for dy, dx in taps) / len(taps)
    n_above, total, num, den = (np.zeros(mean.shape) for _ in range(4))
    for dy, dx in taps:
        tap = pad[:, dy : dy + h, dx : dx + w]
        above = tap >= mean
        gt = kern[dy, dx] * tap
        n_above += above
        total += gt
        num += gt * above
        den += kern[dy, dx] * above
    side = n_above >= len(taps) / 2  # the majority side of the window: above the mean
    return np.where(side, num, total - num) / np.where(side, den, kern.sum() - den)


def self_quotient(image, *, sigmas=SQI_SIGMAS) -> np.ndarray:
    """Multi-scale self-quotient image (Wang, Li & Wang [3]_; module Conventions).

    Parameters
    ----------
    image : (H, W) or (m, H, W) array_like
        Non-negative linear grey levels.
    sigmas : sequence of float, default=SQI_SIGMAS
        Gaussian SD of each scale; the window radius is ``ceil(2 σ)``.

    Returns
    -------
    ndarray of the input's shape, float64
        ``mean_s [log(I + 1) − log(F_s + 1)]``; 0 for a constant image.
    """
    sig = [check_float(None, f"sigmas[{i}]", s, low=0, low_open=True) for i, s in enumerate(sigmas)]
    if not sig:
        fail(None, "sigmas", "expected at least one scale")
    x, single = _stack(image)
    log_i = np.log1p(x)
    out = np.zeros_like(x)
    for s in sig:
        out += log_i - np.log1p(weighted_gaussian(x, sigma=s, radius=int(np.ceil(2 * s))))
    out /= len(sig)
    return out[0] if single else out
