"""Confidence intervals of pooled rank-1 accuracy: the subject bootstrap and the clustered
binomial interval (conventions in :mod:`shbmm.scoring.metrics`, which re-exports them).

`bootstrap_ci` takes one cell's per-probe DataFrame; `bootstrap_cis` many cells at once with the
same result, drawing the replicate counts once per number of subjects; `clustered_ci` is the
gate's Wilson (or Clopper-Pearson) interval on the effective number of probes.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from scipy import stats

from shbmm._util.validation import check_choice, check_float, check_int, fail

__all__ = ["bootstrap_ci", "bootstrap_cis", "clustered_ci"]


def as_bool(values, name: str) -> np.ndarray:
    arr = np.asarray(values)
    if arr.dtype != bool and not (
        np.issubdtype(arr.dtype, np.number) and np.all(np.isin(arr, (0, 1)))
    ):
        fail(None, name, "expected booleans or 0/1 (no NaN)")
    return arr.astype(bool)


def check_labels(labels, name: str, length: int) -> np.ndarray:
    arr = np.asarray(labels)
    if arr.ndim != 1 or arr.shape[0] != length:
        fail(None, name, f"expected 1-D of length {length}, got shape {arr.shape}")
    return arr


def correct_column(df: pd.DataFrame, correct: str) -> np.ndarray:
    if not isinstance(df, pd.DataFrame):
        fail(None, "df", f"expected a pandas DataFrame, got {type(df).__name__}")
    if correct not in df.columns:
        fail(None, "correct", f"column {correct!r} not in df")
    return as_bool(df[correct].to_numpy(), f"correct: column {correct!r}").astype(np.float64)


def bootstrap_ci(
    df: pd.DataFrame,
    *,
    correct: str = "correct",
    subject: str = "subject",
    n_boot: int = 1000,
    level: float = 0.95,
    seed: int | np.random.Generator | None = 0,
) -> tuple[float, float]:
    """Percentile confidence interval of pooled accuracy by a subject-level bootstrap.

    Parameters
    ----------
    df : DataFrame
        One row per probe (of one table cell: apply per cell with ``groupby``).
    correct : str, default "correct"
        Boolean (or 0/1) column.
    subject : str, default "subject"
        Column with the probe's true subject: the resampling unit.
    n_boot : int, default 1000
        Number of bootstrap replicates.
    level : float, default 0.95
        Coverage, in (0, 1).
    seed : int, Generator or None, default 0
        Passed to `numpy.random.default_rng`.

    Returns
    -------
    lo, hi : float
        The ``(1 - level) / 2`` and ``(1 + level) / 2`` quantiles (linear interpolation) of the
        replicate accuracies ``sum_j m_j k_j / sum_j m_j n_j``, where subject j has k_j correct of
        n_j probes and is drawn m_j times, ``m ~ Multinomial(S, 1/S)``.
    """
    values = correct_column(df, correct)
    if values.size == 0:
        fail(None, "df", "has no probes")
    if subject not in df.columns or df[subject].isna().any():
        fail(None, "subject", f"column {subject!r} missing from df or has missing values")
    lo, hi = bootstrap_cis([(values, df[subject])], n_boot=n_boot, level=level, seed=seed)[0]
    return float(lo), float(hi)


def bootstrap_cis(cells, *, n_boot: int = 1000, level: float = 0.95, seed=0) -> np.ndarray:
    """`bootstrap_ci` of many cells at once: the same intervals, bit for bit.

    Parameters
    ----------
    cells : sequence of (correct, subject) pairs of (p,) array_like
        Per-probe correctness (0/1) and subject of each cell.
    n_boot, level : as `bootstrap_ci`
    seed : int, Generator or None, default 0
        As `bootstrap_ci`, for each cell (an int gives every cell the draws it gets alone).

    Returns
    -------
    (c, 2) ndarray
        ``lo, hi`` of each cell. The replicate counts ``m`` depend on the number of subjects S
        only, so they are drawn once per S, and the replicate accuracies of all cells with that
        S are one matrix product (exact: integer sums).
    """
    n_boot = check_int(None, "n_boot", n_boot, low=1)
    level = check_float(None, "level", level, low=0, high=1, low_open=True, high_open=True)
    out, by_s = np.empty((len(cells), 2)), {}
    for i, (correct, subject) in enumerate(cells):
        codes = pd.factorize(np.asarray(subject))[0]
        k = np.bincount(codes, weights=np.asarray(correct, dtype=np.float64))
        by_s.setdefault(k.size, []).append((i, k, np.bincount(codes).astype(np.float64)))
    for s, group in by_s.items():
        rows = [g[0] for g in group]
        k, n = np.stack([g[1] for g in group]).T, np.stack([g[2] for g in group]).T  # (S, c)
        rng = np.random.default_rng(seed)
        chunk = max(1, 2**22 // s)  # bound the (replicates, subjects) count matrix to ~32 MB
        acc = np.empty((n_boot, len(group)))
        for start in range(0, n_boot, chunk):
            m = rng.multinomial(s, np.full(s, 1.0 / s), size=min(chunk, n_boot - start))
            acc[start : start + m.shape[0]] = (m @ k) / (m @ n)
        out[rows] = np.quantile(acc, [(1 - level) / 2, (1 + level) / 2], axis=0).T
    return out


def clustered_ci(correct, subject, *, level: float = 0.95, method: str = "wilson"):
    """Binomial interval of pooled accuracy on the effective number of probes (subject clusters).

    Parameters
    ----------
    correct : (p,) array_like of bool (or 0/1)
        Per-probe correctness of one table cell, p >= 1.
    subject : (p,) array_like
        Each probe's true subject: the cluster.
    level : float, default 0.95
        Coverage, in (0, 1).
    method : {"wilson", "clopper-pearson"}
        Wilson's score interval, or Clopper–Pearson's (beta quantiles at ``k_eff = p n_eff``).

    Returns
    -------
    lo, hi : float
        The interval; never [1, 1] or [0, 0] (for 28 of 28 right, Wilson gives [0.879, 1]).
    n_eff : float
        ``n / deff`` in (0, n]: the pooled accuracy p of n probes over S subjects (subject j: k_j
        right of n_j) has the variance ``v = S / (S - 1) * sum_j (k_j - p n_j)**2 / n**2``;
        ``deff = max(1, v / (p (1 - p) / n))``, and 1 when S < 2 or p is 0 or 1.
    """
    x = as_bool(correct, "correct").astype(np.float64)
    if x.ndim != 1 or x.size == 0:
        fail(None, "correct", f"expected a non-empty 1-D array, got shape {x.shape}")
    if np.any((codes := pd.factorize(check_labels(subject, "subject", x.size))[0]) < 0):
        fail(None, "subject", "has missing values")
    level = check_float(None, "level", level, low=0, high=1, low_open=True, high_open=True)
    method = check_choice(None, "method", method, ("wilson", "clopper-pearson"))
    k, n_j = np.bincount(codes, weights=x), np.bincount(codes)
    n, s, p = float(x.size), k.size, float(x.mean())
    deff = 1.0
    if s > 1 and 0.0 < p < 1.0:
        v = s / (s - 1) * float(np.sum((k - p * n_j) ** 2)) / n**2
        deff = max(1.0, v / (p * (1 - p) / n))
    m, a = n / deff, (1 - level) / 2
    if method == "clopper-pearson":  # beta quantiles at k_eff = p m of m = n_eff probes
        lo = float(stats.beta.ppf(a, p * m, (1 - p) * m + 1)) if p > 0 else 0.0
        hi = float(stats.beta.ppf(1 - a, p * m + 1, (1 - p) * m)) if p < 1 else 1.0
        return lo, hi, m
    z2 = float(stats.norm.ppf(1 - a)) ** 2  # Wilson: (p + z²/2m ± √(z² p(1-p)/m + z⁴/4m²)) / d
    d, h = 1 + z2 / m, float(np.sqrt(z2 * p * (1 - p) / m + z2**2 / (4 * m**2)))
    lo, hi = (p + z2 / (2 * m) - h) / d, (p + z2 / (2 * m) + h) / d
    return (max(0.0, lo) if p > 0 else 0.0), (min(1.0, hi) if p < 1 else 1.0), m
