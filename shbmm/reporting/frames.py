"""Finished runs as pandas DataFrames, for notebooks.

>>> from shbmm.reporting import load_run                 # doctest: +SKIP
>>> r = load_run("reports/quick")                        # doctest: +SKIP
>>> r.cells.pivot(index="recognizer", columns="probe_pose", values="eer")  # doctest: +SKIP

:func:`load_run` reads a finished run folder into a :class:`Run`;
:func:`shbmm.studies.runs.run` runs an experiment and returns the same. Figures are drawn
without pyplot (:mod:`shbmm._util.plotting`), so the caller's matplotlib backend and pyplot
state are left as they were.
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

import numpy as np
import pandas as pd

from shbmm._util.validation import fail
from shbmm.scoring.scores import SCORES_FILE, load_scores, scores_frame
from shbmm.scoring.verification import FAR_LEVELS

__all__ = ["Run", "cells_frame", "load_run"]


@dataclasses.dataclass
class Run:
    """A finished run as DataFrames.

    Attributes
    ----------
    results : dict
        The results.json document.
    cells : pandas.DataFrame
        One row per (recognizer, cell): :func:`cells_frame`.
    per_probe : pandas.DataFrame
        per_probe.csv: one row per (recognizer, split, probe) with its rank, prediction and
        distance (:func:`shbmm.pipeline.recognition.recognise`).
    scores : pandas.DataFrame
        Every similarity score (higher is more alike): one row per (recognizer, split, probe,
        gallery image), :func:`shbmm.scoring.scores.scores_frame`.
    path : Path or None
        The run folder, None when the run was written to a temporary folder.
    """

    results: dict
    cells: pd.DataFrame
    per_probe: pd.DataFrame
    scores: pd.DataFrame
    path: Path | None = None


def _number(value) -> float:
    """A results.json number as a float: NaN for an undefined one (null: a TAR at a FAR below
    1/n_impostor, :func:`shbmm.scoring.verification.far_measurable`) or a missing one."""
    return float("nan") if value is None else float(value)


def cells_frame(results: dict) -> pd.DataFrame:
    """The cells of a results document as a table.

    Parameters
    ----------
    results : dict
        A results.json document.

    Returns
    -------
    pandas.DataFrame
        One row per (recognizer, cell): ``recognizer``, ``gallery_<condition>`` and
        ``probe_<condition>`` columns, ``accuracy``, ``ci95_low``, ``ci95_high`` (the subject
        bootstrap), ``wilson_low``, ``wilson_high`` (Wilson on the effective probes), ``n_probes``,
        ``n_genuine``, ``n_impostor`` (the pairs the verification metrics count),
        ``ms_per_probe``, ``eer``, ``tar_at_far_0.1`` / ``0.01`` / ``0.001`` (NaN where the cell
        has no verification metrics) and ``mcnemar_p`` (NaN without the paired test).
    """
    rows = []
    for name, rec in results["recognizers"].items():
        for c in rec["cells"]:
            v = c.get("verification", {})
            wilson = c.get("ci95_wilson") or (np.nan, np.nan)
            rows.append(
                {
                    "recognizer": name,
                    **{f"gallery_{k}": x for k, x in c["gallery"].items()},
                    **{f"probe_{k}": x for k, x in c["probe"].items()},
                    "accuracy": c["accuracy"],
                    "ci95_low": c["ci95"][0],
                    "ci95_high": c["ci95"][1],
                    "wilson_low": wilson[0],
                    "wilson_high": wilson[1],
                    "n_probes": c["n_probes"],
                    "n_genuine": v.get("n_genuine", np.nan),
                    "n_impostor": v.get("n_impostor", np.nan),
                    "ms_per_probe": c["ms_per_probe"],
                    "eer": v.get("eer", float("nan")),
                    **{
                        f"tar_at_far_{f:g}": _number(v.get("tar_at_far", {}).get(f"{f:g}"))
                        for f in FAR_LEVELS
                    },
                    "mcnemar_p": c.get("mcnemar", {}).get("p_value", float("nan")),
                }
            )
    return pd.DataFrame(rows)


def load_run(folder: str | os.PathLike) -> Run:
    """Read a finished ``shbmm run`` folder (results.json, per_probe.csv, scores.npz).

    Raises
    ------
    ConfigError
        ``<folder>: results.json: not found ...`` for a folder that holds no finished run;
        a run written before scores were kept has an empty ``scores`` table.
    """
    folder = Path(folder)
    path = folder / "results.json"
    if not path.is_file():
        fail(folder, "results.json", "not found (not a finished `shbmm run` output folder)")
    results = json.loads(path.read_text(encoding="utf-8"))
    pp = folder / "per_probe.csv"
    per_probe = (
        pd.read_csv(pp, dtype={"split": str, "probe": str, "subject": str, "predicted": str})
        if pp.is_file()
        else pd.DataFrame()
    )
    scores = (
        scores_frame(*load_scores(folder / SCORES_FILE))
        if (folder / SCORES_FILE).is_file()
        else scores_frame([], pd.DataFrame())
    )
    return Run(results, cells_frame(results), per_probe, scores, folder)
