"""Closed-set identification metrics: ranks, rank-k accuracy, CMC, accuracy tables, CIs, tests.

Conventions
-----------
Inputs
    ``distances`` is a (p, g) array: row i is probe i, column j gallery image j, smaller is more
    similar (negate similarities first). NaN means "incomparable" and is treated as +inf; -inf and
    +inf are allowed. ``gallery_labels`` (g,) and ``probe_labels`` (p,) hold subject ids of one
    comparable kind (ints or strings); subjects are ordered as by `numpy.unique`.
Several gallery images of one subject
    A subject's distance to a probe is the minimum over that subject's gallery images
    (nearest-neighbour rule), see `subject_distances`.
Rank and ties
    The rank of the true subject is ``1 + #(other gallery subjects at distance <= the true one's)``:
    ties count AGAINST the probe, so an all-equal row gets the worst rank s (the number of gallery
    subjects), and so does a probe whose true distance is NaN/inf. Rank 1 is best. Every probe's
    subject must be in the gallery (closed set), else `ValueError`.
Accuracy
    Fractions in [0, 1] (not percent), pooled over probes: every probe weighs the same. ``cmc[k-1]``
    is the fraction of probes with rank <= k, so ``cmc[0] == rank1``.
Per-probe tables
    `accuracy_table`, `count_table` and `bootstrap_ci` take a pandas DataFrame with one row per
    probe, a boolean (or 0/1) column ``correct``, condition columns (e.g. ``gallery_pose``,
    ``probe_pose``) and, for the CI, a ``subject`` column. Cells are sorted by condition value;
    an empty cell is NaN in `accuracy_table` and 0 in `count_table` (two functions with the same
    layout, rather than a tuple). Missing values in used columns are errors, never dropped.
Confidence interval
    Subject-level (cluster) bootstrap [1]_ [2]_: draw the S subjects with replacement (one
    multinomial count vector per replicate; every probe of a drawn subject comes along), take the
    pooled accuracy of the replicate, and report the percentile interval at ``level``.
    Deterministic for a given ``seed``. Probes of one subject are correlated (same face), so this
    is wider and more honest than a probe-level bootstrap. It collapses to [1, 1] when every
    probe is right (every replicate is 1), which is why the gate uses `clustered_ci`: Wilson's
    score interval [5]_ (or Clopper–Pearson's [6]_) on the effective number of probes
    ``n_eff = n / deff``, where the design effect ``deff = v / (p(1 - p) / n)`` [7]_ compares the
    variance v of the pooled accuracy p estimated from the spread of the per-subject accuracies
    with the binomial one; ``deff = 1`` when that spread is 0 (or p is 0 or 1) [8]_.
Paired test
    `mcnemar` compares two recognizers on the same probes [3]_: b = A right and B wrong, c = A wrong
    and B right; exact two-sided binomial test (b ~ Bin(b + c, 1/2)) when b + c < 25, else the
    chi-square statistic with Edwards' continuity correction ``(max(|b - c| - 1, 0))² / (b + c)``
    on 1 degree of freedom [4]_.
Errors
    Bad input raises a one-line ``ValueError`` naming the argument: ``n_boot: expected an
    integer >= 1, got 0`` (:mod:`shbmm._util.validation`).

Functions
---------
`validate`, `subject_distances`, `true_rank`, `rank1`, `cmc`, `evaluate` (rank1 + CMC by name),
`accuracy_table`, `count_table`, `mcnemar`; the intervals `bootstrap_ci` (`bootstrap_cis`: many
cells at once) and `clustered_ci` live in :mod:`shbmm.scoring.intervals`.

References
----------
.. [1] A. C. Davison and D. V. Hinkley, *Bootstrap Methods and their Application*, Cambridge
   University Press, 1997, Sec. 3.8 (hierarchical data). doi:10.1017/CBO9780511802843
.. [2] R. M. Bolle, N. K. Ratha and S. Pankanti, "Error analysis of pattern recognition systems:
   the subsets bootstrap," Computer Vision and Image Understanding 93(1), 1–33, 2004.
.. [3] Q. McNemar, "Note on the sampling error of the difference between correlated proportions
   or percentages," Psychometrika 12(2), 153–157, 1947. doi:10.1007/BF02295996
.. [4] A. L. Edwards, "Note on the 'correction for continuity' in testing the significance of the
   difference between correlated proportions," Psychometrika 13(3), 185–187, 1948.
.. [5] E. B. Wilson, "Probable inference, the law of succession, and statistical inference,"
   JASA 22(158), 209–212, 1927. doi:10.1080/01621459.1927.10502953
.. [6] C. J. Clopper and E. S. Pearson, "The use of confidence or fiducial limits illustrated in
   the case of the binomial," Biometrika 26(4), 404–413, 1934. doi:10.1093/biomet/26.4.404
.. [7] L. Kish, *Survey Sampling*, Wiley, 1965, Sec. 8.2 (design effect).
.. [8] E. L. Korn and B. I. Graubard, "Confidence intervals for proportions with small expected
   number of positive counts estimated from survey data," Survey Methodology 24(2), 193–201, 1998.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd
from scipy import stats

from shbmm._util.validation import check_int, fail
from shbmm.scoring.intervals import as_bool, check_labels, correct_column

__all__ = [
    "accuracy_table",
    "cmc",
    "count_table",
    "evaluate",
    "mcnemar",
    "rank1",
    "subject_distances",
    "true_rank",
    "validate",
]


def validate(distances, gallery_labels, probe_labels=None):
    """Check and normalise identification inputs.

    Parameters
    ----------
    distances : (p, g) array_like of float
        Probe-to-gallery distances, p >= 1, g >= 1. NaN = incomparable.
    gallery_labels : (g,) array_like
        Subject of each gallery image.
    probe_labels : (p,) array_like, optional
        Subject of each probe.

    Returns
    -------
    distances, gallery_labels, probe_labels : ndarray
        Arrays of the same shapes; distances as a float64 copy with NaN replaced by +inf.

    Raises
    ------
    ValueError
        Naming the argument whose shape or length is wrong.
    """
    try:
        d = np.array(distances, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        fail(None, "distances", f"expected a real (p, g) array: {exc}")
    if d.ndim != 2 or d.shape[0] < 1 or d.shape[1] < 1:
        fail(None, "distances", f"expected 2-D (p, g) with p, g >= 1, got shape {d.shape}")
    d[np.isnan(d)] = np.inf
    g = check_labels(gallery_labels, "gallery_labels", d.shape[1])
    p = None if probe_labels is None else check_labels(probe_labels, "probe_labels", d.shape[0])
    return d, g, p


def subject_distances(distances, gallery_labels):
    """Distance from each probe to each gallery subject: the minimum over the subject's images.

    Parameters
    ----------
    distances : (p, g) array_like of float
        NaN = incomparable (+inf).
    gallery_labels : (g,) array_like

    Returns
    -------
    subjects : (s,) ndarray
        The distinct gallery subjects, sorted.
    dist : (p, s) ndarray of float64
        ``dist[i, k] = min_j distances[i, j]`` over j with ``gallery_labels[j] == subjects[k]``.
    """
    d, g, _ = validate(distances, gallery_labels)
    try:
        subjects, inverse, counts = np.unique(g, return_inverse=True, return_counts=True)
    except TypeError as exc:
        fail(None, "gallery_labels", f"expected mutually comparable labels: {exc}")
    order = np.argsort(inverse, kind="stable")
    starts = np.concatenate(([0], np.cumsum(counts)[:-1]))
    return subjects, np.minimum.reduceat(d[:, order], starts, axis=1)


def true_rank(distances, gallery_labels, probe_labels):
    """Rank of each probe's true subject among the gallery subjects (1 = best).

    Parameters
    ----------
    distances : (p, g) array_like of float
    gallery_labels : (g,) array_like
    probe_labels : (p,) array_like
        Every probe subject must appear in `gallery_labels`.

    Returns
    -------
    ranks : (p,) ndarray of int64
        ``1 + #(other subjects at distance <= the true subject's)``: ties count against the probe.
        A probe subject absent from the gallery is a `ValueError` naming ``probe_labels``.
    """
    _, _, probes = validate(distances, gallery_labels, probe_labels)
    subjects, dist = subject_distances(distances, gallery_labels)
    try:
        idx = np.clip(np.searchsorted(subjects, probes), 0, subjects.size - 1)
        found = subjects[idx] == probes
    except TypeError as exc:
        fail(None, "probe_labels", f"not comparable with gallery_labels: {exc}")
    if not np.all(found):
        missing = np.unique(probes[~np.asarray(found, dtype=bool)])
        fail(
            None,
            "probe_labels",
            f"{missing.size} subject(s) absent from the gallery, e.g. {missing[:5].tolist()}",
        )
    true = dist[np.arange(dist.shape[0]), idx]
    return np.count_nonzero(dist <= true[:, None], axis=1).astype(np.int64)


def _ranks(ranks) -> np.ndarray:
    r = np.asarray(ranks)
    if r.ndim != 1 or r.size == 0:
        fail(None, "ranks", f"expected a non-empty 1-D array, got shape {r.shape}")
    if not np.issubdtype(r.dtype, np.number) or np.any(r < 1) or np.any(r != np.floor(r)):
        fail(None, "ranks", "expected integers >= 1")
    return r.astype(np.int64)


def rank1(ranks) -> float:
    """Rank-1 identification accuracy: the fraction of probes with rank 1.

    Parameters
    ----------
    ranks : (p,) array_like of int
        True-subject ranks, e.g. from `true_rank`.

    Returns
    -------
    float in [0, 1]
    """
    return float(np.mean(_ranks(ranks) == 1))


def cmc(ranks, k_max: int) -> np.ndarray:
    """Cumulative match characteristic: accuracy at rank <= k for k = 1 .. k_max.

    Parameters
    ----------
    ranks : (p,) array_like of int
    k_max : int
        Largest rank, >= 1 (may exceed the number of subjects; the curve then stays at 1).

    Returns
    -------
    (k_max,) ndarray of float64
        Non-decreasing; element ``k - 1`` is the fraction of probes with rank <= k.
    """
    r = _ranks(ranks)
    k_max = check_int(None, "k_max", k_max, low=1)
    counts = np.bincount(np.minimum(r, k_max + 1), minlength=k_max + 2)
    return np.cumsum(counts[1 : k_max + 1]) / r.size


def evaluate(distances, gallery_labels, probe_labels, *, k_max: int = 10) -> dict:
    """All identification scores of one distance matrix, by name.

    Parameters
    ----------
    distances, gallery_labels, probe_labels
        As in `true_rank`: (p, g), (g,) and (p,).
    k_max : int, default 10
        Length of the CMC curve.

    Returns
    -------
    dict
        ``rank1`` (float), ``cmc`` ((k_max,) ndarray), ``n_probes`` and ``n_subjects`` (int).
    """
    ranks = true_rank(distances, gallery_labels, probe_labels)
    return {
        "rank1": rank1(ranks),
        "cmc": cmc(ranks, k_max),
        "n_probes": int(ranks.size),
        "n_subjects": int(np.unique(np.asarray(gallery_labels)).size),
    }


def _grouped(df, rows, cols, correct, how: str) -> pd.DataFrame:
    values = correct_column(df, correct)
    rows = [rows] if isinstance(rows, str) else list(rows)
    cols = [cols] if isinstance(cols, str) else list(cols)
    if not rows and not cols:
        fail(None, "rows", "rows and cols must not both be empty")
    for name, keys in (("rows", rows), ("cols", cols)):
        for key in keys:
            if key not in df.columns:
                fail(None, name, f"column {key!r} not in df")
            if df[key].isna().any():
                fail(None, name, f"column {key!r} has missing values")
    frame = df[rows + cols].assign(_correct=values)
    series = getattr(frame.groupby(rows + cols, observed=True, sort=True)["_correct"], how)()
    if not cols:
        return series.to_frame(correct)
    if not rows:
        return series.to_frame(correct).T
    return series.unstack(cols, fill_value=0 if how == "size" else np.nan)


def accuracy_table(df, rows: Sequence[str], cols: Sequence[str], *, correct="correct"):
    """Mean correctness per (row condition, column condition) cell, e.g. Table 1 of the paper.

    Parameters
    ----------
    df : DataFrame
        One row per probe.
    rows, cols : list of str
        Condition columns for the table's index and columns (a single str is accepted). One of
        them may be empty: the table then has a single column/row named `correct`.
    correct : str, default "correct"
        Boolean (or 0/1) column.

    Returns
    -------
    DataFrame
        Accuracy in [0, 1]; NaN where a cell has no probes. Same layout as `count_table`.
    """
    return _grouped(df, rows, cols, correct, "mean")


def count_table(df, rows: Sequence[str], cols: Sequence[str], *, correct="correct"):
    """Number of probes per cell, with the layout of `accuracy_table` (0 for empty cells)."""
    return _grouped(df, rows, cols, correct, "size").astype(np.int64)


def mcnemar(correct_a, correct_b, *, exact_below: int = 25) -> dict:
    """McNemar's paired test of two recognizers on the same probes.

    Parameters
    ----------
    correct_a, correct_b : (p,) array_like of bool (or 0/1)
        Per-probe correctness of recognizers A and B, paired by position.
    exact_below : int, default 25
        Use the exact binomial test when ``b + c < exact_below``.

    Returns
    -------
    dict
        ``b`` (A right, B wrong), ``c`` (A wrong, B right), ``n`` (pairs), ``statistic``
        (``min(b, c)`` for the exact test, the corrected chi-square otherwise), ``p_value``
        (two-sided) and ``method`` (``"exact"`` or ``"chi2"``). With b = c = 0 the p-value is 1.
    """
    a, b_ = as_bool(correct_a, "correct_a"), as_bool(correct_b, "correct_b")
    if a.ndim != 1:
        fail(None, "correct_a", f"expected 1-D, got shape {a.shape}")
    if b_.shape != a.shape:
        fail(None, "correct_b", f"has length {b_.size}, correct_a has length {a.size}")
    b = int(np.count_nonzero(a & ~b_))
    c = int(np.count_nonzero(~a & b_))
    if b + c < exact_below:
        method = "exact"
        statistic = float(min(b, c))
        p = 1.0 if b + c == 0 else float(stats.binomtest(b, b + c, 0.5).pvalue)
    else:
        method = "chi2"
        statistic = max(abs(b - c) - 1, 0) ** 2 / (b + c)
        p = float(stats.chi2.sf(statistic, 1))
    return dict(b=b, c=c, n=int(a.size), statistic=statistic, p_value=min(p, 1.0), method=method)
