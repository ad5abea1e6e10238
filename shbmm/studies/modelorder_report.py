"""The model-order sweep's table (CSV, Markdown) and figures, and the note a run with
``[model] auto`` adds to its report (:mod:`shbmm.studies.modelorder`)."""

from __future__ import annotations

import os

import numpy as np
import pandas as pd

from shbmm._util.io import atomic_write, check_output
from shbmm._util.plotting import figure_png, figure_svg, new_figure
from shbmm.reporting.figures import recognizer_colours
from shbmm.reporting.speed import speed_accuracy_figure
from shbmm.reporting.tables import markdown_table
from shbmm.studies.modelorder import auto_axes, choose, scene_pinned

__all__ = [
    "auto_note",
    "model_order_figures",
    "model_order_points",
    "speed_accuracy",
    "write_model_order",
]

#: How a point's label names its setting's axis.
_SHORT = {
    "order": "order",
    "n_beta": "β",
    "n_alpha": "α",
    "resolution": "mesh",
    "exemplars": "exemplars",
    "image": "image",
}


def auto_note(choice: dict) -> str:
    """One Markdown paragraph on a choice (the run's report)."""
    d = choice["default"]
    text = (
        f"**Model chosen by `[model] auto`** on held-out subjects "
        f"{choice['held_out_subjects'][0]}–{choice['held_out_subjects'][-1]} "
        f"(`{choice['sweep']}`, {choice['recognizer']}, tolerance "
        f"{100 * choice['tolerance']:.1f} points): {choice['setting']}, "
        f"{choice['parameters']:,} parameters, held-out accuracy "
        f"{100 * choice['accuracy']:.2f} %, {100 * choice['margin']:.2f} points below the "
        f"best ({choice['best']['setting']}, {100 * choice['best']['accuracy']:.2f} %)"
    )
    if d is not None:
        text += f"; the default model: {d['parameters']:,} parameters, {100 * d['accuracy']:.2f} %"
    return text + "."


def _axis_rows(table: pd.DataFrame, axis: str) -> pd.DataFrame:
    return table[table["axis"] == axis].sort_values(["parameters", "value"], kind="stable")


def model_order_figures(table: pd.DataFrame):
    """Two figures, one panel per axis, x = model parameters (millions; the image axis: the
    image side in pixels, the model being the same), each setting's value written along the
    bottom: rank-1 accuracy with its interval per recognizer; fit ms per image (black) and ms
    per probe per recognizer (dashed, log scale)."""
    axes_names = list(pd.unique(table["axis"]))
    names = list(pd.unique(table["recognizer"]))
    colours = {n: f"C{i % 10}" for i, n in enumerate(names)}
    w = 2.6 * len(axes_names) + 0.6
    acc_fig, acc_axes = new_figure(1, len(axes_names), figsize=(w, 3.5), squeeze=False)
    time_fig, time_axes = new_figure(1, len(axes_names), figsize=(w, 3.5), squeeze=False)
    for ax_acc, ax_t, axis in zip(acc_axes[0], time_axes[0], axes_names, strict=True):
        rows = _axis_rows(table, axis)
        xs = (
            (lambda r: r["value"].to_numpy(float))
            if axis == "image"
            else (lambda r: 1e-6 * r["parameters"].to_numpy(float))
        )
        for name in names:
            r = rows[rows["recognizer"] == name]
            x, y = xs(r), 100 * r["accuracy"].to_numpy()
            err = np.vstack([y - 100 * r["ci_low"].to_numpy(), 100 * r["ci_high"].to_numpy() - y])
            ax_acc.errorbar(
                x, y, yerr=err, marker="o", ms=3.5, capsize=2, lw=1, color=colours[name], label=name
            )
            ax_t.plot(
                x,
                r["ms_per_probe"],
                marker="s",
                ms=3,
                ls="--",
                lw=0.9,
                color=colours[name],
                label=f"{name}: match ms per probe",
            )
        first = rows.drop_duplicates("setting")
        ax_t.plot(
            xs(first),
            first["fit_ms_per_image"],
            marker="o",
            ms=4,
            color="k",
            label="fit: ms per image",
        )
        ax_t.set_yscale("log")
        for ax in (ax_acc, ax_t):
            ax.set_title(axis, fontsize=8.5)
            ax.set_xlabel(
                "image side (pixels)"
                if axis == "image"
                else "model parameters used by the fit (millions)",
                fontsize=7,
            )
            ax.tick_params(labelsize=7)
            ax.grid(alpha=0.3)
            for p, v in zip(xs(first), first["value"], strict=True):
                ax.annotate(
                    str(v),
                    (p, 0.03),
                    xycoords=ax.get_xaxis_transform(),
                    fontsize=6.5,
                    ha="center",
                    color="0.3",
                )
    acc_axes[0][0].set_ylabel("rank-1 accuracy, held out (%)", fontsize=8)
    time_axes[0][0].set_ylabel("milliseconds", fontsize=8)
    for fig, ax in ((acc_fig, acc_axes[0][0]), (time_fig, time_axes[0][0])):
        handles, labels = ax.get_legend_handles_labels()
        fig.legend(
            handles, labels, loc="lower center", ncol=len(labels), fontsize=6.5, frameon=False
        )
        fig.subplots_adjust(left=0.6 / w, right=1 - 0.15 / w, bottom=0.24, top=0.92, wspace=0.3)
    return acc_fig, time_fig


def _picks(table: pd.DataFrame, names, tolerance: float, axes) -> str:
    """Each recognizer's choice as a Markdown table (or why there is none)."""
    if not table["axis"].isin(axes).any():
        return "(the sweep has no setting of these axes: nothing to choose)"
    picks = pd.DataFrame(
        [choose(table, recognizer=n, tolerance=tolerance, axes=axes) for n in names]
    )
    picks = pd.DataFrame(
        {
            "recognizer": names,
            "chosen": picks["setting"],
            "parameters": [f"{p:,}" for p in picks["parameters"]],
            "accuracy": [f"{100 * a:.2f}" for a in picks["accuracy"]],
            "best": [f"{b['setting']} ({100 * b['accuracy']:.2f})" for b in picks["best"]],
            "margin (points)": [f"{100 * m:.2f}" for m in picks["margin"]],
        }
    )
    return markdown_table(picks, index=False)


def model_order_points(table: pd.DataFrame) -> pd.DataFrame:
    """One point per (recognizer, setting) of a sweep table (the base once) for the
    speed-accuracy chart (:func:`shbmm.reporting.speed.speed_accuracy_figure`).

    Returns
    -------
    pandas.DataFrame
        ``label`` (the setting: ``default``, ``β 40``, ``mesh 41``, ...), ``recognizer``,
        ``ms_per_probe`` (the fit's ms per image plus the matching ms per probe: identifying one
        probe), ``accuracy, lo, hi`` (its held-out rank-1 and 95 % interval), ``axis, value,
        setting, parameters``.
    """
    t = table.drop_duplicates(["recognizer", "setting"])
    label = [
        "default" if d else f"{_SHORT.get(a, a)} {v}"
        for a, v, d in zip(t["axis"], t["value"], t["default"], strict=True)
    ]
    return pd.DataFrame(
        {
            "label": label,
            "recognizer": t["recognizer"].to_numpy(),
            "ms_per_probe": (t["fit_ms_per_image"] + t["ms_per_probe"]).to_numpy(float),
            "accuracy": t["accuracy"].to_numpy(float),
            "lo": t["ci_low"].to_numpy(float),
            "hi": t["ci_high"].to_numpy(float),
            "axis": t["axis"].to_numpy(),
            "value": t["value"].to_numpy(),
            "setting": t["setting"].to_numpy(),
            "parameters": t["parameters"].to_numpy(),
        }
    )


def speed_accuracy(table: pd.DataFrame):
    """The sweep's speed-accuracy chart: :func:`model_order_points` drawn by
    :func:`~shbmm.reporting.speed.speed_accuracy_figure` (log time, interval, Pareto front over
    every point, labels that do not overlap), a legend naming each recognizer's colour and,
    for one that ran on fewer probes than another (same-pose de-lit NN), how many."""
    from matplotlib.lines import Line2D

    points = model_order_points(table)
    fig = speed_accuracy_figure(
        points,
        title="Model order, held-out subjects: time per probe (fit + matching) against rank-1",
    )
    colours = recognizer_colours(points["recognizer"])
    probes = table.groupby("recognizer")["n_probes"].max()
    fewer = {
        n: f" ({probes[n]} probes)" if probes[n] < probes.max() else "" for n in colours
    }  # a same-pose recognizer's accuracy is over fewer, easier probes
    handles = [
        Line2D([], [], marker="o", ls="none", color=c, label=n + fewer[n])
        for n, c in colours.items()
    ]
    fig.axes[0].legend(handles=handles, loc="lower right", fontsize=7.5, framealpha=0.9)
    return fig


def write_model_order(
    table: pd.DataFrame,
    out: str | os.PathLike,
    *,
    command: str = "",
    tolerance: float = 0.01,
    time_subjects: int = 0,
) -> dict:
    """Write ``model_order.csv`` (every row of :func:`sweep_table`), ``model_order.md`` (per
    setting: size, fit time, accuracy [interval] and ms per probe per recognizer, and each
    recognizer's ``auto`` choice at ``tolerance``; ``time_subjects`` as given to
    :func:`~shbmm.studies.modelorder.sweep_table`, for the text) and the figures
    ``model_order_accuracy``, ``model_order_time`` and ``model_order_speed_accuracy``
    (:func:`speed_accuracy`; .png, .svg) under ``out``; returns their paths."""
    out = check_output(out, key="out")
    names = list(pd.unique(table["recognizer"]))
    timing = (
        "the median over the images, measured when each fit was computed"
        if not time_subjects
        else f"the median over the first {time_subjects} subjects' images, "
        "fitted again for each setting one after the other, on one thread"
    )
    lines = []
    for (axis, value), g in table.groupby(["axis", "value"], sort=False):
        r0 = g.iloc[0]
        row = {
            "axis": axis,
            "value": f"{value}{' (default)' if r0['default'] else ''}",
            "setting": r0["setting"],
            "parameters": f"{int(r0['parameters']):,}",
            "MB": f"{r0['megabytes']:.2f}",
            "fit ms/image": f"{r0['fit_ms_per_image']:.1f}",
        }
        for _, r in g.iterrows():
            row[r["recognizer"]] = (
                f"{100 * r['accuracy']:.2f} [{100 * r['ci_low']:.1f}, "
                f"{100 * r['ci_high']:.1f}] · {r['ms_per_probe']:.3f} ms"
            )
        lines.append(row)
    md_table = markdown_table(pd.DataFrame(lines), index=False)
    axes = auto_axes(scene_pinned(table))
    scene = (
        f"every setting's faces rendered on the {int(table['scene_mesh'].iloc[0])}-column "
        "mesh, so the mesh axis varies the model alone"
        if "resolution" in axes
        else "the mesh axis renders the synthetic faces on the model's mesh too, so its images "
        "are not the same scene's"
    )
    n_probes = ", ".join(
        f"{n} {int(table[table['recognizer'] == n]['n_probes'].iloc[0])}" for n in names
    )
    md = (
        "# Model order: held-out rank-1 accuracy (%) [95 % subject-bootstrap interval] · "
        f"matching ms per probe, per recognizer\n\n{md_table}\n\nAccuracy is pooled over "
        f"each recognizer's probes ({n_probes}); parameters are the model numbers the fit "
        f"uses (MB at 4 bytes each); fit ms per image: {timing} (noisy on a shared "
        "machine).\n\n"
        f"`[model] auto` at tolerance {100 * tolerance:.1f} points: the fewest parameters "
        f"within the tolerance of the best, among the settings of {', '.join(axes)} "
        f"({scene}; the image axis is the scene's, reported and never chosen)\n\n"
        f"{_picks(table, names, tolerance, axes)}\n"
    )
    if command:
        md += f"\nRegenerate with `{command}`.\n"
    acc_fig, time_fig = model_order_figures(table)
    paths = {
        "csv": atomic_write(out / "model_order.csv", table.to_csv(index=False)),
        "md": atomic_write(out / "model_order.md", md),
    }
    for key, fig in (
        ("accuracy", acc_fig),
        ("time", time_fig),
        ("speed_accuracy", speed_accuracy(table)),
    ):
        paths[key] = atomic_write(out / f"model_order_{key}.png", figure_png(fig))
        paths[f"{key}_svg"] = atomic_write(out / f"model_order_{key}.svg", figure_svg(fig))
    return paths
