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


def _rates(cell: dict):
    v = cell.get("verification")
    if v is None:
        return None
    return np.asarray(v["roc"]["far"], float), np.asarray(v["roc"]["tar"], float)


def roc_figure(results: dict):
    """ROC curves (TAR against FAR, log FAR), one panel per cell, from results.json."""
    from matplotlib.ticker import NullLocator

    colours = recognizer_colours(results["recognizers"])
    cells = _cells(results)
    fig, axes = _grid(len(cells))
    for ax, (gallery, probe) in zip(axes, cells, strict=False):
        for name, rec in results["recognizers"].items():
            for c in rec["cells"]:
                if (c["gallery"], c["probe"]) == (gallery, probe) and (fr := _rates(c)):
                    eer = c["verification"]["eer"]
                    ax.step(fr[0], fr[1], where="post", color=colours[name], label=name, lw=1.2)
                    ax.plot([eer], [1 - eer], "o", ms=3, color=colours[name])
        ax.set_title(cell_label(gallery, probe), fontsize=9, y=1.0)  # y given: no auto-placing
        ax.grid(alpha=0.3)
    # the panels share their axes: scale, locators and limits are set once for all
    axes[0].set_xscale("log")
    # no minor ticks: eight a decade in every panel are costly to draw
    axes[0].xaxis.set_minor_locator(NullLocator())
    axes[0].set_ylim(0, 1.01)
    for ax in axes[: len(cells)]:
        ax.set_xlabel("false accept rate", fontsize=8)
        ax.set_ylabel("true accept rate", fontsize=8)
        ax.tick_params(labelsize=8)
    _legend(fig, axes, f"{results['experiment']}: ROC per cell (dot: equal error rate)")
    return fig


def det_figure(results: dict):
    """DET curves (FRR against FAR on normal-deviate axes), one panel per cell."""
    from scipy.special import ndtri  # the normal quantile, as scipy.stats.norm.ppf computes it

    colours = recognizer_colours(results["recognizers"])
    cells = _cells(results)
    fig, axes = _grid(len(cells))
    ticks = np.array([1e-3, 1e-2, 0.05, 0.2, 0.5, 0.8, 0.95])
    clip = lambda p: ndtri(np.clip(p, 5e-4, 1 - 5e-4))  # noqa: E731
    for ax, (gallery, probe) in zip(axes, cells, strict=False):
        for name, rec in results["recognizers"].items():
            for c in rec["cells"]:
                if (c["gallery"], c["probe"]) == (gallery, probe) and (fr := _rates(c)):
                    ax.step(
                        clip(fr[0]),
                        clip(1 - fr[1]),
                        where="post",
                        color=colours[name],
                        label=name,
                        lw=1.2,
                    )
        ax.plot(clip(ticks), clip(ticks), color="#999", lw=0.6, ls=":")
        ax.set_title(cell_label(gallery, probe), fontsize=9, y=1.0)  # y given: no auto-placing
        ax.grid(alpha=0.3)
    # the panels share their axes: ticks and limits are set once for all
    axes[0].set_xticks(clip(ticks), [f"{100 * t:g}" for t in ticks])
    axes[0].set_yticks(clip(ticks), [f"{100 * t:g}" for t in ticks])
    axes[0].set_xlim(clip(5e-4), clip(0.99))
    axes[0].set_ylim(clip(5e-4), clip(0.99))
    for ax in axes[: len(cells)]:
        ax.set_xlabel("false accept rate (%)", fontsize=8)
        ax.set_ylabel("false reject rate (%)", fontsize=8)
        ax.tick_params(labelsize=7)
    _legend(fig, axes, f"{results['experiment']}: DET per cell (dotted: FAR = FRR)")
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
