"""Regression check of a results.json against a committed baseline (``shbmm check``).

A baseline cell fails when the current accuracy falls below the lower end of the baseline's
**gate interval**, when the two runs scored a different number of probes in it, when McNemar's
paired test (both files carry per-probe outcomes) finds a drop significant at ``alpha`` with more
probes lost than gained, or when the cell is missing from the results. The gate interval is the
95 % Wilson score interval on the effective number of probes, ``n_eff = n / deff``
(:func:`shbmm.scoring.intervals.clustered_ci`); unlike the percentile bootstrap ``ci95`` it
never collapses to [1, 1] at 100 % (28 of 28 right gives [0.879, 1]). It is taken, in order,
from the baseline cell's ``ci95_wilson``; from the baseline's per-probe outcomes of the cell,
with the subjects of the probes from the per_probe.csv beside the results; or, with neither,
from the cell's ``accuracy`` and ``n_probes`` with ``n_eff = n``. Current cells the baseline
lacks are listed as ``new`` and do not fail.

The gate never passes what it cannot read. Exit statuses of ``shbmm check`` (:data:`EXIT`):

====  ===================================================================================
0     pass: every baseline cell is present and none fails
1     regression: a cell below its interval, a paired drop, other probe count, or missing
2     usage: argparse errors (unknown option, no ``--baseline``, ``--alpha`` outside (0, 1))
3     unreadable or invalid file: not found, not JSON, not schema 1, a missing or mistyped
      key, NaN or ±inf anywhere, a fraction outside [0, 1], a bad per_probe.csv
4     incompatible baseline: another ``experiment`` or ``provenance.protocol_sha256``
5     empty baseline: no recognizers, or a recognizer without cells (it would gate nothing)
6     ``--update`` onto its own input (the results file or the per_probe.csv beside it)
7     another configuration under the same name: the results' ``provenance.config_sha256``
      (the experiment file) or ``model_sha256`` is not the baseline's; an easier experiment
      could hide a regression. ``--allow-config-change`` gates it anyway and says so
====  ===================================================================================

Statuses 3–7 come with one line on stderr, ``<file>: <key>: <problem>``, raised here as
:class:`GateError` (a ``ValueError``, the one error form of :mod:`shbmm._util.validation`).
``shbmm check --update`` writes the baseline from the results (with the per-probe outcomes of
per_probe.csv beside them) after the same checks.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
import pandas as pd

from shbmm._util.io import atomic_write
from shbmm._util.validation import ConfigError, check_float, check_int, got
from shbmm.scoring.intervals import clustered_ci
from shbmm.scoring.metrics import mcnemar

__all__ = ["CONFIG_KEYS", "EXIT", "GateError", "check_results", "make_baseline"]

#: Exit status of ``shbmm check`` by outcome (module docstring).
EXIT = {
    "ok": 0,
    "regression": 1,
    "usage": 2,
    "invalid": 3,
    "incompatible": 4,
    "empty": 5,
    "self_update": 6,
    "config_changed": 7,
}

#: The provenance hashes a baseline must share with the results unless a change is allowed.
CONFIG_KEYS = ("config_sha256", "model_sha256")


class GateError(ConfigError):
    """A file the gate refuses; ``status`` is the exit status of ``shbmm check`` (3 to 6).

    Parameters
    ----------
    status : str
        A key of :data:`EXIT`: ``"invalid"``, ``"incompatible"``, ``"empty"``,
        ``"self_update"`` or ``"config_changed"``.
    source, key, problem
        As :class:`~shbmm._util.validation.ConfigError`: the file, the dotted key, the problem.
    """

    def __init__(self, status: str, source, key: str, problem: str):
        super().__init__(source, key, problem)
        self.status = EXIT[status]
        self._kind = status

    def __reduce__(self):
        return type(self), (self._kind, self.source, self.key, self.problem)


def _invalid(path, key: str, problem: str):
    raise GateError("invalid", path, key, problem)


def _cell_id(rec: str, cell: dict) -> str:
    g = ",".join(f"{k}={v}" for k, v in cell["gallery"].items())
    p = ",".join(f"{k}={v}" for k, v in cell["probe"].items())
    return f"{rec} | {g} -> {p}"


def _finite(path, key: str, value) -> None:
    """Refuse NaN and ±inf anywhere in a document, naming the dotted key."""
    if isinstance(value, dict):
        for k, v in value.items():
            _finite(path, f"{key}.{k}" if key else str(k), v)
    elif isinstance(value, list):
        for i, v in enumerate(value):
            _finite(path, f"{key}[{i}]", v)
    elif isinstance(value, float) and not math.isfinite(value):
        _invalid(path, key, f"expected a finite number, got {value!r}")


def _checked(path, key: str, check, value, **kw):
    """``check(path, key, value, **kw)`` with its ConfigError as a GateError ("invalid")."""
    try:
        return check(path, key, value, **kw)
    except ConfigError as exc:
        raise GateError("invalid", path, key, exc.problem) from None


def _interval(path, key: str, value) -> list[float]:
    if not isinstance(value, list) or len(value) != 2:
        _invalid(path, key, f"expected [low, high], {got(value)}")
    lo, hi = (
        _checked(path, f"{key}[{i}]", check_float, v, low=0, high=1) for i, v in enumerate(value)
    )
    if lo > hi:
        _invalid(path, key, f"expected low <= high, got {value!r}")
    return [lo, hi]


def _table(path, key: str, value) -> dict:
    if not isinstance(value, dict):
        _invalid(path, key, f"expected a table, {got(value)}")
    return value


def _check_cell(path, key: str, cell, *, baseline: bool) -> None:
    _table(path, key, cell)
    need = ("gallery", "probe", "accuracy") + (() if baseline else ("n_probes",))
    for k in need:
        if k not in cell:
            _invalid(path, f"{key}.{k}", "missing required key")
    for k in ("gallery", "probe"):
        for name, v in _table(path, f"{key}.{k}", cell[k]).items():
            if not isinstance(v, str | int | float) or isinstance(v, bool):
                _invalid(path, f"{key}.{k}.{name}", f"expected a string or number, {got(v)}")
    _checked(path, f"{key}.accuracy", check_float, cell["accuracy"], low=0, high=1)
    if "n_probes" in cell:
        _checked(path, f"{key}.n_probes", check_int, cell["n_probes"], low=1)
    for k in ("ci95", "ci95_wilson"):
        if k in cell:
            _interval(path, f"{key}.{k}", cell[k])


def _read(path, *, baseline: bool = False) -> dict:
    """Read and check a results document (or a baseline): everything the gate uses."""
    path = Path(path)
    try:
        doc = json.loads(path.read_bytes().decode("utf-8"))
    except FileNotFoundError:
        _invalid(path, "<file>", "file not found")
    except OSError as exc:
        _invalid(path, "<file>", f"cannot be read ({exc.strerror or exc})")
    except UnicodeDecodeError as exc:
        _invalid(path, "<file>", f"not UTF-8 text ({exc.reason} at byte {exc.start})")
    except json.JSONDecodeError as exc:
        _invalid(path, "<file>", f"not valid JSON ({exc})")
    _table(path, "<top level>", doc)
    _finite(path, "", doc)
    for k in ("schema_version", "experiment", "provenance", "recognizers"):
        if k not in doc:
            _invalid(path, k, "missing required key (a results document of schema 1 has it)")
    if doc["schema_version"] != 1 or isinstance(doc["schema_version"], bool):
        _invalid(path, "schema_version", f"expected 1, got {doc['schema_version']!r}")
    if not isinstance(doc["experiment"], str) or not doc["experiment"]:
        _invalid(path, "experiment", f"expected a non-empty string, {got(doc['experiment'])}")
    if "protocol_sha256" not in _table(path, "provenance", doc["provenance"]):
        _invalid(
            path,
            "provenance.protocol_sha256",
            "missing required key (the gate compares it with the other file's)",
        )
    sha = doc["provenance"]["protocol_sha256"]
    if not (isinstance(sha, str) and len(sha) == 64 and set(sha) <= set("0123456789abcdef")):
        _invalid(path, "provenance.protocol_sha256", f"expected a SHA-256 hex digest, {got(sha)}")
    recs = _table(path, "recognizers", doc["recognizers"])
    if baseline and not recs:
        raise GateError("empty", path, "recognizers", "no recognizers: the baseline gates nothing")
    for rec, body in recs.items():
        key = f"recognizers.{rec}"
        cells = _table(path, key, body).get("cells")
        if not isinstance(cells, list):
            _invalid(path, f"{key}.cells", f"expected a list of cells, {got(cells)}")
        if baseline and not cells:
            raise GateError("empty", path, f"{key}.cells", "no cells: this recognizer is ungated")
        seen = set()
        for i, cell in enumerate(cells):
            _check_cell(path, f"{key}.cells[{i}]", cell, baseline=baseline)
            if (cid := _cell_id(rec, cell)) in seen:
                _invalid(path, f"{key}.cells[{i}]", f"a second cell {cid!r}")
            seen.add(cid)
    outcomes = doc.get("per_probe")
    if outcomes is not None:
        for k, v in _table(path, "per_probe", outcomes).items():
            if not isinstance(v, bool):
                _invalid(path, f"per_probe.{k}", f"expected true or false, {got(v)}")
    return doc


def _per_probe(results_path: Path) -> pd.DataFrame | None:
    """The per_probe.csv beside a results file (checked), or None when there is none."""
    p = results_path.parent / "per_probe.csv"
    if not p.is_file():
        return None
    try:
        pp = pd.read_csv(p, dtype={"split": str, "probe": str, "subject": str})
    except (OSError, ValueError, pd.errors.ParserError) as exc:
        _invalid(p, "<file>", f"not a readable CSV table ({str(exc).splitlines()[0]})")
    for col in ("recognizer", "split", "probe", "correct"):
        if col not in pp.columns:
            _invalid(p, col, "missing column")
        if pp[col].isna().any():
            _invalid(p, col, f"missing value in row {int(np.argmax(pp[col].isna())) + 2}")
    if pp["correct"].dtype != bool:
        _invalid(p, "correct", "expected True or False in every row")
    if (twice := _keys(pp).duplicated()).any():
        _invalid(
            p,
            "probe",
            f"row {int(np.argmax(twice)) + 2} repeats a (recognizer, split, "
            "probe) of an earlier row",
        )
    return pp


def _keys(pp: pd.DataFrame) -> pd.Series:
    return pp["recognizer"] + "|" + pp["split"].astype(str) + "|" + pp["probe"].astype(str)


def _same_file(a: Path, b: Path) -> bool:
    if a.resolve() == b.resolve():
        return True
    return a.exists() and b.exists() and os.path.samefile(a, b)


def make_baseline(results_path: str | os.PathLike, baseline_path: str | os.PathLike) -> Path:
    """Write a baseline from a results.json (and its per_probe.csv when present).

    Parameters
    ----------
    results_path : path
        A results.json of schema 1, checked as by :func:`check_results`.
    baseline_path : path
        Where to write (atomically); never the results file or the per_probe.csv beside it.

    Returns
    -------
    Path
        ``baseline_path``.

    Raises
    ------
    GateError
        Status 3 for an invalid results file, 5 when it has no cells, 6 when ``baseline_path``
        is one of the inputs.
    """
    results_path, baseline_path = Path(results_path), Path(baseline_path)
    for src in (results_path, results_path.parent / "per_probe.csv"):
        if _same_file(src, baseline_path):
            problem = f"is the input {src}: --update would overwrite what it reads"
            raise GateError("self_update", baseline_path, "<file>", problem)
    doc = _read(results_path)
    if not any(r["cells"] for r in doc["recognizers"].values()):
        raise GateError("empty", results_path, "recognizers", "no cells: nothing to gate")
    base = {k: doc[k] for k in ("schema_version", "experiment", "provenance", "recognizers")}
    pp = _per_probe(results_path)
    if pp is not None:
        base["per_probe"] = dict(zip(_keys(pp), map(bool, pp["correct"]), strict=True))
    elif "per_probe" in doc:  # a baseline as the results: its outcomes come along
        base["per_probe"] = doc["per_probe"]
    return atomic_write(baseline_path, json.dumps(base, indent=1, allow_nan=False))


def _compatible(
    cur: dict, base: dict, results_path: Path, baseline_path: Path, *, allow_config_change=False
) -> list[str]:
    """Refuse a baseline of another experiment or protocol (status 4), or of another
    configuration or model under the same name (status 7, unless ``allow_config_change``);
    returns the changes allowed, one line each."""
    pairs = [("experiment", cur["experiment"], base["experiment"])]
    pairs += [
        (
            "provenance.protocol_sha256",
            cur["provenance"]["protocol_sha256"],
            base["provenance"]["protocol_sha256"],
        )
    ]
    for key, mine, theirs in pairs:
        if mine != theirs:
            problem = (
                f"the baseline's {theirs!r} is not the results' {mine!r} ({results_path}): "
                "a baseline of another experiment or protocol cannot gate it; write one "
                "for this one with --update"
            )
            raise GateError("incompatible", baseline_path, key, problem)
    changed = []
    for name in CONFIG_KEYS:
        mine, theirs = cur["provenance"].get(name), base["provenance"].get(name)
        if mine != theirs:
            changed.append(
                f"provenance.{name}: the baseline's {str(theirs)[:12]} is not the results' "
                f"{str(mine)[:12]}"
            )
    if changed and not allow_config_change:
        key, _, problem = changed[0].partition(": ")
        raise GateError(
            "config_changed",
            baseline_path,
            key,
            f"{problem} ({results_path}): another configuration under the same name; "
            "gate it anyway with --allow-config-change, or write a baseline with --update",
        )
    return changed


def _gate_interval(cell: dict, outcomes, subjects, path: Path, key: str) -> tuple[float, str]:
    """Lower end of a baseline cell's gate interval and where it came from (module docstring).

    ``outcomes`` (n,) are the baseline's per-probe outcomes of the cell and ``subjects`` (n,)
    their subjects, or None. A ``ci95_wilson`` that does not hold the cell's accuracy, or
    outcomes of another accuracy (a baseline edited by hand), are passed over, and the table
    says so: the cell's accuracy is what the gate compares with.
    """
    acc, n = cell["accuracy"], cell.get("n_probes")
    note = ""
    if "ci95_wilson" in cell:
        lo, hi = cell["ci95_wilson"]
        if lo <= acc <= hi:
            return lo, "ci95_wilson"
        note = " (ci95_wilson not around accuracy)"
    elif outcomes is not None and subjects is not None:
        if n in (None, len(outcomes)) and math.isclose(np.mean(outcomes), acc, abs_tol=1e-12):
            return clustered_ci(outcomes, subjects)[0], "per-probe"
        note = " (per-probe outcomes of another accuracy)"
    if n is None:
        _invalid(
            path,
            f"{key}.n_probes",
            "missing: the gate interval needs n_probes, ci95_wilson or per-probe outcomes",
        )
    return clustered_ci(np.arange(n) < round(acc * n), np.zeros(n))[0], "n_probes" + note


class _Probes:
    """The per-probe outcomes of both runs: the current per_probe.csv and the baseline's."""

    def __init__(self, pp: pd.DataFrame | None, cur: dict, path: Path, baseline: dict | None):
        self.paired = baseline or {}
        self.by_cell, self.now, self.subject = {}, {}, {}
        if pp is not None:
            keys = _keys(pp)
            self.by_cell = _keys_by_cell(pp, cur, path)
            self.now = dict(zip(keys, map(bool, pp["correct"]), strict=True))
            if "subject" in pp:
                self.subject = dict(zip(keys, pp["subject"], strict=True))

    def of(self, cid: str) -> tuple[list[str], list | None, list | None]:
        """Keys of a cell's probes in both runs, the baseline's outcomes and the subjects of all
        of the cell's probes (None unless the baseline has an outcome and a subject for each)."""
        mine = self.by_cell.get(cid, [])
        keys = [k for k in mine if k in self.paired]
        if not keys or len(keys) < len(mine) or not all(k in self.subject for k in keys):
            return keys, None, None
        return keys, [self.paired[k] for k in keys], [self.subject[k] for k in keys]


def check_results(
    results_path: str | os.PathLike,
    baseline_path: str | os.PathLike,
    *,
    alpha: float = 0.05,
    allow_config_change: bool = False,
) -> tuple[bool, pd.DataFrame]:
    """Compare results with a baseline.

    Parameters
    ----------
    results_path, baseline_path : path
        A results.json and a baseline (from :func:`make_baseline`); a per_probe.csv beside the
        results adds the paired test.
    alpha : float, default 0.05
        Significance level of McNemar's test.
    allow_config_change : bool
        Gate results of another experiment file or model under the same name (:data:`CONFIG_KEYS`)
        instead of refusing them (status 7); the changes are in ``table.attrs["config_changed"]``.

    Returns
    -------
    ok : bool
        True when no baseline cell fails (exit status 0, else 1).
    table : pandas.DataFrame
        One row per baseline cell, then one per current cell the baseline lacks: ``cell``,
        ``baseline`` and ``current`` accuracy, ``lower_bound`` (of the gate interval),
        ``interval`` (where it came from), ``p_value`` (McNemar, NaN without per-probe
        outcomes) and ``status`` (``ok``, ``FAIL (...)``, ``MISSING`` or ``new``).

    Raises
    ------
    GateError
        A file the gate refuses, with the exit status of its class (module docstring).
    """
    results_path, baseline_path = Path(results_path), Path(baseline_path)
    cur, base = _read(results_path), _read(baseline_path, baseline=True)
    changed = _compatible(
        cur, base, results_path, baseline_path, allow_config_change=allow_config_change
    )
    now = {_cell_id(r, c): c for r, rec in cur["recognizers"].items() for c in rec["cells"]}
    csv = results_path.parent / "per_probe.csv"
    probes = _Probes(_per_probe(results_path), cur, csv, base.get("per_probe"))
    nan = math.nan
    rows = []
    for rec, brec in base["recognizers"].items():
        for i, c in enumerate(brec["cells"]):
            row = {"cell": (cid := _cell_id(rec, c)), "baseline": c["accuracy"]}
            if cid not in now:
                rows.append(
                    row
                    | dict(lower_bound=nan, interval="", current=nan, p_value=nan, status="MISSING")
                )
                continue
            keys, outcomes, subjects = probes.of(cid)
            key = f"recognizers.{rec}.cells[{i}]"
            lo, source = _gate_interval(c, outcomes, subjects, baseline_path, key)
            acc, n_now, n_base = now[cid]["accuracy"], now[cid]["n_probes"], c.get("n_probes")
            status, p = "ok", nan
            if n_base is not None and n_now != n_base:
                status = f"FAIL ({n_now} probes, baseline {n_base})"
            elif acc < lo:
                status = "FAIL (below interval)"
            if keys:
                t = mcnemar([probes.paired[k] for k in keys], [probes.now[k] for k in keys])
                p = t["p_value"]
                if p < alpha and t["b"] > t["c"] and status == "ok":
                    status = "FAIL (paired drop)"
            rows.append(
                row | dict(lower_bound=lo, interval=source, current=acc, p_value=p, status=status)
            )
    gated = {r["cell"] for r in rows}
    rows += [
        dict(
            cell=cid,
            baseline=nan,
            lower_bound=nan,
            interval="",
            current=c["accuracy"],
            p_value=nan,
            status="new",
        )
        for cid, c in now.items()
        if cid not in gated
    ]
    table = pd.DataFrame(rows)
    table.attrs["config_changed"] = changed
    return bool(table["status"].isin(["ok", "new"]).all()), table


def _keys_by_cell(pp: pd.DataFrame, doc: dict, path: Path) -> dict[str, list[str]]:
    """Per-probe keys (recognizer|split|probe) of every cell of a results document."""
    out: dict[str, list[str]] = {}
    for rec, g in pp.groupby("recognizer", sort=False):
        cells = doc["recognizers"].get(rec, {}).get("cells", [])
        if not cells:
            continue
        gk, pk = list(cells[0]["gallery"]), list(cells[0]["probe"])
        for col in [f"gallery_{k}" for k in gk] + [f"probe_{k}" for k in pk]:
            if col not in g.columns:
                _invalid(path, col, f"missing column (the cells of {rec} need it)")
        parts = [g[f"gallery_{k}"].astype(str).radd(f"{k}=") for k in gk]
        gal = parts[0].str.cat(parts[1:], sep=",") if parts else pd.Series("", index=g.index)
        parts = [g[f"probe_{k}"].astype(str).radd(f"{k}=") for k in pk]
        prb = parts[0].str.cat(parts[1:], sep=",") if parts else pd.Series("", index=g.index)
        cid = f"{rec} | " + gal + " -> " + prb
        for c, k in zip(cid, _keys(g), strict=True):
            out.setdefault(c, []).append(k)
    return out
