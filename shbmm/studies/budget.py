"""Error budget by oracle substitution: what each stage of the pipeline costs per Table-1 cell.

An experiment (e.g. ``eval/table1_paper.toml``) is run once as it is (the *baseline*) and once
per row of :data:`ROWS` with one stage given the truth: a fit-side oracle
(:class:`shbmm.fitting.oracle.Oracles`: true pose, true shape α, true lighting ℓ, the subject's
own SH basis) or a render-side one (:class:`shbmm.scene.render.RenderOptions`: no sensor
noise, no cast shadows, band-limited order-2 shading). The default scene's landmarks are the
exact projections already, so "true landmarks" is the baseline itself; the optional row
:data:`LANDMARK_NOISE` goes the other way (1 px of landmark noise: the price of landmarks that
are not exact).

Every variant runs through the fit cache (its key holds the render options and the oracle), so a
second run reads every fit. Each row's cell says its accuracy and ``delta``: the row minus the
baseline in points, with McNemar's paired test on the same probes
(:func:`shbmm.scoring.metrics.mcnemar`) and the row's Wilson interval on the effective
number of probes (:func:`~shbmm.scoring.metrics.clustered_ci`). A positive delta is what that
stage costs the baseline; beside the paper's number (``paper``) the gap to the paper splits
into measured parts (the stages interact: the deltas need not add up to the gap).

:func:`run_budget` runs the rows and writes ``error_budget.csv`` (one line per row, recognizer
and cell), ``error_budget.md`` (one table per recognizer) and ``error_budget.json``
(provenance: each row's render and oracle fields, fits read from the cache, seconds) under the
output folder, rewritten after every row, so an interrupted run keeps the rows it finished.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from pathlib import Path

import numpy as np
import pandas as pd

from shbmm._util.io import atomic_write, check_output
from shbmm._util.provenance import cache_root, git_revision, machine
from shbmm._util.validation import fail
from shbmm.experiment.splitting import image_table
from shbmm.pipeline.engine import evaluate
from shbmm.recognize import RECOGNIZERS
from shbmm.reporting.report import PAPER_TABLE1
from shbmm.reporting.tables import markdown_table
from shbmm.scoring.intervals import clustered_ci
from shbmm.scoring.metrics import mcnemar

__all__ = [
    "LANDMARK_NOISE",
    "ROWS",
    "BudgetRow",
    "budget_table",
    "markdown_budget",
    "run_budget",
    "variant",
]


@dataclasses.dataclass(frozen=True)
class BudgetRow:
    """One row of the budget: a name, what it gives the truth of, and the changes it makes.

    Attributes
    ----------
    name : str
        Short key (CSV ``row``).
    label : str
        What the row is, for the tables.
    render, oracle, fit : dict
        Field changes of the experiment's ``RenderOptions``, ``Oracles`` and ``FitSettings``.
    """

    name: str
    label: str
    render: dict = dataclasses.field(default_factory=dict)
    oracle: dict = dataclasses.field(default_factory=dict)
    fit: dict = dataclasses.field(default_factory=dict)

    def changes(self) -> dict:
        """What the row changes (provenance; the rows a kept budget may reuse)."""
        return {"render": self.render, "oracle": self.oracle, "fit": self.fit}


#: The baseline, then one stage at a time (module docstring). The baseline's landmarks are exact
#: already; :data:`LANDMARK_NOISE` is the row that measures what that is worth.
ROWS = (
    BudgetRow("baseline", "as run: exact landmarks (the default), every stage fitted"),
    BudgetRow("true-pose", "true pose (scale, rotation, position)", oracle={"pose": True}),
    BudgetRow("true-alpha", "true shape α (projected on the shape basis)", oracle={"alpha": True}),
    BudgetRow("true-ell", "true lighting ℓ (order-2, camera frame)", oracle={"ell": True}),
    BudgetRow(
        "own-basis",
        "own SH basis (the identity outside the model's span)",
        oracle={"own_basis": True},
    ),
    BudgetRow("no-cast-shadows", "no cast shadows", render={"cast_shadows": False}),
    BudgetRow("band-limited", "band-limited (order-2) shading", render={"band_limited": True}),
    BudgetRow("no-noise", "no sensor noise", render={"noise": False}),
    # issue 29: the rows that separate the causes of the paradoxical ones (docs: error budget)
    BudgetRow(
        "true-ell-gauge",
        "true ℓ in the fit's gauge (× the face's mean albedo / the model's; β gauged)",
        oracle={"ell": True, "ell_gauge": True},
    ),
    BudgetRow(
        "ell-visible",
        "ℓ fitted on the own basis over the visible samples (the best order-2 ℓ)",
        oracle={"ell_visible": True},
    ),
    BudgetRow(
        "ell-visible-gauge",
        "ℓ fitted on the own basis over the visible samples, in the fit's gauge",
        oracle={"ell_visible": True, "ell_gauge": True},
    ),
    BudgetRow(
        "true-ell-band-limited",
        "true ℓ on band-limited (order-2) shading",
        render={"band_limited": True},
        oracle={"ell": True},
    ),
    BudgetRow(
        "true-pose-alpha",
        "true pose and true shape α together",
        oracle={"pose": True, "alpha": True},
    ),
    BudgetRow(
        "prior-weak", "MAP prior of β 16× weaker (noise_share 0.075)", fit={"noise_share": 0.075}
    ),
    BudgetRow(
        "prior-strong", "MAP prior of β 16× stronger (noise_share 1.2)", fit={"noise_share": 1.2}
    ),
    BudgetRow("no-prior", "no MAP prior on β (prior_weight 0)", fit={"prior_weight": 0.0}),
)


#: Landmarks with 1 px of noise (``shbmm error-budget --rows landmark-noise``; not in ROWS).
LANDMARK_NOISE = BudgetRow(
    "landmark-noise",
    "landmarks with 1 px noise (exact landmarks are the baseline)",
    render={"landmark_noise": 1.0},
)


def variant(exp, row: BudgetRow):
    """The experiment ``exp`` with a row's render and oracle changes (validated by the
    dataclasses' own checks)."""
    render = dataclasses.replace(exp.render, **row.render)
    oracle = dataclasses.replace(exp.oracle, **row.oracle)
    fit = dataclasses.replace(exp.fit, **row.fit)
    return dataclasses.replace(exp, render=render, oracle=oracle, fit=fit)


def _per_probe(exp, cache: Path, workers: int, progress=None) -> tuple[pd.DataFrame, dict]:
    """Per-probe rows of an experiment's plain recognizers on its test images (no world set:
    :func:`shbmm.pipeline.evaluate` with ``world=False``); fit counts."""
    ev = evaluate(
        exp,
        cache=cache,
        workers=workers,
        progress=(lambda n: progress) if progress else None,
        world=False,
    )
    feats, per_probe = ev.features, ev.per_probe
    counts = {
        "images": len(feats.image_ids),
        "fits_cached": int(feats.cached.sum()),
        "not_converged": int((~feats.converged).sum()),
    }
    return per_probe, counts


def _cell_columns(protocol) -> list[str]:
    return [f"gallery_{c}" for c in protocol.cells_rows] + [
        f"probe_{c}" for c in protocol.cells_cols
    ]


def _paper(recognizer: str, key: tuple) -> float:
    cells = PAPER_TABLE1.get(recognizer.partition("/")[0], {})
    return float(cells.get(tuple(str(k) for k in key), np.nan))


def budget_table(per_probe: dict, cells: list[str], *, paper: bool = True) -> pd.DataFrame:
    """The budget's long table from each row's per-probe results.

    Parameters
    ----------
    per_probe : dict
        Row name -> per-probe DataFrame (:func:`shbmm.pipeline.recognition.recognise`), the
        ``"baseline"`` first; every row on the same probes.
    cells : list of str
        The per-probe columns that make a cell (``gallery_pose``, ``probe_pose``).
    paper : bool
        Add Table 1's number of each (recognizer, cell) (NaN where it has none).

    Returns
    -------
    pandas.DataFrame
        One line per (row, recognizer, cell): ``row, recognizer, <cells>, n_probes, accuracy,
        ci95_lo, ci95_hi`` (per cent, Wilson on the effective probes), ``delta`` (points, row
        minus baseline), ``b, c`` (probes right only in the baseline / only in the row),
        ``p_value`` (McNemar) and ``paper``.
    """
    if "baseline" not in per_probe:
        fail(None, "per_probe", "expected a 'baseline' row", list(per_probe))
    keys = ["recognizer", *cells]
    base = {k: g.set_index("probe")["correct"] for k, g in per_probe["baseline"].groupby(keys)}
    out = []
    for name, df in per_probe.items():
        for key, g in df.groupby(keys, sort=False):
            ref = base.get(key)
            if ref is None or len(ref) != len(g) or not ref.index.isin(g["probe"]).all():
                fail(None, f"per_probe[{name!r}]", f"cell {key} is not on the baseline's probes")
            mine = g.set_index("probe")["correct"].reindex(ref.index).to_numpy(bool)
            test = mcnemar(ref.to_numpy(bool), mine)
            subj = g.set_index("probe")["subject"].reindex(ref.index).to_numpy()
            lo, hi, _ = clustered_ci(mine, subj)
            acc = 100 * float(mine.mean())
            out.append(
                {
                    "row": name,
                    **dict(zip(keys, key, strict=True)),
                    "n_probes": len(g),
                    "accuracy": acc,
                    "ci95_lo": 100 * lo,
                    "ci95_hi": 100 * hi,
                    "delta": acc - 100 * float(ref.mean()),
                    "b": test["b"],
                    "c": test["c"],
                    "p_value": test["p_value"],
                    "paper": _paper(key[0], key[1:]) if paper else np.nan,
                }
            )
    return pd.DataFrame(out)


def _cell_name(key) -> str:
    return " → ".join(str(k) for k in key)


def markdown_budget(df: pd.DataFrame, cells: list[str], labels: dict | None = None) -> str:
    """One Markdown table per recognizer: rows = budget rows (the baseline's accuracy, each
    other row's delta in points, ``*`` where McNemar's p < 0.05), the paper's number and the
    gap to it; columns = cells."""
    labels = labels or {r.name: r.label for r in ROWS}
    parts = []
    for rec, g in df.groupby("recognizer", sort=False):
        at = {(r.row, tuple(getattr(r, c) for c in cells)): r for r in g.itertuples(index=False)}
        order = list(dict.fromkeys(k for _, k in at))
        lines = []
        for name in dict.fromkeys(g["row"]):
            if name == "baseline":
                vals = [
                    f"{at[name, k].accuracy:.1f} [{at[name, k].ci95_lo:.1f}, "
                    f"{at[name, k].ci95_hi:.1f}]"
                    for k in order
                ]
            else:
                vals = [
                    f"{at[name, k].delta:+.1f}{'*' if at[name, k].p_value < 0.05 else ''}"
                    for k in order
                ]
            lines.append([labels.get(name, name), *vals])
        base = [at["baseline", k] for k in order]
        if any(np.isfinite(r.paper) for r in base):
            lines.append(
                ["paper", *[f"{r.paper:.2f}" if np.isfinite(r.paper) else "–" for r in base]]
            )
            lines.append(
                [
                    "gap: paper − baseline",
                    *[
                        f"{r.paper - r.accuracy:+.1f}" if np.isfinite(r.paper) else "–"
                        for r in base
                    ],
                ]
            )
        table = pd.DataFrame(lines, columns=["stage given the truth", *map(_cell_name, order)])
        parts.append(
            f"**{rec}** (baseline: accuracy % [95 % interval]; other rows: points "
            "gained)\n\n" + markdown_table(table, index=False)
        )
    return "\n\n".join(parts) + "\n"


def run_budget(
    exp,
    out: str | os.PathLike,
    *,
    cache: str | os.PathLike | None = None,
    workers: int | None = None,
    rows=ROWS,
    progress=None,
    keep: bool = False,
) -> pd.DataFrame:
    """Run the baseline and every row of ``rows`` and write the budget under ``out``.

    Parameters
    ----------
    exp : Experiment
        From :func:`shbmm.experiment.config.load_experiment`; its plain recognizers are
        scored (a learned one is refused: the budget fits no world set).
    out : path-like
        Output folder (``error_budget.csv``, ``.md``, ``.json``).
    cache : path-like, optional
        Cache folder (:func:`shbmm._util.provenance.cache_root`).
    workers : int, optional
        Overrides ``exp.workers``.
    rows : sequence of BudgetRow
        The first must be the baseline (no changes).
    progress : callable, optional
        ``progress(row_name, n_images)`` returns the callable that
        :func:`~shbmm.pipeline.runner.compute_features` reports to.
    keep : bool
        Keep the rows of the budget already in ``out`` (same experiment and protocol bytes,
        same row changes, and its baseline equal to this run's, cell by cell) instead of
        running them again; their provenance keeps the commit that ran them.

    Returns
    -------
    pandas.DataFrame
        :func:`budget_table` of every row.
    """
    out = check_output(out, key="out")
    fit_cache = check_output(cache_root(cache), key="cache")
    if not rows or any(rows[0].changes().values()):
        fail(None, "rows", "expected the baseline (no changes) first")
    for i, name in enumerate(exp.recognizers):
        if RECOGNIZERS[name.partition("/")[0]].learn is not None:
            fail(
                exp.path,
                f"recognizers[{i}]",
                f"{name!r} learns on a world set; the error "
                "budget scores the plain recognizers only",
            )
    variants = [(r, variant(exp, r)) for r in rows]  # every row checked before any fit
    cells = _cell_columns(exp.protocol)
    n_workers = workers or exp.workers
    old = _previous(out, exp, rows) if keep else {}
    per_probe, meta, df = {}, [], pd.DataFrame()
    for row, v in variants:
        if row.name in old and "baseline" in per_probe:
            meta.append(old[row.name][1] | {"kept": True})
        else:
            t = time.perf_counter()
            report = progress(row.name, len(image_table(exp.protocol))) if progress else None
            per_probe[row.name], counts = _per_probe(v, fit_cache, n_workers, report)
            meta.append(
                {
                    "row": row.name,
                    "label": row.label,
                    **row.changes(),
                    **counts,
                    "seconds": time.perf_counter() - t,
                    "git": git_revision(),
                }
            )
        df = budget_table(per_probe, cells, paper=exp.report["paper"] == "table1")
        if old and row.name == "baseline" and not _same_baseline(old["baseline"][0], df):
            old = {}  # another baseline: nothing is kept
        kept = [old[m["row"]][0] for m in meta if m.get("kept")]
        df = pd.concat([df, *kept], ignore_index=True)
        df = df.sort_values(
            "row",
            key=lambda c: c.map({r.name: i for i, r in enumerate(rows)}),
            kind="stable",
            ignore_index=True,
        )
        _write(out, df, cells, exp, meta, n_workers)
    return df


def _previous(out: Path, exp, rows) -> dict:
    """Row name -> (its lines, its provenance) of the budget in ``out`` that a run of ``exp``
    with ``rows`` may keep (module docstring of :func:`run_budget`'s ``keep``)."""
    csv, doc = out / "error_budget.csv", out / "error_budget.json"
    if not (csv.is_file() and doc.is_file()):
        return {}
    info = json.loads(doc.read_text())
    if (info.get("config_sha256"), info.get("protocol_sha256")) != (
        exp.sha256,
        exp.protocol.sha256,
    ):
        return {}
    lines = pd.read_csv(csv)
    want = {r.name: r for r in rows}
    found = {
        m["row"]: (lines[lines["row"] == m["row"]], m | {"git": m.get("git", info["git"])})
        for m in info.get("rows", [])
        if m["row"] in want
        and {k: m.get(k, {}) for k in ("render", "oracle", "fit")} == want[m["row"]].changes()
    }
    return found if "baseline" in found else {}


def _same_baseline(old: pd.DataFrame, new: pd.DataFrame) -> bool:
    """The kept baseline lines equal this run's (to the CSV's four decimals)."""
    key = ["recognizer", *[c for c in new.columns if c.startswith(("gallery_", "probe_"))]]
    a = old.set_index(key)[["n_probes", "accuracy"]].sort_index()
    b = new[new["row"] == "baseline"].set_index(key)[["n_probes", "accuracy"]].sort_index()
    return a.index.equals(b.index) and np.allclose(a.to_numpy(float), b.to_numpy(float), atol=1e-3)


def _write(out: Path, df: pd.DataFrame, cells, exp, meta, workers) -> None:
    labels = {m["row"]: m["label"] for m in meta}
    atomic_write(out / "error_budget.csv", df.to_csv(index=False, float_format="%.4f"))
    head = (
        f"# Error budget of {exp.name} by oracle substitution\n\n"
        f"Each row gives one stage the truth; its cells are the points it gains over the "
        f"baseline (`*`: McNemar p < 0.05 on the same probes).\n\n"
    )
    atomic_write(out / "error_budget.md", head + markdown_budget(df, cells, labels))
    doc = {
        "experiment": exp.name,
        "experiment_file": str(exp.path),
        "config_sha256": exp.sha256,
        "protocol_sha256": exp.protocol.sha256,
        "git": git_revision(),
        "machine": machine(),
        "workers": workers,
        "rows": meta,
    }
    atomic_write(out / "error_budget.json", json.dumps(doc, indent=1))
