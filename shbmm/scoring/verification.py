"""Verification metrics from similarity scores: ROC, DET, EER and TAR at a FAR.

Conventions
-----------
Scores
    Similarities: **higher is more alike** (shbmm stores ``-distance``; an incomparable pair,
    a NaN distance, is ``-inf``). ``genuine`` holds the scores of same-subject pairs, ``impostor``
    those of different-subject pairs; each is 1-D, non-empty and free of NaN (±inf allowed).
Decision
    A pair is accepted at threshold t when its score is ``>= t``. ``FAR(t)`` is the fraction of
    impostor scores ``>= t`` (false accept rate), ``FRR(t)`` the fraction of genuine scores
    ``< t`` (false reject rate), ``TAR = 1 - FRR``.
ROC and DET
    :func:`roc` gives one operating point per distinct score, from accepting nothing (FAR = 0,
    TAR = 0) to accepting everything (FAR = TAR = 1). The DET curve is the same points drawn
    as FRR against FAR on normal-deviate axes (:func:`det`).
EER
    The equal error rate is where the ROC's FAR and FRR cross, linearly interpolated between
    the two operating points around the crossing (as the convex combination of their (FAR, FRR)
    pairs at which FAR = FRR). It lies between ``max_t min(FAR, FRR)`` and
    ``min_t max(FAR, FRR)``.
TAR at FAR
    ``tar_at_far(g, i, f)`` is the largest TAR over operating points with ``FAR <= f`` (no
    interpolation: an achievable threshold). It is **undefined** (NaN; None in results.json)
    when ``f < 1 / n_impostor``: the smallest FAR above 0 that ``n_impostor`` scores can show
    is ``1 / n_impostor``, so below it the only point left is FAR = 0 and its TAR says nothing
    about ``f`` (:func:`far_measurable`).

Functions
---------
`roc`, `det`, `eer`, `far_measurable`, `tar_at_far`, `verification_summary`.

References
----------
.. [1] A. Martin, G. Doddington, T. Kamm, M. Ordowski and M. Przybocki, "The DET curve in
   assessment of detection task performance," Proc. Eurospeech, 1997.
.. [2] ISO/IEC 19795-1:2021, Biometric performance testing and reporting, Part 1.
"""

from __future__ import annotations

import numpy as np
from scipy import stats

from shbmm._util.validation import check_float, fail

__all__ = [
    "FAR_LEVELS",
    "ROC_GRID",
    "det",
    "eer",
    "far_measurable",
    "roc",
    "tar_at_far",
    "verification_summary",
]

#: FARs at which results.json reports the TAR.
FAR_LEVELS = (1e-1, 1e-2, 1e-3)
#: FARs at which results.json keeps the ROC (TAR at each, as :func:`tar_at_far`; None where
#: not measurable).
ROC_GRID = tuple(float(f"{x:.3g}") for x in np.logspace(-4, 0, 17))


def _scores(values, name: str) -> np.ndarray:
    a = np.asarray(values, dtype=np.float64).ravel()
    if a.size == 0:
        fail(None, name, "expected at least one score")
    if np.isnan(a).any():
        fail(None, name, "expected scores without NaN (an incomparable pair is -inf)")
    return a


def roc(genuine, impostor) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every operating point of a score set.

    Parameters
    ----------
    genuine : (n_g,) array_like of float
        Same-subject similarity scores.
    impostor : (n_i,) array_like of float
        Different-subject similarity scores.

    Returns
    -------
    far, tar : (k + 1,) ndarray
        Non-decreasing; ``far[0] = tar[0] = 0`` (threshold +inf) and ``far[-1] = tar[-1] = 1``.
    thresholds : (k + 1,) ndarray
        ``+inf``, then the k distinct scores in decreasing order (accept ``score >= t``).
    """
    g, i = _scores(genuine, "genuine"), _scores(impostor, "impostor")
    t = np.unique(np.concatenate([g, i]))[::-1]
    # counts of scores >= t: searchsorted on the ascending sorted arrays
    n_g = g.size - np.searchsorted(np.sort(g), t, side="left")
    n_i = i.size - np.searchsorted(np.sort(i), t, side="left")
    far = np.concatenate([[0.0], n_i / i.size])
    tar = np.concatenate([[0.0], n_g / g.size])
    return far, tar, np.concatenate([[np.inf], t])


def det(genuine, impostor) -> tuple[np.ndarray, np.ndarray]:
    """The DET curve: FAR and FRR of every operating point as normal deviates.

    Parameters
    ----------
    genuine, impostor : array_like
        As :func:`roc`.

    Returns
    -------
    far_deviate, frr_deviate : (k + 1,) ndarray
        ``norm.ppf(FAR)``, ``norm.ppf(FRR)``: ±inf at rates of 0 and 1.
    """
    far, tar, _ = roc(genuine, impostor)
    return stats.norm.ppf(far), stats.norm.ppf(1.0 - tar)


def eer(genuine, impostor) -> float:
    """Equal error rate, interpolated between the operating points around FAR = FRR.

    Parameters
    ----------
    genuine, impostor : array_like
        As :func:`roc`.

    Returns
    -------
    float in [0, 1]
        0 when some threshold separates every genuine score from every impostor score.
    """
    far, tar, _ = roc(genuine, impostor)
    return _eer(far, tar)


def _eer(far: np.ndarray, tar: np.ndarray) -> float:
    """:func:`eer` from the operating points of :func:`roc`."""
    frr = 1.0 - tar
    d = far - frr  # from -1 (accept nothing) up to +1 (accept all), non-decreasing
    k = int(np.searchsorted(d, 0.0, side="left"))  # first point with FAR >= FRR
    if d[k] == 0.0:
        return float(far[k])
    w = d[k - 1] / (d[k - 1] - d[k])  # in (0, 1): the crossing between points k-1 and k
    return float(far[k - 1] + w * (far[k] - far[k - 1]))


def far_measurable(far_level, n_impostor: int) -> bool:
    """Whether a TAR at ``far_level`` can be measured on ``n_impostor`` impostor scores.

    Why: below ``1 / n_impostor`` no threshold has a FAR between 0 and ``far_level``, so the
    "largest TAR at FAR <= far_level" silently becomes the TAR at FAR 0.

    Parameters
    ----------
    far_level : float in [0, 1]
    n_impostor : int
        Impostor scores (>= 1).

    Returns
    -------
    bool
        ``far_level * n_impostor >= 1`` (up to rounding: 0.001 with 1000 pairs is measurable).

    Examples
    --------
    >>> far_measurable(0.1, 10), far_measurable(0.01, 10), far_measurable(0.001, 1000)
    (True, False, True)
    """
    return float(far_level) * int(n_impostor) >= 1.0 - 1e-9


def tar_at_far(genuine, impostor, far_level) -> float:
    """The largest TAR of an operating point whose FAR is at most ``far_level``.

    Parameters
    ----------
    genuine, impostor : array_like
        As :func:`roc`.
    far_level : float in [0, 1]

    Returns
    -------
    float in [0, 1], or NaN
        NaN when ``far_level < 1 / n_impostor`` (:func:`far_measurable`): not measurable.
    """
    level = check_float(None, "far_level", far_level, low=0, high=1)
    far, tar, _ = roc(genuine, impostor)
    n_i = _scores(impostor, "impostor").size
    return _best_tar(far, tar, level, n_i)


def _best_tar(far: np.ndarray, tar: np.ndarray, level: float, n_impostor: int) -> float:
    """:func:`tar_at_far` from the operating points of :func:`roc` (NaN if not measurable)."""
    if not far_measurable(level, n_impostor):
        return float("nan")
    return float(tar[far <= level].max())


def _json(x: float) -> float | None:
    """NaN as None: results.json's null (JSON has no NaN)."""
    return None if np.isnan(x) else x


def verification_summary(genuine, impostor) -> dict:
    """What results.json keeps of one cell's scores.

    Parameters
    ----------
    genuine, impostor : array_like
        As :func:`roc`.

    Returns
    -------
    dict
        ``n_genuine``, ``n_impostor``, ``eer``, ``tar_at_far`` (``{"0.1": …, "0.01": …,
        "0.001": …}``, :data:`FAR_LEVELS`) and ``roc`` (``far``: :data:`ROC_GRID`, ``tar``: the
        TAR at each); a TAR that cannot be measured (FAR below ``1 / n_impostor``,
        :func:`far_measurable`) is None.
    """
    g, i = _scores(genuine, "genuine"), _scores(impostor, "impostor")
    far, tar, _ = roc(g, i)
    best = [_json(_best_tar(far, tar, f, i.size)) for f in ROC_GRID]
    return {
        "n_genuine": int(g.size),
        "n_impostor": int(i.size),
        "eer": _eer(far, tar),  # of the same operating points: one sort of the scores
        "tar_at_far": {f"{f:g}": _json(_best_tar(far, tar, f, i.size)) for f in FAR_LEVELS},
        "roc": {"far": list(ROC_GRID), "tar": best},
    }
