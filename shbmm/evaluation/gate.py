"""Regression check of a results.json against a committed baseline.

A cell fails when its accuracy falls below the baseline's 95 % interval (the drop is more than
the baseline's own subject-level uncertainty allows), or when both files carry per-probe outcomes
and McNemar's paired test finds the drop significant at ``alpha`` with more probes lost than
gained. A baseline cell missing from the results fails too. ``shbmm check --update`` writes the
baseline from the results (with the per-probe outcomes of ``per_probe.csv`` beside them).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pandas as pd

from shbmm._util.io import atomic_write
from shbmm.evaluation.metrics import mcnemar

__all__ = ["check_results", "make_baseline"]


def _cell_id(rec: str, cell: dict) -> str:
    g = ",".join(f"{k}={v}" for k, v in cell["gallery"].items())
    p = ",".join(f"{k}={v}" for k, v in cell["probe"].items())
    return f"{rec} | {g} -> {p}"


def _per_probe(results_path: Path) -> pd.DataFrame | None:
    p = results_path.parent / "per_probe.csv"
    return pd.read_csv(p) if p.is_file() else None


def _read(path: Path) -> dict:
    try:
        doc = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise ValueError(f"{path}: file not found") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not valid JSON ({exc})") from None
    if doc.get("schema_version") != 1 or "recognizers" not in doc:
        raise ValueError(f"{path}: expected a results document with schema_version 1")
    return doc


def make_baseline(results_path: str | os.PathLike, baseline_path: str | os.PathLike) -> Path:
    """Write a baseline from a results.json (and its per_probe.csv when present)."""
    results_path = Path(results_path)
    doc = _read(results_path)
    base = {
        "schema_version": 1,
        "experiment": doc["experiment"],
        "provenance": doc.get("provenance", {}),
        "recognizers": doc["recognizers"],
    }
    pp = _per_probe(results_path)
    if pp is not None:
        base["per_probe"] = {
            f"{r.recognizer}|{r.split}|{r.probe}": bool(r.correct) for r in pp.itertuples()
        }
    return atomic_write(baseline_path, json.dumps(base, indent=1))


def check_results(
    results_path: str | os.PathLike, baseline_path: str | os.PathLike, *, alpha: float = 0.05
) -> tuple[bool, pd.DataFrame]:
    """Compare results with a baseline.

    Returns
    -------
    ok : bool
    table : pandas.DataFrame
        One row per baseline cell: baseline and current accuracy, the baseline's lower bound,
        the McNemar p-value when per-probe outcomes exist, and the status.
    """
    results_path = Path(results_path)
    cur, base = _read(results_path), _read(Path(baseline_path))
    now = {_cell_id(r, c): c for r, rec in cur["recognizers"].items() for c in rec["cells"]}
    pp = _per_probe(results_path)
    paired = base.get("per_probe")
    cur_pp = (
        {f"{r.recognizer}|{r.split}|{r.probe}": bool(r.correct) for r in pp.itertuples()}
        if pp is not None
        else None
    )
    by_cell = _keys_by_cell(pp, cur) if pp is not None else {}
    rows = []
    for rec, brec in base["recognizers"].items():
        for c in brec["cells"]:
            cid = _cell_id(rec, c)
            row = {"cell": cid, "baseline": c["accuracy"], "lower_bound": c["ci95"][0]}
            if cid not in now:
                rows.append(
                    row | {"current": float("nan"), "p_value": float("nan"), "status": "MISSING"}
                )
                continue
            acc = now[cid]["accuracy"]
            status, p = ("ok", float("nan"))
            if acc < c["ci95"][0]:
                status = "FAIL (below interval)"
            if paired and cur_pp is not None:
                keys = [k for k in by_cell.get(cid, []) if k in paired]
                if keys:
                    t = mcnemar([paired[k] for k in keys], [cur_pp[k] for k in keys])
                    p = t["p_value"]
                    if p < alpha and t["b"] > t["c"] and status == "ok":
                        status = "FAIL (paired drop)"
            rows.append(row | {"current": acc, "p_value": p, "status": status})
    table = pd.DataFrame(rows)
    return bool((table["status"] == "ok").all()) if len(table) else True, table


def _keys_by_cell(pp: pd.DataFrame, doc: dict) -> dict[str, list[str]]:
    """Per-probe keys (recognizer|split|probe) of every cell of a results document."""
    out: dict[str, list[str]] = {}
    for rec, g in pp.groupby("recognizer", sort=False):
        cells = doc["recognizers"].get(rec, {}).get("cells", [])
        if not cells:
            continue
        gk, pk = list(cells[0]["gallery"]), list(cells[0]["probe"])
        parts = [g[f"gallery_{k}"].astype(str).radd(f"{k}=") for k in gk]
        gal = parts[0].str.cat(parts[1:], sep=",") if parts else pd.Series("", index=g.index)
        parts = [g[f"probe_{k}"].astype(str).radd(f"{k}=") for k in pk]
        prb = parts[0].str.cat(parts[1:], sep=",") if parts else pd.Series("", index=g.index)
        cid = f"{rec} | " + gal + " -> " + prb
        key = rec + "|" + g["split"].astype(str) + "|" + g["probe"].astype(str)
        for c, k in zip(cid, key, strict=True):
            out.setdefault(c, []).append(k)
    return out
