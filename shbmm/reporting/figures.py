"""The report's figures: CMC, ROC and DET per cell, accuracy per probe illumination.

Every figure gives a recognizer the same colour (:func:`recognizer_colours`, in the order of
results.json), has a title and labelled axes, and is drawn without pyplot
(:mod:`shbmm._util.plotting`). Curves are drawn per cell, so each recognizer's curve in a panel
is over exactly the probes of that cell (a same-pose recognizer simply has no curve in the
cross-pose panels).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from shbmm._util.plotting import new_figure

if TYPE_CHECKING:  # imported where used: the figure worker draws ROC and DET without them
    import pandas as pd

__all__ = [
    "cell_label",
    "cmc_figure",
    "det_figure",
    "illumination_figure",
    "recognizer_colours",
    "roc_figure",
    "score_curves",
    "verification_curves",
]

_PALETTE = [
    "#1f77b4",
    "#d62728",
    "#2ca02c",
    "#ff7f0e",
    "#9467bd",
    "#8c564b",
    "#e377c2",
    "#7f7f7f",
    "#bcbd22",
    "#17becf",
]  # matplotlib's tab10, red second


def recognizer_colours(names) -> dict[str, str]:
    """One colour per recognizer, by position in ``names`` (results.json order), cycling."""
    return {n: _PALETTE[i % len(_PALETTE)] for i, n in enumerate(dict.fromkeys(names))}


def _value(key: str, v) -> str:
    return f"{key} {v}" if isinstance(v, int | float | np.integer) else str(v)


def cell_label(gallery: dict, probe: dict) -> str:
    """``'frontal → side'``; a number is named by its condition (``'frontal → subset 3'``)."""
    g = ", ".join(_value(k, v) for k, v in gallery.items()) or "all"
    p = ", ".join(_value(k, v) for k, v in probe.items()) or "all"
    return f"{g} → {p}"


def _cells(results: dict) -> list[tuple[dict, dict]]:
    """The distinct (gallery, probe) cells over all recognizers, in first-seen order."""
    seen = {}
    for rec in results["recognizers"].values():
        for c in rec["cells"]:
            seen.setdefault(cell_label(c["gallery"], c["probe"]), (c["gallery"], c["probe"]))
    return list(seen.values())


def _grid(n: int, *, width: float = 3.0, height: float = 2.5, sharey: bool = True):
    cols = min(n, 3)
    rows = -(-n // cols)
    fig, axes = new_figure(
        rows,
        cols,
        figsize=(width * cols + 0.4, height * rows + 0.9),
        squeeze=False,
        sharex=True,
        sharey=sharey,
    )
    for ax in axes.ravel()[n:]:
        ax.set_visible(False)
    return fig, axes.ravel()


def _legend(fig, axes, title: str) -> None:
    handles = {}
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            handles.setdefault(lab, h)
    fig.suptitle(title, fontsize=11)
    fig.legend(
        list(handles.values()),
        list(handles),
        loc="lower center",
        ncol=min(4, len(handles)),
        fontsize=8,
        frameon=False,
    )
    # margins in inches for the 8-pt labels, the legend's rows and the title: a fixed layout,
    # where tight_layout measured every tick label of every panel (slow)
    w, h = fig.get_size_inches()
    legend_rows = -(-len(handles) // 4)
    fig.subplots_adjust(
        left=0.62 / w,
        right=1 - 0.12 / w,
        top=1 - 0.55 / h,
        bottom=(0.5 + 0.2 * legend_rows) / h,
        wspace=0.32,
        hspace=0.5,
    )


def _select(text: dict, n: int, gallery: dict, probe: dict) -> np.ndarray:
    """Rows of a cell; ``text`` maps condition columns to their values as strings."""
    mask = np.ones(n, bool)
    for prefix, conds in (("gallery_", gallery), ("probe_", probe)):
        for k, v in conds.items():
            mask &= text[prefix + k] == str(v)
    return mask


def cmc_figure(results: dict, per_probe: pd.DataFrame, k_max: int = 10):
    """CMC curves, one panel per cell, one curve per recognizer that has the cell.

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.ticker import MaxNLocator

    colours = recognizer_colours(results["recognizers"])
    cells = _cells(results)
    fig, axes = _grid(len(cells), sharey=False)  # each panel's own range: curves not squeezed
    cols = {f"{p}{k}" for g, pr in cells for p, d in (("gallery_", g), ("probe_", pr)) for k in d}
    text = {c: per_probe[c].astype(str).to_numpy() for c in cols}
    for ax, (gallery, probe) in zip(axes, cells, strict=False):
        sel = per_probe[_select(text, len(per_probe), gallery, probe)]
        low = 1.0
        for name, g in sel.groupby("recognizer", sort=False):
            r = g["rank"].to_numpy()
            k = np.arange(1, min(k_max, int(g["subject"].nunique())) + 1)
            curve = (r[:, None] <= k).mean(0)
            low = min(low, curve[0])
            ax.plot(k, curve, marker="o", ms=3, lw=1.2, color=colours[name], label=name)
        ax.set_title(cell_label(gallery, probe), fontsize=9, y=1.0)  # y given: no auto-placing
        ax.grid(alpha=0.3)
        ax.set_ylim(max(0.0, low - 0.08 * (1 - low) - 0.01), 1.0 + 0.04 * (1 - low) + 0.002)
        ax.set_xlabel("rank", fontsize=8)
        ax.set_ylabel("identification rate", fontsize=8)
        ax.tick_params(labelsize=8)
    axes[0].xaxis.set_major_locator(MaxNLocator(integer=True))  # shared by every panel
    _legend(fig, axes, f"{results['experiment']}: CMC per cell (gallery → probe)")
    return fig


def score_curves(results: dict, per_probe: pd.DataFrame, folder) -> dict | None:
    """The ROC and DET of every cell from the run's kept scores (:func:`verification_curves`
    of its genuine and impostor scores), or None when ``folder`` holds no scores of this
    results document.

    Why here: results.json keeps only a 17-point ROC grid; the curves need the scores, read
    where the report is written and reduced to their corners before they go to the figure
    worker.

    Parameters
    ----------
    results : dict
        A results.json document with ``scores`` (file name and, from newer runs, checksum).
    per_probe : pandas.DataFrame
        Its per-probe rows (``recognizer``, ``split``, ``probe`` and the cell columns): which
        cell each scored probe counts in.
    folder : path-like
        The run folder holding the scores file.

    Returns
    -------
    dict or None
        As :func:`verification_curves`; None without a scores file, or with one whose
        checksum is not the one results.json names (the scores of another run).
    """
    from pathlib import Path

    from shbmm.scoring.scores import cell_scores, load_scores, scores_checksum

    meta = results.get("scores")
    path = Path(folder) / meta["file"] if meta else None
    if path is None or not path.is_file():
        return None
    if meta.get("sha256") is not None and scores_checksum(path) != meta["sha256"]:
        return None
    cells = [c for rec in results["recognizers"].values() for c in rec["cells"]]
    if not cells:
        return {}
    keys = [f"gallery_{k}" for k in cells[0]["gallery"]]
    keys += [f"probe_{k}" for k in cells[0]["probe"]]
    blocks, images = load_scores(path)
    by_cell = cell_scores(blocks, images, per_probe, keys)
    pairs = {}
    for name, rec in results["recognizers"].items():
        for c in rec["cells"]:
            key = "\x1f".join(map(str, [*c["gallery"].values(), *c["probe"].values()]))
            parts = by_cell.get((name, key), [])
            gen = np.concatenate([g for _, g, _ in parts]) if parts else np.array([])
            imp = np.concatenate([i for _, _, i in parts]) if parts else np.array([])
            if gen.size and imp.size:
                pairs[(name, cell_label(c["gallery"], c["probe"]))] = (gen, imp)
    return verification_curves(pairs)


def verification_curves(pairs: dict) -> dict:
    """ROC and DET operating points of score sets, by scikit-learn, and their TAR at FAR
    0.1 / 0.01 / 0.001.

    Why: every operating point the scores have (corners only: collinear points dropped), so
    the figures are the data's own staircase, small enough to send to the figure worker.

    Parameters
    ----------
    pairs : dict
        key -> ``(genuine, impostor)``, 1-D arrays of similarities (higher is more alike;
        accepted when ``>=`` the threshold), both non-empty.

    Returns
    -------
    dict
        key -> ``{"roc": (far, tar), "det": (far, frr), "points": ((f, tar or None), ...)}``:
        ``roc`` from :func:`sklearn.metrics.roc_curve` ((k,) arrays from FAR = TAR = 0, its
        corners), ``det`` the same corners as ``(far, 1 - tar)``, FAR decreasing (what
        ``det_curve`` gives, whose ``drop_intermediate`` needs scikit-learn 1.7; the declared
        minimum is 1.3), ``points`` the TAR at each of
        :data:`~shbmm.scoring.verification.FAR_LEVELS` (:func:`~shbmm.scoring.verification.
        tar_at_far`), None where not measurable.
    """
    from sklearn.metrics import roc_curve

    from shbmm.scoring.verification import FAR_LEVELS, tar_at_far

    out = {}
    for key, (gen, imp) in pairs.items():
        gen, imp = np.asarray(gen, float).ravel(), np.asarray(imp, float).ravel()
        y = np.r_[np.ones(gen.size, bool), np.zeros(imp.size, bool)]
        s = np.r_[gen, imp]
        far, tar, _ = roc_curve(y, s, drop_intermediate=True)
        dfar, dfrr = far[::-1], 1.0 - tar[::-1]
        points = []
        for f in FAR_LEVELS:
            t = tar_at_far(gen, imp, f)
            points.append((f, None if np.isnan(t) else t))
        out[key] = {"roc": (far, tar), "det": (dfar, dfrr), "points": tuple(points)}
    return out


def _rates(cell: dict):
    """The stored ROC grid of a cell, its unmeasurable points (null) left out; None without."""
    v = cell.get("verification")
    if v is None:
        return None
    far = np.asarray(v["roc"]["far"], float)
    tar = np.array([np.nan if t is None else t for t in v["roc"]["tar"]], float)
    keep = np.isfinite(tar)
    return far[keep], tar[keep]


def _stored_points(cell: dict) -> tuple:
    """``((far level, tar or None), ...)`` of a cell's results.json ``tar_at_far``."""
    return tuple((float(f), t) for f, t in cell["verification"]["tar_at_far"].items())


def _panels(results: dict, curves: dict | None):
    """(axes index, recognizer, cell, curve or None) of every curve to draw: from ``curves``
    where given, else every cell with stored verification metrics."""
    cells = _cells(results)
    for k, (gallery, probe) in enumerate(cells):
        label = cell_label(gallery, probe)
        for name, rec in results["recognizers"].items():
            for c in rec["cells"]:
                if (c["gallery"], c["probe"]) != (gallery, probe) or "verification" not in c:
                    continue
                if curves is None:
                    yield k, name, c, None
                elif (name, label) in curves:
                    yield k, name, c, curves[(name, label)]


def roc_figure(results: dict, curves: dict | None = None):
    """ROC curves (TAR against FAR, log FAR), one panel per cell, with the TAR at FAR 0.1 /
    0.01 / 0.001 marked where measurable.

    Parameters
    ----------
    results : dict
        A results.json document (its cells, EERs and, without ``curves``, its ROC grid).
    curves : dict, optional
        (recognizer, :func:`cell_label`) -> the curves of :func:`verification_curves` (of
        the kept scores: every operating point). Without, the coarse 17-point grid of
        results.json is drawn as a staircase, its unmeasurable points left out.

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.ticker import NullLocator

    colours = recognizer_colours(results["recognizers"])
    cells = _cells(results)
    fig, axes = _grid(len(cells))
    for k, name, c, cv in _panels(results, curves):
        ax, col = axes[k], colours[name]
        if cv is None:
            fr = _rates(c)
            ax.step(fr[0], fr[1], where="post", color=col, label=name, lw=1.2)
            points = _stored_points(c)
        else:  # corners joined by lines: the exact staircase (FAR 0 is masked on the log axis)
            ax.plot(*cv["roc"], color=col, label=name, lw=1.2)
            points = cv["points"]
        ops = [(f, t) for f, t in points if t is not None]
        if ops:
            ax.plot(*zip(*ops, strict=True), ls="none", marker="s", ms=3.5, mfc="none", color=col)
        eer = c["verification"]["eer"]
        ax.plot([eer], [1 - eer], "o", ms=3, color=col)
    for ax, (gallery, probe) in zip(axes, cells, strict=False):
        ax.set_title(cell_label(gallery, probe), fontsize=9, y=1.0)  # y given: no auto-placing
        ax.grid(alpha=0.3)
    # the panels share their axes: scale, locators and limits are set once for all; FAR 0
    # has no place on a log axis: masked, not clipped to a flat tail at the left edge
    axes[0].set_xscale("log", nonpositive="mask")
    # no minor ticks: eight a decade in every panel are costly to draw
    axes[0].xaxis.set_minor_locator(NullLocator())
    axes[0].set_ylim(0, 1.01)
    for ax in axes[: len(cells)]:
        ax.set_xlabel("false accept rate", fontsize=8)
        ax.set_ylabel("true accept rate", fontsize=8)
        ax.tick_params(labelsize=8)
    _legend(
        fig,
        axes,
        f"{results['experiment']}: ROC per cell (dot: EER; square: FAR 0.1 / 0.01 / 0.001)",
    )
    return fig


#: Rates a DET axis may label (per cent), those inside its limits shown.
_DET_TICKS = (1e-5, 1e-4, 1e-3, 1e-2, 0.05, 0.2, 0.5, 0.8, 0.95, 0.99, 0.999)


def det_figure(results: dict, curves: dict | None = None):
    """DET curves (FRR against FAR on normal-deviate axes, ticks in %), one panel per cell,
    with the operating points at FAR 0.1 / 0.01 / 0.001 marked where measurable.

    Why probit axes: two normal score distributions give a straight line, and the low-FAR
    end, where verification is used, is not squeezed into a corner.

    Parameters
    ----------
    results : dict
        A results.json document.
    curves : dict, optional
        As :func:`roc_figure`. Each curve is drawn over its operating points with both rates
        in (0, 1) only: a rate of 0 lies at minus infinity, so nothing is drawn beyond the
        data. Without, the stored grid.

    Returns
    -------
    matplotlib.figure.Figure
    """
    from scipy.special import ndtri  # the normal quantile, as scipy.stats.norm.ppf computes it

    colours = recognizer_colours(results["recognizers"])
    cells = _cells(results)
    fig, axes = _grid(len(cells))
    lo, hi = 0.05, 0.95  # the rates the axes cover at least, widened to the data's
    for k, name, c, cv in _panels(results, curves):
        ax, col = axes[k], colours[name]
        if cv is None:
            far, tar = _rates(c)
            far, frr, points = far, 1 - tar, _stored_points(c)
        else:
            (far, frr), points = cv["det"], cv["points"]
        x, y = ndtri(np.asarray(far, float)), ndtri(np.asarray(frr, float))
        keep = np.isfinite(x) & np.isfinite(y)
        if cv is None:
            ax.step(x[keep], y[keep], where="post", color=col, label=name, lw=1.2)
        else:
            ax.plot(x[keep], y[keep], color=col, label=name, lw=1.2)
        ops = [(f, 1 - t) for f, t in points if t is not None and 0 < 1 - t < 1]
        if ops:
            f, r = np.array(ops).T
            ax.plot(ndtri(f), ndtri(r), ls="none", marker="s", ms=3.5, mfc="none", color=col)
        rates = np.r_[np.asarray(far)[keep], np.asarray(frr)[keep]]
        if rates.size:
            lo, hi = min(lo, rates.min()), max(hi, rates.max())
    ticks = np.array([t for t in _DET_TICKS if lo <= t <= hi] or [0.5])
    for ax, (gallery, probe) in zip(axes, cells, strict=False):
        ax.plot(ndtri(ticks[[0, -1]]), ndtri(ticks[[0, -1]]), color="#999", lw=0.6, ls=":")
        ax.set_title(cell_label(gallery, probe), fontsize=9, y=1.0)  # y given: no auto-placing
        ax.grid(alpha=0.3)
    # the panels share their axes: ticks and limits are set once for all, in probit units
    limits = (ndtri(lo) - 0.25, ndtri(hi) + 0.25)
    axes[0].set_xticks(ndtri(ticks), [f"{100 * t:g}" for t in ticks])
    axes[0].set_yticks(ndtri(ticks), [f"{100 * t:g}" for t in ticks])
    axes[0].set_xlim(*limits)
    axes[0].set_ylim(*limits)
    for ax in axes[: len(cells)]:
        ax.set_xlabel("false accept rate (%)", fontsize=8)
        ax.set_ylabel("false reject rate (%)", fontsize=8)
        ax.tick_params(labelsize=7)
    _legend(
        fig,
        axes,
        f"{results['experiment']}: DET per cell (dotted: FAR = FRR; square: FAR 0.1 / 0.01 / "
        "0.001)",
    )
    return fig


def _categories(per_probe: pd.DataFrame) -> pd.Series:
    """Each probe's category: its light, or 'multi-light' for every weighted sum."""
    import pandas as pd

    kind = per_probe.get("probe_kind", pd.Series("single", index=per_probe.index))
    return per_probe["probe_illumination"].astype(str).where(kind != "multi", "multi-light")


def _subsets(per_probe: pd.DataFrame, cats: pd.Series) -> dict:
    """Category -> probe subset (of its last probe, as ``dict(zip(cats, subsets))``)."""
    import pandas as pd

    last = pd.DataFrame(
        {"cat": cats.to_numpy(), "subset": per_probe["probe_subset"].to_numpy()}
    ).drop_duplicates("cat", keep="last")
    return dict(zip(last["cat"], last["subset"], strict=True))


def _order(per_probe: pd.DataFrame, cats: pd.Series, order: list[str] | None) -> list[str]:
    """Lights in rig order (by subset first where the rig has subsets), multi-light last."""
    present = list(cats.unique())  # in order of appearance, as dict.fromkeys
    rank = {n: i for i, n in enumerate(order or sorted(present))}
    subset = _subsets(per_probe, cats) if "probe_subset" in per_probe else {}
    key = lambda n: (n == "multi-light", subset.get(n, 0), rank.get(n, len(rank)), n)  # noqa: E731
    return sorted(present, key=key)


def illumination_figure(results: dict, per_probe: pd.DataFrame, order: list[str] | None = None):
    """Rank-1 accuracy per probe light, one marker per recognizer (no lines: the lights are
    categories), pooled over the cells each recognizer has; multi-light sums are one category.

    Parameters
    ----------
    results : dict
    per_probe : pandas.DataFrame
    order : list of str, optional
        The rig's illumination names in rig order (else sorted by name).
    """
    colours = recognizer_colours(results["recognizers"])
    cats = _categories(per_probe)
    names = _order(per_probe, cats, order)
    acc = per_probe.groupby([cats.rename("cat"), "recognizer"], sort=False)["correct"].mean()
    ran = set(per_probe["recognizer"].unique())
    recs = [r for r in colours if r in ran]
    fig, ax = new_figure(figsize=(max(6.0, 0.24 * len(names) + 2.0), 3.8))
    x = np.arange(len(names))
    width = 0.7 / max(len(recs), 1)
    for i, name in enumerate(recs):
        y = acc.xs(name, level="recognizer").reindex(names).to_numpy()
        n_cells = len(results["recognizers"][name]["cells"])
        ax.plot(
            x + (i - (len(recs) - 1) / 2) * width,
            y,
            ls="none",
            marker="o",
            ms=4,
            color=colours[name],
            label=f"{name} ({n_cells} cells)",
        )
    if "probe_subset" in per_probe and per_probe["probe_subset"].gt(0).all():
        sub = _subsets(per_probe, cats)
        for i, n in enumerate(names):
            if sub.get(n, 0) % 2 == 0:
                ax.axvspan(i - 0.5, i + 0.5, color="#000", alpha=0.04, lw=0)
        for k in sorted(set(sub.values())):
            at = [i for i, n in enumerate(names) if sub.get(n) == k]
            ax.text(np.mean(at), 1.08, f"subset {k}", ha="center", va="center", fontsize=8)
        ax.set_xlabel("probe light, by subset (shaded: subsets 2 and 4)", fontsize=9)
    else:
        ax.set_xlabel(
            "probe light (rig order; all weighted sums pooled as multi-light)", fontsize=9
        )
    ax.set_xticks(x, names, rotation=90, fontsize=8)
    ax.set_xlim(-0.6, len(names) - 0.4)
    ax.set_ylim(-0.02, 1.14 if ax.texts else 1.02)
    ax.set_ylabel("rank-1 accuracy", fontsize=9)
    ax.tick_params(axis="y", labelsize=8)
    ax.grid(alpha=0.3, axis="y")
    ax.set_title(f"{results['experiment']}: rank-1 accuracy per probe light", fontsize=11)
    ax.legend(fontsize=8, loc="lower left", frameon=True)
    fig.tight_layout()
    return fig
