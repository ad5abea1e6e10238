"""Stress-sweep reports: where each recognizer drops below 90 % and 50 %, one figure per axis.

:func:`crossing` finds the severity at which an accuracy curve first drops below a level,
interpolated linearly between the two sweep points around it; :func:`summary_table` gives it
per axis and recognizer; :func:`sweep_figure` draws one axis (accuracy with its interval band
per recognizer above, the convergence rate below); :func:`write_stability` writes
``<axis>.png``/``.svg`` per sweep, ``points.csv`` (every point), ``summary.csv`` and
``summary.md`` (``shbmm stability eval/stability --out reports/stability``).

Conventions
-----------
- Severities are in sweep order, mildest first. The crossing of level L is the first point
  whose accuracy is below L: "below at the mildest" when that is the first point, "not reached"
  when there is none, else the severity where the straight line between it and the point
  before reaches L. Points without probes (NaN accuracy) are skipped.
"""

from __future__ import annotations

import os

import numpy as np
import pandas as pd

from shbmm._util.io import atomic_write, check_output
from shbmm._util.plotting import figure_png, figure_svg, new_figure
from shbmm._util.validation import check_float, fail
from shbmm.reporting.tables import markdown_table

__all__ = ["LEVELS", "crossing", "summary_table", "sweep_figure", "write_stability"]

#: Accuracy levels of the summary table.
LEVELS = (0.9, 0.5)
NOT_REACHED = "not reached"
BELOW_AT_MILDEST = "below at the mildest"


def crossing(severity, accuracy, level: float) -> float | str:
    """The severity at which an accuracy curve first drops below ``level``.

    Parameters
    ----------
    severity : (k,) array_like
        Sweep points, mildest first (monotone).
    accuracy : (k,) array_like
        Accuracy (a share) at each point; NaN points are skipped.
    level : float
        In (0, 1].

    Returns
    -------
    float or str
        The interpolated severity, or ``"not reached"`` / ``"below at the mildest"``.
    """
    level = check_float(None, "level", level, low=0, high=1, low_open=True)
    s, a = np.asarray(severity, dtype=float), np.asarray(accuracy, dtype=float)
    if s.shape != a.shape or s.ndim != 1:
        fail(
            None, "accuracy", f"expected one accuracy per severity, got shapes {s.shape}, {a.shape}"
        )
    keep = np.isfinite(a)
    s, a = s[keep], a[keep]
    if not len(a):
        return NOT_REACHED
    below = np.flatnonzero(a < level)
    if not len(below):
        return NOT_REACHED
    j = int(below[0])
    if j == 0:
        return BELOW_AT_MILDEST
    s0, s1, a0, a1 = s[j - 1], s[j], a[j - 1], a[j]
    return float(s0 + (a0 - level) / (a0 - a1) * (s1 - s0))


def _fmt(value) -> str:
    return value if isinstance(value, str) else f"{value:.3g}"


def summary_table(points: pd.DataFrame, levels=LEVELS) -> pd.DataFrame:
    """Per axis and recognizer: accuracy at the mildest and worst points and the crossings.

    Parameters
    ----------
    points : pandas.DataFrame
        Rows of :func:`shbmm.studies.stability.run_sweep` (one or more sweeps).
    levels : sequence of float
        Accuracy levels (shares).

    Returns
    -------
    pandas.DataFrame
        ``axis, severity, recognizer, mildest, worst`` (accuracy %, with their severities) and
        ``below <L> %`` per level (a severity as text, or the words of :func:`crossing`).
    """
    rows = []
    for (_, rec), grp in points.groupby(["sweep", "recognizer"], sort=False):
        grp = grp.sort_values("point")
        s, a = grp["severity"].to_numpy(float), grp["accuracy"].to_numpy(float)
        ok = np.isfinite(a)
        row = {
            "axis": grp["axis"].iloc[0],
            "severity": grp["severity_label"].iloc[0],
            "recognizer": rec,
        }
        if ok.any():
            first, last = np.flatnonzero(ok)[[0, -1]]
            row["mildest"] = f"{100 * a[first]:.1f} at {_fmt(s[first])}"
            row["worst"] = f"{100 * a[last]:.1f} at {_fmt(s[last])}"
        else:
            row["mildest"] = row["worst"] = "no probes"
        for level in levels:
            row[f"below {100 * level:g} %"] = _fmt(crossing(s, a, level)) if ok.any() else "–"
        rows.append(row)
    return pd.DataFrame(rows)


def sweep_figure(points: pd.DataFrame):
    """Figure of one sweep: rank-1 accuracy (%) with its 95 % interval band per recognizer
    (the 90 % and 50 % levels dotted), and the fits' convergence rate, against severity."""
    fig, (ax, bx) = new_figure(
        2, 1, figsize=(6.0, 4.6), sharex=True, gridspec_kw={"height_ratios": [3, 1.2]}
    )
    for i, (rec, grp) in enumerate(points.groupby("recognizer", sort=False)):
        grp = grp.sort_values("point")
        grp = grp[np.isfinite(grp["accuracy"].to_numpy(float))]
        if grp.empty:
            continue
        x, c = grp["severity"].to_numpy(float), f"C{i % 10}"
        ax.fill_between(x, 100 * grp["ci_low"], 100 * grp["ci_high"], color=c, alpha=0.15, lw=0)
        ax.plot(x, 100 * grp["accuracy"], marker="o", ms=3.5, color=c, label=rec)
    for level in LEVELS:
        ax.axhline(100 * level, color="0.5", ls=":", lw=0.8)
    ax.set_ylim(-2, 102)
    ax.set_ylabel("rank-1 accuracy (%)")
    first = points.iloc[0]
    ax.set_title(f"{first['axis']} ({first['sweep']})", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=6.5, loc="best")
    conv = points.groupby("point", sort=True)[["severity", "converged"]].first()
    bx.plot(conv["severity"], 100 * conv["converged"], marker="s", ms=3, color="k")
    bx.set_ylim(-5, 105)
    bx.set_ylabel("converged (%)", fontsize=8)
    bx.set_xlabel(first["severity_label"])
    bx.grid(alpha=0.3)
    if first["scale"] == "log":
        bx.set_xscale("log")
    fig.subplots_adjust(left=0.11, right=0.97, top=0.93, bottom=0.11, hspace=0.08)
    return fig


def write_stability(points: pd.DataFrame, out: str | os.PathLike, *, command: str = "") -> dict:
    """Write ``<sweep>.png`` and ``.svg`` per sweep, ``points.csv``, ``summary.csv`` and
    ``summary.md`` under ``out``; returns ``{name: path}``."""
    out = check_output(out, key="out")
    paths = {}
    for name, grp in points.groupby("sweep", sort=False):
        fig = sweep_figure(grp)
        paths[f"{name}.png"] = atomic_write(out / f"{name}.png", figure_png(fig))
        paths[f"{name}.svg"] = atomic_write(out / f"{name}.svg", figure_svg(fig))
    table = summary_table(points)
    paths["points.csv"] = atomic_write(out / "points.csv", points.to_csv(index=False))
    paths["summary.csv"] = atomic_write(out / "summary.csv", table.to_csv(index=False))
    md = (
        "# Stability: where each recognizer drops below 90 % and 50 % rank-1 accuracy\n\n"
        + markdown_table(table, index=False)
        + "\n\n"
        "Crossings interpolated linearly between sweep points; accuracy is pooled over each "
        "point's probes (interval: subject bootstrap, `points.csv`).\n"
    )
    if command:
        md += f"\nRegenerate with `{command}`.\n"
    paths["summary.md"] = atomic_write(out / "summary.md", md)
    return paths
