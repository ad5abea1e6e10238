"""Reports for people: Markdown, CSV, LaTeX and HTML tables, and the figures of
:mod:`shbmm.reporting.figures` (PNG and SVG).

Every accuracy table shows the published number beside ours where one exists, in parentheses
(:data:`PAPERS`: Zhang, Wang & Samaras 2005, Table 1; Lee, Ho & Kriegman 2005, Table 2), marked
``↑`` when it lies below our 95 % interval (we are beyond the paper) and ``↓`` when above it
(short of the paper). Text is escaped for each format: ``|`` in Markdown, the LaTeX specials
(``\\ & % $ # _ { } ~ ^``) in LaTeX, HTML's ``< > & " '`` in report.html.
"""

from __future__ import annotations

import base64
import html
import re
from pathlib import Path

import pandas as pd

from shbmm._util.figworker import draw_figures, start_worker
from shbmm._util.io import atomic_write
from shbmm._util.validation import check_int
from shbmm.recognize import RECOGNIZERS
from shbmm.reporting import figures as rf
from shbmm.reporting.lee2005 import write_lee_table
from shbmm.reporting.speed import speed_accuracy_figure, speed_points
from shbmm.reporting.tables import latex_table, markdown_table

__all__ = [
    "LEE2005_TABLE2",
    "PAPERS",
    "PAPER_TABLE1",
    "PAPER_YALEB",
    "cell_rows",
    "cell_table",
    "mcnemar_table",
    "start_figure_worker",
    "verification_table",
    "write_tables",
]

#: The paper's Table 1 (per cent): recognizer -> (gallery pose, probe pose) -> rank-1 accuracy.
PAPER_TABLE1 = {
    "beta-nn": {
        ("frontal", "frontal"): 96.5,
        ("frontal", "side"): 94.58,
        ("frontal", "profile"): 78.75,
        ("side", "frontal"): 93.91,
        ("side", "side"): 96.75,
        ("side", "profile"): 78.58,
        ("profile", "frontal"): 81.83,
        ("profile", "side"): 81.5,
        ("profile", "profile"): 90.58,
    },
    "delit-nn": {
        ("frontal", "frontal"): 99.25,
        ("side", "side"): 99.08,
        ("profile", "profile"): 98.75,
    },
}


#: Lee, Ho & Kriegman 2005, Table 2: error rates (%) on real Yale B (10 subjects, frontal).
LEE2005_TABLE2 = {
    "correlation (nearest neighbour on pixels)": (0, 23.3, 73.6, 29.1),
    "eigenfaces": (0, 25.8, 75.7, 30.4),
    "eigenfaces without first 3": (0, 19.2, 66.4, 25.8),
    "linear subspace": (0, 0, 15.0, 4.6),
    "harmonic images, no cast shadow": (0, 0, 3.6, 1.1),
    "harmonic images, cast shadow": (0, 0, 2.7, 0.85),
    "gradient angle (1 training image)": (0, 0, 1.4, 0.44),
    "9 points of light (real images)": (0, 0, 0, 0),
}
#: Lee et al.'s correlation as rank-1 accuracy (100 - error, %) beside our raw-pixel
#: correlation, per (gallery pose, probe subset); their subsets 1 and 2 are reported together.
PAPER_YALEB = {
    "raw-pixels": {
        ("frontal", 1): 100.0,
        ("frontal", 2): 100.0,
        ("frontal", 3): 76.7,
        ("frontal", 4): 26.4,
    },
}


def _published_table1() -> pd.DataFrame:
    names = {"beta-nn": "β-NN (SHB parameters)", "delit-nn": "de-lit NN (Eq. 13)"}
    cols = list(PAPER_TABLE1["beta-nn"])
    rows = {
        names[k]: [f"{cells[c]:g}" if c in cells else "–" for c in cols]
        for k, cells in PAPER_TABLE1.items()
    }
    return pd.DataFrame.from_dict(
        rows, orient="index", columns=[f"{g} → {p}" for g, p in cols]
    ).rename_axis("method")


def _published_lee() -> pd.DataFrame:
    cols = ["subsets 1 & 2", "subset 3", "subset 4", "total"]
    rows = {k: [f"{v:g}" for v in vals] for k, vals in LEE2005_TABLE2.items()}
    return pd.DataFrame.from_dict(rows, orient="index", columns=cols).rename_axis("method")


#: Published results by the name an experiment's ``[report] paper`` gives: (numbers beside
#: ours, title of the published table, the published table itself).
PAPERS = {
    "table1": (
        PAPER_TABLE1,
        "Zhang, Wang & Samaras 2005, Table 1: rank-1 accuracy (%) on CMU-PIE",
        _published_table1,
    ),
    "lee2005": (
        PAPER_YALEB,
        "Lee, Ho & Kriegman 2005, Table 2: error rate (%) on Yale B",
        _published_lee,
    ),
}


def _paper(paper):
    """(numbers beside ours, title, published table or None) of a name, a dict or None."""
    if isinstance(paper, str):
        return PAPERS.get(paper, (None, None, None))
    return paper, None, None


def cell_table(results: dict, *, paper: dict | str | None = None) -> pd.DataFrame:
    """One row per recognizer, one column per (gallery, probe) cell:
    ``ours [lo, hi] (paper) mark`` in per cent.

    Parameters
    ----------
    results : dict
        A results.json document (schema 1).
    paper : dict or str, optional
        recognizer base name -> (gallery value, probe value) -> published per cent, or a name
        of :data:`PAPERS`. The mark is ``↑`` when the published number is below our interval,
        ``↓`` when above it, nothing when inside.
    """
    paper = _paper(paper)[0] or {}
    rows = {}
    for name, rec in results["recognizers"].items():
        base = _paper_base(name)
        row = {}
        for c in rec["cells"]:
            lo, hi = 100 * c["ci95"][0], 100 * c["ci95"][1]
            txt = f"{100 * c['accuracy']:.2f} [{lo:.1f}, {hi:.1f}]"
            key = (next(iter(c["gallery"].values()), None), next(iter(c["probe"].values()), None))
            ref = paper.get(base, {}).get(key)
            if ref is not None:
                mark = {"beyond": " ↑", "short": " ↓"}.get(_mark(ref, lo, hi), "")
                txt += f" ({ref:g}){mark}"
            row[rf.cell_label(c["gallery"], c["probe"])] = txt
        rows[name] = row
    return pd.DataFrame.from_dict(rows, orient="index").fillna("–")


def _mark(ref: float, lo: float, hi: float) -> str:
    """``beyond`` (published below our interval), ``short`` (above it) or ``inside``; per cent,
    the interval as the tables print it (one decimal), so every file marks alike."""
    return "beyond" if ref < round(lo, 1) else "short" if ref > round(hi, 1) else "inside"


def _paper_base(name: str) -> str:
    """The recognizer whose published numbers ``name`` is compared with (a learned one: the
    paper's unlearned one)."""
    base = name.split("/")[0]
    return getattr(RECOGNIZERS.get(base), "unlearned", None) or base


def cell_rows(results: dict, *, paper: dict | str | None = None) -> pd.DataFrame:
    """The numbers of :func:`cell_table`, one row per recognizer x cell, as numbers.

    The display table's cells are strings for people (``94.02 [91.6, 96.2] (96.5) ↓``); this
    is the same table for pandas, R or a spreadsheet, without parsing.

    Parameters
    ----------
    results : dict
        A results.json document (schema 1).
    paper : dict or str, optional
        As :func:`cell_table`.

    Returns
    -------
    pandas.DataFrame
        Columns ``recognizer``, ``gallery_<condition>`` and ``probe_<condition>`` (one column
        per condition key of any cell, empty where a cell has none), ``accuracy``,
        ``ci95_low``, ``ci95_high`` (subject bootstrap), ``wilson_low``, ``wilson_high``
        (fractions as in results.json, empty when absent), ``n_probes``, ``paper`` (the
        published rank-1 accuracy as a fraction, empty without one) and ``mark`` (``beyond``,
        ``short``, ``inside`` as :func:`cell_table`'s ``↑``, ``↓``, nothing; empty without a
        published number).
    """
    paper = _paper(paper)[0] or {}
    rows = []
    for name, rec in results["recognizers"].items():
        base = _paper_base(name)
        for c in rec["cells"]:
            lo, hi = c["ci95"]
            wilson = c.get("ci95_wilson") or (None, None)
            key = (next(iter(c["gallery"].values()), None), next(iter(c["probe"].values()), None))
            ref = paper.get(base, {}).get(key)
            rows.append(
                {
                    "recognizer": name,
                    **{f"gallery_{k}": v for k, v in c["gallery"].items()},
                    **{f"probe_{k}": v for k, v in c["probe"].items()},
                    "accuracy": c["accuracy"],
                    "ci95_low": lo,
                    "ci95_high": hi,
                    "wilson_low": wilson[0],
                    "wilson_high": wilson[1],
                    "n_probes": c["n_probes"],
                    "paper": None if ref is None else round(ref / 100, 10),  # 0.9391, not ...99
                    "mark": "" if ref is None else _mark(ref, 100 * lo, 100 * hi),
                }
            )
    frame = pd.DataFrame(rows, dtype=object)  # conditions as given: an int stays an int
    numbers = ["accuracy", "ci95_low", "ci95_high", "wilson_low", "wilson_high"]
    frame[[*numbers, "paper"]] = frame[[*numbers, "paper"]].astype(float)
    frame["n_probes"] = frame["n_probes"].astype(int)
    conds = [c for c in frame.columns if c.startswith(("gallery_", "probe_"))]
    conds.sort(key=lambda c: not c.startswith("gallery_"))  # gallery before probe, stable
    order = ["recognizer", *conds, *numbers, "n_probes", "paper", "mark"]
    return frame.reindex(columns=order)


def mcnemar_table(results: dict) -> pd.DataFrame:
    """Recognizer x cell table of McNemar p-values against the reference metric (may be empty)."""
    rows = {}
    for name, rec in results["recognizers"].items():
        row = {
            rf.cell_label(
                c["gallery"], c["probe"]
            ): f"{c['mcnemar']['p_value']:.3g} ({c['mcnemar']['b']}/{c['mcnemar']['c']})"
            for c in rec["cells"]
            if "mcnemar" in c
        }
        if row:
            rows[name] = row
    return pd.DataFrame.from_dict(rows, orient="index").fillna("–")


def verification_table(results: dict) -> pd.DataFrame:
    """Recognizer x cell table of the verification metrics from the saved scores (may be empty):
    ``EER (TAR at FAR 0.1 / 0.01 / 0.001)``, per cent; ``–`` for a TAR that cannot be measured
    (null: FAR below 1 / n_impostor)."""
    rows = {}
    for name, rec in results["recognizers"].items():
        row = {}
        for c in rec["cells"]:
            if (v := c.get("verification")) is not None:
                tar = " / ".join(
                    "–" if t is None else f"{100 * t:.1f}" for t in v["tar_at_far"].values()
                )
                row[rf.cell_label(c["gallery"], c["probe"])] = f"{100 * v['eer']:.2f} ({tar})"
        if row:
            rows[name] = row
    return pd.DataFrame.from_dict(rows, orient="index").fillna("–")


_CELL = re.compile(r"(\S+) (\[[^\]]*\])(?: (.+))?")


def _cell_lines(text: str) -> list[str]:
    """A display cell on up to three lines (accuracy, interval, published and mark) and a
    header ``gallery → probe`` on two: columns a third as wide, so the table fits a page."""
    if m := _CELL.fullmatch(text):
        return [g for g in m.groups() if g]
    gallery, arrow, probe = text.partition(" → ")
    return [gallery, f"→ {probe}"] if arrow else [text]


def _latex(df: pd.DataFrame, *, stem: str, caption: str, experiment_file: str = "") -> str:
    """The accuracy table as a LaTeX float ``tab:<stem>`` (:func:`latex_table`)."""
    again = f"; regenerate with `shbmm run {experiment_file}`" if experiment_file else ""
    return latex_table(
        df,
        caption=caption,
        label=f"tab:{stem}",
        comment=f"{stem}.tex: written by shbmm{again}",
        index_name="recognizer",
        lines=_cell_lines,
        max_columns=4,  # 3 stacked cells of Table 1 and the recognizer fit 345 pt unscaled
    )


def _html_table(df: pd.DataFrame) -> str:
    """An HTML table, every header and cell escaped; a cell marked ``↑`` / ``↓`` gets the
    class ``beyond`` / ``short``."""
    esc = lambda v: html.escape(str(v), quote=True)  # noqa: E731
    head = "".join(f"<th>{esc(c)}</th>" for c in [df.index.name or "", *df.columns])
    body = []
    for idx, row in zip(df.index, df.itertuples(index=False), strict=True):
        cells = []
        for v in row:
            cls = " class='beyond'" if "↑" in str(v) else " class='short'" if "↓" in str(v) else ""
            cells.append(f"<td{cls}>{esc(v)}</td>")
        body.append(f"<tr><th>{esc(idx)}</th>{''.join(cells)}</tr>")
    return f"<table><thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>"


_CSS = """body{font:14px/1.45 system-ui,sans-serif;max-width:1150px;margin:2em auto;color:#222;
padding:0 1em}table{border-collapse:collapse;margin:0.6em 0 1.2em}td,th{border:1px solid #ccc;
padding:4px 8px;font-variant-numeric:tabular-nums;text-align:left}thead th{background:#f3f3f3}
tbody th{font-weight:normal;white-space:nowrap}.muted{color:#666}td.beyond{background:#e3f4e1}
td.short{background:#fbe3e1}figure{margin:0.5em 0 1.5em}img{max-width:min(100%,900px)}
figcaption{color:#555;font-size:13px}"""


def start_figure_worker() -> None:
    """Start the figure worker of :func:`write_tables` now and return at once.

    For a caller with other work to do before the report (:func:`run_experiment
    <shbmm.pipeline.runner.run_experiment>` reading its cache): the worker's start-up (an
    interpreter, matplotlib, pandas and the figure modules) then overlaps that work, and at
    report time it is warm. Without this call, :func:`write_tables` starts it when it needs
    it.
    """
    start_worker(("pandas", rf.__name__, "shbmm.reporting.speed"))


def write_tables(
    results: dict,
    per_probe: pd.DataFrame,
    out: Path,
    *,
    stem: str,
    paper: dict | str | None = None,
    notes: str = "",
    description: str = "",
    cmc_rank: int = 10,
    order: list[str] | None = None,
    bootstrap: int = 1000,
    workers: int | None = None,
) -> dict[str, Path]:
    """Write ``<stem>.md/.csv/.tex`` and ``<stem>_cells.csv`` (:func:`cell_rows`), the figures
    ``cmc``, ``per_illumination``, ``speed_accuracy`` (:mod:`shbmm.reporting.speed`), ``roc``
    and ``det`` (``.png`` and ``.svg``; ROC and DET only when the cells have verification
    metrics), for
    ``paper = "lee2005"`` also ``<stem>_lee2005.md/.csv`` (:mod:`shbmm.reporting.lee2005`),
    and ``report.html``.

    Parameters
    ----------
    results : dict
        The results.json document (with ``provenance``).
    per_probe : pandas.DataFrame
    out : Path
    stem : str
    paper : dict or str, optional
        Published numbers (:func:`cell_table`); a name of :data:`PAPERS` also adds the
        published table to the report.
    notes : str
    description : str
        What the experiment is (its file's ``description``): the LaTeX table's caption, before
        what the numbers are (default the experiment's name).
    cmc_rank : int
        Ranks of the CMC curves.
    order : list of str, optional
        The rig's illuminations in rig order (the per-illumination figure's x axis).
    bootstrap : int
        Replicates of the speed-accuracy chart's subject bootstrap (seed: the run's).
    workers : int, optional
        Processes that draw the figures (:func:`shbmm._util.figworker.draw_figures`): 1 draws
        them all here; 2 or more also in the figure worker, the same bytes. Default: the
        worker too when a second CPU is idle.
    """
    out = Path(out)
    workers = check_int(None, "workers", workers, low=1, none=True)
    numbers, title, published = _paper(paper)
    table = cell_table(results, paper=numbers).rename_axis("recognizer")
    tests, ver = mcnemar_table(results), verification_table(results)
    legend = "rank-1 accuracy (%), [95 % subject-bootstrap interval]" + (
        ", (published) with ↑ beyond it, ↓ short of it" if numbers else ""
    )
    md = f"# {results['experiment']}: {legend}\n\n{markdown_table(table)}\n"
    md += f"\n{notes}\n" if notes else ""
    if not tests.empty:
        md += (
            "\nMcNemar's paired test on the same probes of each metric against the paper's "
            "nearest neighbour (Euclidean), and of each learned recognizer against the paper's "
            "unlearned one (beta-wccn-nn, beta-lda-nn: beta-nn/cosine; delit-weighted-nn, "
            "delit-wccn-nn: delit-nn/correlation): "
            "p-value (probes right only with the reference / only with this one)\n\n"
            + markdown_table(tests.rename_axis("recognizer"))
            + "\n"
        )
    if not ver.empty:
        md += (
            "\nVerification from the saved scores: EER % (TAR % at FAR 0.1 / 0.01 / 0.001)"
            "\n\n" + markdown_table(ver.rename_axis("recognizer")) + "\n"
        )
    paths = {
        "md": atomic_write(out / f"{stem}.md", md),
        "csv": atomic_write(out / f"{stem}.csv", table.to_csv()),
        "cells": atomic_write(
            out / f"{stem}_cells.csv", cell_rows(results, paper=numbers).to_csv(index=False)
        ),
        "tex": atomic_write(
            out / f"{stem}.tex",
            _latex(
                table,
                stem=stem,
                caption=f"{description or results['experiment']}: {legend}.",
                experiment_file=str(results.get("provenance", {}).get("experiment_file", "")),
            ),
        ),
    }
    seed = results.get("provenance", {}).get("seeds", {}).get("bootstrap", 0)
    speed = speed_points(results, per_probe, n_boot=bootstrap, seed=seed)
    # this process draws from the front, the figure worker from the back: ROC and DET need
    # only results.json and their curves' corners from scores.npz (no per-probe rows to send)
    figs = {
        "cmc": (rf.cmc_figure, (results, per_probe, cmc_rank), {}),
        "illumination": (rf.illumination_figure, (results, per_probe, order), {}),
        "speed": (speed_accuracy_figure, (speed,), {"title": results["experiment"]}),
    }
    if not ver.empty:
        curves = rf.score_curves(results, per_probe, out)  # None without scores: the grid
        figs |= {
            "roc": (rf.roc_figure, (results, curves), {}),
            "det": (rf.det_figure, (results, curves), {}),
        }
    files = {
        "cmc": "cmc",
        "illumination": "per_illumination",
        "roc": "roc",
        "det": "det",
        "speed": "speed_accuracy",
    }
    lee = None
    if paper == "lee2005" and "probe_subset" in per_probe:
        lee_paths, lee = write_lee_table(
            per_probe, out, stem=stem, published=LEE2005_TABLE2, published_table=_published_lee()
        )
        paths |= lee_paths
    png = {}
    drawn = draw_figures(figs, workers=workers, freeze=True, modules=(rf.__name__,))
    for key, (png[key], svg) in drawn.items():
        paths[key] = atomic_write(out / f"{files[key]}.png", png[key])
        paths[f"{key}_svg"] = atomic_write(out / f"{files[key]}.svg", svg)
    paths["html"] = atomic_write(
        out / "report.html",
        _html(results, table, legend, notes, tests, ver, png, title, published, lee),
    )
    return paths


def _html(results, table, legend, notes, tests, ver, png, title, published, lee=None) -> str:
    prov = results["provenance"]
    esc = html.escape
    name = esc(results["experiment"])

    def img(key: str, caption: str) -> str:
        if key not in png:
            return ""
        data = base64.b64encode(png[key]).decode()
        return (
            f"<figure><img src='data:image/png;base64,{data}' alt='{esc(caption)}'>"
            f"<figcaption>{esc(caption)}</figcaption></figure>"
        )

    parts = [
        f"<!doctype html><html lang='en'><head><meta charset='utf-8'><title>shbmm · {name}"
        f"</title><style>{_CSS}</style></head><body><h1>{name}</h1>",
        f"<p class='muted'>shbmm {esc(str(prov.get('shbmm')))} · git {esc(str(prov.get('git')))}"
        f" · config {esc(str(prov.get('config_sha256', ''))[:12])} · "
        f"{esc(str(prov.get('machine')))}</p>",
        f"<h2>Rank-1 identification accuracy</h2><p>Each cell: {esc(legend)}.</p>",
        _html_table(table),
        f"<p>{esc(notes)}</p>" if notes else "",
    ]
    if lee is not None:
        parts += [
            "<h2>Error rate (%) by subset, as Lee, Ho &amp; Kriegman 2005, Table 2</h2>"
            "<p>Ours (published number of the corresponding method in parentheses); "
            "the total pools subsets 1-4.</p>",
            _html_table(lee),
        ]
    if published is not None:
        parts += [f"<h2>Published: {esc(title)}</h2>", _html_table(published())]
    if not tests.empty:
        parts += [
            "<h2>McNemar's paired test against Euclidean distance</h2><p>p-value (probes "
            "right only with Euclidean / only with this metric), two-sided, on the same "
            "probes.</p>",
            _html_table(tests.rename_axis("recognizer")),
        ]
    if not ver.empty:
        parts += [
            "<h2>Verification from the saved scores</h2><p>Every probe of a cell against "
            "every gallery image of its split; similarity, higher is more alike. EER % "
            "(TAR % at FAR 0.1 / 0.01 / 0.001).</p>",
            _html_table(ver.rename_axis("recognizer")),
            img("roc", "ROC per cell (dot: equal error rate)"),
            img("det", "DET per cell"),
        ]
    parts += [
        "<h2>Cumulative match characteristic</h2>",
        img("cmc", "CMC per cell: identification rate against rank"),
        "<h2>Accuracy per probe light</h2>",
        img("illumination", "rank-1 accuracy per probe light"),
        "<h2>Speed against accuracy</h2><p>Time per probe: its features (the fit included "
        "where they need it) and matching; accuracy over all the recognizer's probes "
        "(files: <a href='speed_accuracy.png'>speed_accuracy.png</a>, "
        "<a href='speed_accuracy.svg'>.svg</a>).</p>",
        img("speed", "rank-1 accuracy against time per probe, Pareto front dashed"),
        f"<p class='muted'>Skipped images: {len(results.get('skipped', []))}. Regenerate with "
        f"<code>shbmm run {esc(str(prov.get('experiment_file', '')))}</code>.</p></body></html>",
    ]
    return "\n".join(parts)
