"""The speed-accuracy chart: rank-1 accuracy against time per probe, one point per recognizer.

Conventions
-----------
- **x** is a recognizer's ``timing.ms_per_probe`` (:mod:`shbmm.scoring.timing`: the probe's
  features, its fit included where they come from it, plus matching against the enrolled
  gallery), on a log scale.
- **y** is rank-1 accuracy pooled over *all* the probes the recognizer ran on in the run (every
  cell), with its 95 % subject-bootstrap interval (:func:`~shbmm.scoring.metrics.bootstrap_ci`,
  the report's ``bootstrap`` and ``seed``). A recognizer that ran on fewer probes than others
  (a same-pose one, de-lit NN, in a cross-pose run) says how many in its label: its accuracy
  is over fewer, easier probes.
- The **Pareto front** joins the points that no other point beats on both axes (no faster
  point is as accurate), as a step line.
- **Labels** are placed greedily so that no two labels' boxes (and no label and marker) overlap
  (:func:`place_labels`); a label moved away from its point gets a leader line.
- A run of several model sizes passes one row per (recognizer, model) to
  :func:`speed_accuracy_figure` with the model in the label.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from shbmm._util.plotting import DPI, new_figure
from shbmm.reporting.figures import recognizer_colours

__all__ = ["pareto_front", "place_labels", "speed_accuracy_figure", "speed_points"]

_DIRECTIONS = np.array([(1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (-1, 1), (1, -1), (-1, -1)])
_RADII = (5.0, 12.0, 22.0, 34.0, 48.0, 64.0)  # points
#: A label's background: lines and error bars behind it do not strike it through.
_BOX = {"boxstyle": "square,pad=0.1", "fc": "white", "ec": "none", "alpha": 0.85}


def speed_points(
    results: dict, per_probe: pd.DataFrame, *, n_boot: int = 1000, seed: int = 0
) -> pd.DataFrame:
    """One row per recognizer of a run: what the chart plots.

    Parameters
    ----------
    results : dict
        results.json document (its recognizers' ``timing``).
    per_probe : pandas.DataFrame
        The run's per-probe rows (``recognizer, subject, correct``).
    n_boot, seed : int
        Of the subject bootstrap.

    Returns
    -------
    pandas.DataFrame
        ``label, recognizer, ms_per_probe, accuracy, lo, hi, n_probes``; ``ms_per_probe`` falls
        back to ``fit_ms_per_image + match_ms_per_probe`` for a file without stage times.
    """
    from shbmm.scoring.intervals import bootstrap_ci  # SciPy: not needed to draw the chart

    rows = []
    for name, rec in results["recognizers"].items():
        g = per_probe[per_probe["recognizer"] == name]
        if g.empty:
            continue
        t = rec["timing"]
        ms = t.get("ms_per_probe", t["fit_ms_per_image"] + t["match_ms_per_probe"])
        lo, hi = bootstrap_ci(g, n_boot=n_boot, seed=seed)
        rows.append(
            {
                "label": name,
                "recognizer": name,
                "ms_per_probe": float(ms),
                "accuracy": float(g["correct"].mean()),
                "lo": float(lo),
                "hi": float(hi),
                "n_probes": len(g),
            }
        )
    out = pd.DataFrame(
        rows, columns=["label", "recognizer", "ms_per_probe", "accuracy", "lo", "hi", "n_probes"]
    )
    fewer = out["n_probes"] < out["n_probes"].max()  # a same-pose recognizer on a cross-pose run
    out.loc[fewer, "label"] += [f" ({n} probes)" for n in out.loc[fewer, "n_probes"]]
    return out


def pareto_front(ms, accuracy) -> np.ndarray:
    """Indices of the points on the speed-accuracy Pareto front, fastest first.

    A point is on the front when every faster point (smaller ``ms``) is less accurate; of
    equally fast points only the most accurate one can be.

    Parameters
    ----------
    ms, accuracy : (k,) array_like

    Returns
    -------
    (f,) ndarray of int

    Examples
    --------
    >>> pareto_front([1.0, 2.0, 3.0, 4.0], [0.5, 0.4, 0.9, 0.9]).tolist()
    [0, 2]
    """
    ms, acc = np.asarray(ms, float), np.asarray(accuracy, float)
    order = np.lexsort((-acc, ms))  # by time, the most accurate first among equal times
    best = np.maximum.accumulate(acc[order])
    prev = np.concatenate([[-np.inf], best[:-1]])
    return order[acc[order] > prev]


def _overlap(box, boxes) -> float:
    """Total intersection area of ``box`` (x0, y0, x1, y1) with each row of ``boxes``."""
    if not len(boxes):
        return 0.0
    b = np.asarray(boxes)
    w = np.minimum(box[2], b[:, 2]) - np.maximum(box[0], b[:, 0])
    h = np.minimum(box[3], b[:, 3]) - np.maximum(box[1], b[:, 1])
    return float((np.clip(w, 0, None) * np.clip(h, 0, None)).sum())


def place_labels(ax, x, y, labels, *, fontsize: float = 8, colours=None) -> list:
    """Annotate points so that no label overlaps another label, a marker or the axes' edge.

    Each label tries, in order, offsets of growing radius in eight directions around its
    point and takes the first free one (else the one with the least overlap); labels are
    placed from the most crowded point out. Call it after the axes' limits and scales are set.

    Parameters
    ----------
    ax : matplotlib.axes.Axes
    x, y : (k,) array_like
        Data coordinates of the points.
    labels : sequence of str
    fontsize : float
    colours : sequence of str, optional
        Text colour per label.

    Returns
    -------
    list of matplotlib.text.Annotation
        In the order of ``labels``.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    fig = ax.figure
    renderer = FigureCanvasAgg(fig).get_renderer()  # this figure's own canvas, no pyplot
    pts = ax.transData.transform(np.column_stack([x, y]).astype(float))
    scale = fig.dpi / 72.0  # points -> pixels
    pad = 3.0 * scale
    markers = [(px - pad, py - pad, px + pad, py + pad) for px, py in pts]
    frame = ax.get_window_extent(renderer)
    crowd = np.argsort([-(np.hypot(*(pts - p).T) < 60 * scale).sum() for p in pts], kind="stable")
    placed, out = [], [None] * len(labels)
    for i in crowd:
        best = None
        for r in _RADII:
            for dx, dy in _DIRECTIONS:
                off = np.array([dx, dy], float) / np.hypot(dx, dy) * r
                ha = "left" if dx > 0 else "right" if dx < 0 else "center"
                va = "bottom" if dy > 0 else "top" if dy < 0 else "center"
                ann = ax.annotate(
                    labels[i],
                    (x[i], y[i]),
                    xytext=tuple(off),
                    textcoords="offset points",
                    ha=ha,
                    va=va,
                    fontsize=fontsize,
                    color=None if colours is None else colours[i],
                    zorder=5,
                    bbox=_BOX,
                )
                bb = ann.get_window_extent(renderer)
                box = (bb.x0 - 1, bb.y0 - 1, bb.x1 + 1, bb.y1 + 1)
                outside = (
                    max(frame.x0 - box[0], 0)
                    + max(box[2] - frame.x1, 0)
                    + max(frame.y0 - box[1], 0)
                    + max(box[3] - frame.y1, 0)
                )
                cost = _overlap(box, placed) + _overlap(box, markers) + 1e3 * outside
                if best is None or cost < best[0]:
                    if best is not None:
                        best[1].remove()
                    best = (cost, ann, box, r)
                else:
                    ann.remove()
                if cost == 0:
                    break
            if best[0] == 0:
                break
        _, ann, box, r = best
        if r > _RADII[0]:  # far from its point: the same text, with a leader line
            ann.remove()
            ann = ax.annotate(
                ann.get_text(),
                (x[i], y[i]),
                xytext=ann.xyann,
                textcoords="offset points",
                ha=ann.get_ha(),
                va=ann.get_va(),
                fontsize=fontsize,
                color=ann.get_color(),
                zorder=5,
                bbox=_BOX,
                arrowprops={
                    "arrowstyle": "-",
                    "color": "#999999",
                    "lw": 0.6,
                    "shrinkA": 0,
                    "shrinkB": 2,
                },
            )
        placed.append(box)
        out[i] = ann
    return out


def speed_accuracy_figure(points: pd.DataFrame, *, title: str = ""):
    """The chart: accuracy (with interval) against time per probe, Pareto front, labels.

    Parameters
    ----------
    points : pandas.DataFrame
        ``label, ms_per_probe, accuracy, lo, hi`` (:func:`speed_points`), optionally
        ``recognizer`` (the colour; else the label).
    title : str

    Returns
    -------
    matplotlib.figure.Figure
    """
    fig, ax = new_figure(figsize=(7.5, 4.8))
    fig.set_dpi(DPI)
    if points.empty:
        ax.text(0.5, 0.5, "no recognizer results", ha="center", va="center", transform=ax.transAxes)
        return fig
    key = points["recognizer"] if "recognizer" in points else points["label"]
    colours = recognizer_colours(key)
    ms = points["ms_per_probe"].to_numpy(float)
    acc, lo, hi = (points[c].to_numpy(float) for c in ("accuracy", "lo", "hi"))
    for j in range(len(points)):
        c = colours[key.iloc[j]]
        ax.errorbar(
            ms[j],
            acc[j],
            yerr=[[acc[j] - lo[j]], [hi[j] - acc[j]]],
            fmt="o",
            ms=5,
            color=c,
            ecolor=c,
            elinewidth=1,
            capsize=2,
            zorder=3,
        )
    front = pareto_front(ms, acc)
    fx, fy = ms[front], acc[front]
    ax.step(
        np.r_[fx, fx[-1] * 3],
        np.r_[fy, fy[-1]],
        where="post",
        ls="--",
        lw=1,
        color="#555555",
        zorder=2,
    )
    ax.set_xscale("log")
    span = max(np.log10(ms.max() / ms.min()), 0.5)
    ax.set_xlim(ms.min() / 10 ** (0.25 * span), ms.max() * 10 ** (0.25 * span))
    low = max(0.0, float(lo.min()) - 0.12 * max(1.0 - lo.min(), 0.05))
    ax.set_ylim(low, 1.0 + 0.1 * (1.0 - low))
    ax.grid(alpha=0.3, which="both")
    ax.set_xlabel(
        "time per probe, ms (log): features (fit included where needed) + matching", fontsize=9
    )
    ax.set_ylabel("rank-1 accuracy, all probes (95 % CI)", fontsize=9)
    ax.set_title(f"{title or 'Speed against accuracy'} (dashed: Pareto front)", fontsize=10)
    fig.subplots_adjust(left=0.1, right=0.97, top=0.92, bottom=0.12)
    place_labels(ax, ms, acc, list(points["label"]), colours=[colours[k] for k in key])
    return fig
