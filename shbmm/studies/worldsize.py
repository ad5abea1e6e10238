"""How much world is enough: accuracy of each learned recognizer against the world's size.

:func:`world_size_curve` takes an experiment whose protocol has a ``[world]`` and, for each size
k, learns every learned recognizer of the experiment on the first k world identities (in the
protocol's order, so each world holds the smaller ones) and scores it on the experiment's
splits; the unlearned preset each builds on is scored once as the reference (world size 0).
Fits are the runner's (cached, batched): a run after ``shbmm run`` of the same experiment fits
nothing. :func:`saturation` names the point where more identities stop helping;
:func:`write_world_size` writes ``world_size.csv``, ``world_size.md`` and ``world_size.png``
(``shbmm world-size EXPERIMENT --out DIR``).

Conventions
-----------
- A recognizer's accuracy at a size is the mean rank-1 accuracy over its cells (β presets: the
  9 gallery-pose × probe-pose cells of Table 1; ``delit-weighted-nn``: the 3 same-pose cells).
- The saturation point is the smallest size from which no larger size gains more than ``tol``
  (default 0.5 points) of mean accuracy.
"""

from __future__ import annotations

import dataclasses
import os

import numpy as np
import pandas as pd

from shbmm._util.io import atomic_write, check_output
from shbmm._util.plotting import figure_png, new_figure
from shbmm._util.validation import check_float, check_int, check_list, fail
from shbmm.experiment.splitting import learned_recognizers
from shbmm.pipeline.engine import evaluate, recognise_with
from shbmm.recognize import RECOGNIZERS
from shbmm.reporting.tables import markdown_table

__all__ = ["SIZES", "saturation", "world_size_curve", "world_size_figure", "write_world_size"]

#: World sizes of the issue's curve.
SIZES = (5, 10, 20, 40, 80)


def _cells(per_probe: pd.DataFrame, size: int, shrinkage: dict) -> pd.DataFrame:
    """Per (recognizer, cell) accuracy rows of one world size."""
    g = per_probe.groupby(["recognizer", "gallery_pose", "probe_pose"], sort=False)["correct"]
    out = g.agg(accuracy="mean", n_probes="size").reset_index()
    out.insert(1, "world_size", size)
    out["shrinkage"] = out["recognizer"].map(shrinkage).astype(float)
    return out


def world_size_curve(exp, sizes=SIZES, *, cache=None, workers=None, progress=None) -> pd.DataFrame:
    """Accuracy per cell of every learned recognizer of ``exp`` for each world size.

    Parameters
    ----------
    exp : Experiment
        Its protocol has a ``[world]`` of at least ``max(sizes)`` identities and cells by pose;
        its recognizers include learned presets.
    sizes : sequence of int
        World sizes, each from 4 (leave-identities-out needs 2 + 2) to the world's size.
    cache, workers, progress
        As :func:`shbmm.pipeline.runner.run_experiment`.

    Returns
    -------
    pandas.DataFrame
        ``recognizer, world_size, gallery_pose, probe_pose, accuracy, n_probes, shrinkage``;
        world size 0 rows are the unlearned presets (``shrinkage`` NaN; also for vertex weights).
    """
    protocol = exp.protocol
    src = str(exp.path)
    if protocol.world is None:
        fail(src, "protocol", f"{protocol.source} has no [world] to vary")
    n_world = len(protocol.world.subjects)
    sizes = check_list(
        None,
        "sizes",
        list(sizes),
        min_len=1,
        unique=True,
        item=lambda s, k, v: check_int(s, k, v, low=4, high=n_world),
    )
    if "pose" not in protocol.cells_rows or "pose" not in protocol.cells_cols:
        fail(src, "protocol", "the world-size curve needs cells by gallery pose and probe pose")
    learned_names = learned_recognizers(exp.recognizers)
    if not learned_names:
        fail(
            src,
            "recognizers",
            "no learned recognizer to vary the world of",
            [n for n, s in RECOGNIZERS.items() if s.learn],
        )
    unlearned = list(dict.fromkeys(_reference(n) for n in learned_names))
    ev = evaluate(
        dataclasses.replace(exp, recognizers=tuple(unlearned)),
        cache=cache,
        workers=workers,
        progress=progress,
    )
    rows = [_cells(ev.per_probe, 0, {})]
    world, subjects = ev.world, protocol.world.subjects
    for k in sorted(sizes):
        sub = world[world["seed"].isin(subjects[:k])]
        per_probe, learned = recognise_with(ev, recognizers=learned_names, world=sub)
        shrink = {
            n: float(r.learner_.shrinkage_)
            for (n, _), r in learned.items()
            if hasattr(r.learner_, "shrinkage_")
        }
        rows.append(_cells(per_probe, k, shrink))
    return pd.concat(rows, ignore_index=True)


def _means(curve: pd.DataFrame) -> pd.DataFrame:
    """Recognizer x world size table of mean accuracy over cells."""
    return curve.groupby(["recognizer", "world_size"], sort=False)["accuracy"].mean().unstack()


def saturation(curve: pd.DataFrame, *, tol: float = 0.005) -> dict[str, int]:
    """Per learned recognizer, the smallest world size from which no larger one gains > ``tol``.

    Parameters
    ----------
    curve : pandas.DataFrame
        From :func:`world_size_curve`.
    tol : float
        Mean-accuracy gain (a fraction) that counts as help.

    Returns
    -------
    dict
        recognizer -> world size.
    """
    tol = check_float(None, "tol", tol, low=0)
    means = _means(curve[curve["world_size"] > 0])
    out = {}
    for name, row in means.iterrows():
        row = row.dropna().sort_index()
        acc, ks = row.to_numpy(), row.index.to_numpy()
        later_best = np.maximum.accumulate(acc[::-1])[::-1]  # best at this size or larger
        out[name] = int(ks[np.flatnonzero(later_best - acc <= tol)[0]])
    return out


def _reference(name: str) -> str:
    """The unlearned preset, with its default metric, that a learned one is compared with."""
    unlearned = RECOGNIZERS[name.partition("/")[0]].unlearned
    return f"{unlearned}/{RECOGNIZERS[unlearned].metric}"


def world_size_figure(curve: pd.DataFrame, *, tol: float = 0.005) -> bytes:
    """PNG: mean accuracy against world size per learned recognizer, the unlearned references
    as grey lines, each saturation point circled."""
    means, sat = _means(curve), saturation(curve, tol=tol)
    fig, ax = new_figure(figsize=(5.6, 3.8))
    colours = iter(["C0", "C1", "C2", "C3", "C4", "C5", "C6", "C7"])
    for name in sat:
        row = means.loc[name].dropna()
        row = row[row.index > 0].sort_index()
        c = next(colours)
        ax.plot(row.index, 100 * row.to_numpy(), marker="o", ms=4, color=c, label=name)
        ax.plot([sat[name]], [100 * row.loc[sat[name]]], "o", ms=11, mfc="none", color=c)
    for ls, ref in zip(("--", ":", "-."), dict.fromkeys(_reference(n) for n in sat), strict=False):
        ax.axhline(100 * means.loc[ref, 0], color="0.4", ls=ls, lw=0.9, label=f"{ref} (no world)")
    sizes = sorted(k for k in means.columns if k > 0)
    ax.set_xscale("log", base=2)
    ax.set_xticks(sizes, [str(k) for k in sizes])
    ax.set_xlabel("world identities (circled: more gain ≤ %.1f points)" % (100 * tol))
    ax.set_ylabel("mean rank-1 accuracy over cells (%)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=6.5, loc="lower right")
    fig.tight_layout()
    return figure_png(fig)


def write_world_size(
    curve: pd.DataFrame, out: str | os.PathLike, *, command: str = "", tol: float = 0.005
) -> dict:
    """Write ``world_size.csv`` (every cell), ``world_size.md`` (means, saturation, shrinkage)
    and ``world_size.png`` under ``out``; returns their paths."""
    out = check_output(out, key="out")
    means, sat = _means(curve), saturation(curve, tol=tol)
    sizes = sorted(k for k in means.columns if k > 0)
    table = pd.DataFrame(
        {
            "unlearned (no world)": [
                f"{100 * means.loc[_reference(n), 0]:.2f} ({_reference(n)})" for n in sat
            ],
            **{f"world {k}": [f"{100 * means.loc[n, k]:.2f}" for n in sat] for k in sizes},
            "saturates at": [sat[n] for n in sat],
        },
        index=list(sat),
    )
    shrink = (
        curve[curve["world_size"] > 0]
        .groupby(["recognizer", "world_size"], sort=False)["shrinkage"]
        .first()
        .unstack()
    )
    shrink = shrink.dropna(how="all")
    md = (
        "# Accuracy against world size: mean rank-1 accuracy (%) over each recognizer's cells"
        f"\n\n{markdown_table(table.rename_axis('recognizer'))}\n\n"
        f"Saturation: the smallest world from which no larger one gains more than "
        f"{100 * tol:.1f} points.\n"
    )
    if not shrink.empty:
        md += (
            "\nShrinkage λ chosen on each world by leaving identities out:\n\n"
            + markdown_table(shrink.rename_axis("recognizer"), floatfmt="{:g}")
            + "\n"
        )
    if command:
        md += f"\nRegenerate with `{command}`.\n"
    return {
        "csv": atomic_write(out / "world_size.csv", curve.to_csv(index=False)),
        "md": atomic_write(out / "world_size.md", md),
        "png": atomic_write(out / "world_size.png", world_size_figure(curve, tol=tol)),
    }
