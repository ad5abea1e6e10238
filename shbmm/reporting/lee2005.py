"""A Yale-B run in the layout of Lee, Ho & Kriegman 2005, Table 2 [1]_: error rate (%) by subset.

Conventions
-----------
- Columns are Lee et al.'s: subsets 1 & 2 pooled, subset 3, subset 4, and the total over the
  probes of subsets 1-4 (pooled, so a subset weighs by its number of probes, as Lee et al.'s
  total does: 0.27·23.3 + 0.31·73.6 = 29.1 for correlation). Subset 5 is not in their table.
- A cell is ``100 · (1 − rank-1 accuracy)`` over the per-probe rows (``probe_subset``,
  ``correct``) of every split of the run: a rank-1 tie counts as an error
  (:mod:`shbmm.scoring.metrics`).
- Published numbers sit beside ours where one of Lee et al.'s methods corresponds
  (:data:`LEE_ROWS`), in parentheses; the full published table follows ours in the report.
  Lee et al. used 10 real Yale B subjects, frontal pose, 45 lights of subsets 1-4, gallery
  from subsets 1-2 where a method needs several images; ours use the run's protocol (for
  ``yaleb_subsets``: one gallery image under the frontal light, 10 synthetic subjects).

References
----------
.. [1] K.-C. Lee, J. Ho, D. J. Kriegman, "Acquiring linear subspaces for face recognition under
   variable lighting", IEEE TPAMI 27(5), 2005. :doi:`10.1109/TPAMI.2005.92`
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from shbmm._util.io import atomic_write
from shbmm._util.validation import fail

__all__ = ["LEE_GROUPS", "LEE_ROWS", "lee_error_table", "write_lee_table"]

#: Lee et al.'s columns: name -> the Yale subsets pooled in it.
LEE_GROUPS = {"subsets 1 & 2": (1, 2), "subset 3": (3,), "subset 4": (4,), "total": (1, 2, 3, 4)}

#: Our preset -> the row of Lee et al.'s Table 2 it corresponds to (shown beside it): raw-pixel
#: correlation; the harmonic subspace on all samples (its basis has no cast shadows, nor are
#: they left out) and on the inlier samples (cast shadows accounted for, by leaving the
#: shadowed samples out rather than rendering them into the basis as Lee et al. do);
#: Eigenfaces with and without the first 3 components (ours trained on the one gallery image
#: per subject, theirs on subsets 1-2).
LEE_ROWS = {
    "raw-pixels": "correlation (nearest neighbour on pixels)",
    "eigenfaces": "eigenfaces",
    "eigenfaces-no3": "eigenfaces without first 3",
    "harmonic-nn-all": "harmonic images, no cast shadow",
    "harmonic-nn": "harmonic images, cast shadow",
}


def lee_error_table(per_probe: pd.DataFrame, published: dict | None = None) -> pd.DataFrame:
    """Error % of every recognizer of a run by Lee et al.'s subset groups.

    Parameters
    ----------
    per_probe : pandas.DataFrame
        Per-probe rows (``recognizer``, ``probe_subset``, ``correct``).
    published : dict, optional
        Lee et al.'s rows, method -> (subsets 1 & 2, 3, 4, total) %
        (:data:`shbmm.reporting.report.LEE2005_TABLE2`); with it, the published numbers of
        the :data:`LEE_ROWS` row go beside ours.

    Returns
    -------
    pandas.DataFrame
        Index ``recognizer`` (results order); per group ``<group> error %`` (NaN without
        probes), ``<group> probes`` and ``<group> published %`` (NaN where none); and
        ``published as`` (Lee et al.'s method, or empty).
    """
    for col in ("recognizer", "probe_subset", "correct"):
        if col not in per_probe:
            fail(
                None,
                "per_probe",
                f"no column {col!r}: the Lee et al. table needs per-probe "
                "rows of a protocol with Yale subsets",
            )
    published = published or {}
    subset = pd.to_numeric(per_probe["probe_subset"], errors="coerce").to_numpy()
    wrong = ~per_probe["correct"].astype(bool).to_numpy()
    rows = {}
    for name in dict.fromkeys(per_probe["recognizer"]):
        mine = (per_probe["recognizer"] == name).to_numpy()
        method = LEE_ROWS.get(str(name).partition("/")[0], "")
        pub = published.get(method)
        row = {}
        for j, (group, subsets) in enumerate(LEE_GROUPS.items()):
            sel = mine & np.isin(subset, subsets)
            row[f"{group} error %"] = 100.0 * wrong[sel].mean() if sel.any() else np.nan
            row[f"{group} probes"] = int(sel.sum())
            row[f"{group} published %"] = float(pub[j]) if pub is not None else np.nan
        rows[name] = row | {"published as": method}
    return pd.DataFrame.from_dict(rows, orient="index").rename_axis("recognizer")


def _formatted(table: pd.DataFrame) -> pd.DataFrame:
    """``ours (published)`` per group, as the report's tables write them."""
    out = {}
    for group in LEE_GROUPS:
        ours, pub = table[f"{group} error %"], table[f"{group} published %"]
        out[group] = [
            ("–" if np.isnan(o) else f"{o:.1f}") + ("" if np.isnan(p) else f" ({p:g})")
            for o, p in zip(ours, pub, strict=True)
        ]
    out["published as"] = [m or "–" for m in table["published as"]]
    return pd.DataFrame(out, index=table.index)


def write_lee_table(
    per_probe: pd.DataFrame,
    out: Path,
    *,
    stem: str,
    published: dict,
    published_table: pd.DataFrame | None = None,
) -> tuple[dict, pd.DataFrame]:
    """Write ``<stem>_lee2005.md`` and ``<stem>_lee2005.csv``.

    Parameters
    ----------
    per_probe : pandas.DataFrame
    out : Path
    stem : str
    published : dict
        Lee et al.'s rows (:func:`lee_error_table`).
    published_table : pandas.DataFrame, optional
        Their whole table, appended to the Markdown.

    Returns
    -------
    (dict, pandas.DataFrame)
        Paths by ``lee_md`` / ``lee_csv``, and the formatted table (for report.html).
    """
    from shbmm.reporting.tables import markdown_table

    table = lee_error_table(per_probe, published)
    shown = _formatted(table)
    n = {g: int(table[f"{g} probes"].max()) for g in LEE_GROUPS}
    md = (
        f"# {stem}: error rate (%) by subset in the layout of Lee, Ho & Kriegman 2005, "
        "Table 2 (published number in parentheses)\n\n" + markdown_table(shown) + "\n\n"
        "Probes per column (a recognizer run on all of them): "
        + ", ".join(f"{g} {k}" for g, k in n.items())
        + ". Rank-1 errors, ties counted as "
        "errors; the total pools the probes of subsets 1-4.\n"
    )
    if published_table is not None:
        md += (
            "\nPublished (Lee, Ho & Kriegman 2005, Table 2; real Yale B, 10 subjects):\n\n"
            + markdown_table(published_table)
            + "\n"
        )
    paths = {
        "lee_md": atomic_write(Path(out) / f"{stem}_lee2005.md", md),
        "lee_csv": atomic_write(Path(out) / f"{stem}_lee2005.csv", table.to_csv()),
    }
    return paths, shown
