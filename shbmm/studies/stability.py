"""Stress sweeps: rank-1 accuracy and convergence rate against the severity of one effect.

A sweep file is an experiment file (:mod:`shbmm.experiment.config`) with a ``[sweep]``
table (``shbmm run`` on it runs its base experiment). Two kinds:

A **parameter sweep** runs the experiment once per point, each point setting some dotted keys::

    [sweep]
    axis = "Sensor noise"                    # figure title and summary row
    severity = "noise SD factor"             # x-axis label
    values = [0, 1, 2, 4, 8]                 # severity of each point, mildest first
    scale = "linear"                         # x axis: "linear" (default) or "log"
    [sweep.set]                              # per key, one value per point
    "render.read_noise" = [0, 1, 2, 4, 8]
    "render.shot_noise" = [0, 0.05, 0.2, 0.8, 3.2]

A key is ``render.<field>`` (:class:`~shbmm.scene.render.RenderOptions`), ``fit.<field>``
(:class:`~shbmm.fitting.settings.FitSettings`) or ``protocol.<dotted key>`` of the protocol
file (``protocol.subjects.count``, ``protocol.multilight.lights``); each point is validated
as its experiment would be, before anything is rendered.

A **binned sweep** runs the experiment once and bins its probes by a severity of each probe::

    [sweep]
    axis = "Light angle"
    severity = "angle between light and camera axis (°)"
    by = "light_angle"                       # or "yaw_difference"
    edges = [0, 10, 20, 30]                  # bins [e_i, e_i+1), increasing

``light_angle`` is the angle of the probe's light from the frontal camera axis
(:attr:`shbmm.scene.rigs.Illumination.angle`; single-light probes only), ``yaw_difference``
the absolute yaw between the gallery's and the probe's camera. A bin's severity is the mean
severity of its probes; empty bins are left out.

Each point gives, per recognizer, the pooled rank-1 accuracy of its probes with the
subject-bootstrap interval (:func:`shbmm.scoring.metrics.bootstrap_ci`, ``[report]
bootstrap`` and ``seed``), and the convergence rate: the share of the point's probe images whose
fit converged (``Features.converged``). Fits are the runner's, cached: points share every fit
they have in common. :mod:`shbmm.studies.stability_report` draws and tabulates them.
"""

from __future__ import annotations

import copy
import dataclasses
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from shbmm._util.io import check_output
from shbmm._util.provenance import cache_root
from shbmm._util.validation import (
    ConfigError,
    check_choice,
    check_float,
    check_list,
    check_str,
    check_table,
    fail,
    got,
    load_toml,
)
from shbmm.experiment.config import Experiment, load_experiment
from shbmm.experiment.protocol import parse_protocol, protocol_rig
from shbmm.experiment.shipped import resolve_experiment
from shbmm.pipeline.engine import evaluate
from shbmm.scoring.intervals import bootstrap_ci

__all__ = ["BINS", "COLUMNS", "Sweep", "load_sweep", "load_sweeps", "run_sweep", "summarise_point"]

_SWEEP = ("axis", "severity", "values", "scale", "set", "by", "edges")
#: Per-probe severities of a binned sweep: name -> what it measures.
BINS = {
    "light_angle": "angle (°) of the probe's light from the frontal camera axis",
    "yaw_difference": "absolute yaw (°) between the gallery's and the probe's camera",
}
#: Columns of a sweep's result table.
COLUMNS = (
    "sweep",
    "axis",
    "severity_label",
    "scale",
    "point",
    "severity",
    "recognizer",
    "accuracy",
    "ci_low",
    "ci_high",
    "n_probes",
    "converged",
    "n_images",
)


@dataclass(frozen=True)
class Sweep:
    """A parsed, validated sweep file.

    Attributes
    ----------
    name : str
        The experiment's name (figure file stem).
    path : Path
    axis, severity_label, scale : str
    base : Experiment
        The file as an experiment.
    points : tuple of (float, Experiment)
        Parameter sweep: each point's severity and experiment; a binned sweep has one point,
        ``(nan, base)``.
    by : str or None
        A binned sweep's per-probe severity (:data:`BINS`).
    edges : tuple of float
    """

    name: str
    path: Path
    axis: str
    severity_label: str
    scale: str
    base: Experiment
    points: tuple
    by: str | None = None
    edges: tuple = ()


def _number(src, key, v):
    return check_float(src, key, v)


def _set_point(path: Path, base: Experiment, keys: dict, i: int) -> Experiment:
    """The experiment of point ``i``: ``base`` with every ``keys[k][i]`` set."""
    render, fit, proto = {}, {}, {}
    for key, values in keys.items():
        head, _, rest = key.partition(".")
        (render if head == "render" else fit if head == "fit" else proto)[rest] = values[i]
    exp = base
    for table, changes, cls_of in (("render", render, base.render), ("fit", fit, base.fit)):
        fields = {f.name for f in dataclasses.fields(cls_of)}
        for k in changes:
            if k not in fields:
                fail(path, f"sweep.set.{table}.{k}", "unknown field", sorted(fields))
        if not changes:
            continue
        try:
            exp = dataclasses.replace(exp, **{table: dataclasses.replace(cls_of, **changes)})
        except ConfigError as exc:
            fail(path, f"sweep.set.{table}.{exc.key}[{i}]", exc.problem, exc.allowed)
    if proto:
        pfile = base.protocol.path
        doc = copy.deepcopy(load_toml(pfile)[0])
        for dotted, value in proto.items():
            node, parts = doc, dotted.split(".")
            for part in parts[:-1]:
                node = node.setdefault(part, {})
                if not isinstance(node, dict):
                    fail(
                        path, f"sweep.set.protocol.{dotted}", f"{part!r} of {pfile} is not a table"
                    )
            node[parts[-1]] = value
        try:
            protocol = parse_protocol(doc, source=str(pfile))
        except ConfigError as exc:  # named by the key set (the protocol's own key if another)
            key = exc.key if exc.key in proto else next(iter(proto))
            problem = exc.problem if key == exc.key else f"makes {exc.key} {exc.problem}"
            fail(path, f"sweep.set.protocol.{key}[{i}]", problem, exc.allowed)
        exp = dataclasses.replace(exp, protocol=dataclasses.replace(protocol, path=pfile))
    return exp


def load_sweep(path: str | os.PathLike) -> Sweep:
    """Read and validate a sweep file (module docstring) and every point's experiment.

    Raises
    ------
    ValueError
        One line ``<file>: <dotted.key>: <problem>[; allowed: ...]`` for the first problem.
    """
    path = resolve_experiment(path)  # or a shipped one's name: "stability/noise"
    base = load_experiment(path)
    doc = load_toml(path)[0]
    if "sweep" not in doc:
        fail(path, "sweep", "missing required table (a sweep file is an experiment with [sweep])")
    sw = check_table(path, "sweep", doc["sweep"], _SWEEP, required=("axis", "severity"))
    axis = check_str(path, "sweep.axis", sw["axis"])
    label = check_str(path, "sweep.severity", sw["severity"])
    scale = check_choice(path, "sweep.scale", sw.get("scale", "linear"), ("linear", "log"))
    if ("by" in sw) == ("set" in sw):
        fail(path, "sweep", "expected exactly one of set (a parameter sweep), by (a binned sweep)")
    if "by" in sw:
        for k in ("values", "set"):
            if k in sw:
                fail(path, f"sweep.{k}", "only for a parameter sweep (with sweep.set)")
        by = check_choice(path, "sweep.by", sw["by"], BINS)
        if "edges" not in sw:
            fail(path, "sweep.edges", "missing required key (bin edges, increasing)")
        edges = check_list(path, "sweep.edges", sw["edges"], item=_number, min_len=2)
        if np.any(np.diff(edges) <= 0):
            fail(path, "sweep.edges", f"expected increasing edges, got {edges}")
        return Sweep(
            base.name, path, axis, label, scale, base, ((float("nan"), base),), by, tuple(edges)
        )
    if "edges" in sw:
        fail(path, "sweep.edges", "only for a binned sweep (with sweep.by)")
    if "values" not in sw:
        fail(path, "sweep.values", "missing required key (the severity of each point)")
    values = check_list(path, "sweep.values", sw["values"], item=_number, min_len=2)
    steps = np.diff(values)
    if not (np.all(steps > 0) or np.all(steps < 0)):
        fail(
            path,
            "sweep.values",
            f"expected strictly increasing or decreasing severities, got {values}",
        )
    if scale == "log" and min(values) <= 0:
        fail(path, "sweep.scale", f"a log axis needs severities > 0, got {values}")
    keys = check_table(
        path, "sweep.set", sw["set"], sw["set"] if isinstance(sw["set"], dict) else ()
    )
    if not keys:
        fail(path, "sweep.set", "expected at least one key to set")
    for key, vals in keys.items():
        if key.partition(".")[0] not in ("render", "fit", "protocol") or "." not in key:
            fail(
                path,
                f"sweep.set.{key}",
                "unknown key",
                ["render.<field>", "fit.<field>", "protocol.<dotted key>"],
            )
        if not isinstance(vals, list) or len(vals) != len(values):
            fail(
                path,
                f"sweep.set.{key}",
                f"expected a list of {len(values)} values (one per sweep.values), {got(vals)}",
            )
    points = tuple((float(v), _set_point(path, base, keys, i)) for i, v in enumerate(values))
    return Sweep(base.name, path, axis, label, scale, base, points)


def load_sweeps(folder: str | os.PathLike, only=None, *, key: str = "only") -> list[Sweep]:
    """Every sweep file ``*.toml`` of a folder, by file name.

    Parameters
    ----------
    folder : path-like
        A folder of sweep files (``eval/stability``).
    only : sequence of str, optional
        Names (``name =`` of the files) to keep; an unknown one is an error naming ``key``.
    key : str
        The option named in the error of an unknown name (``--only``).

    Returns
    -------
    list of Sweep
        In file-name order.

    Raises
    ------
    ConfigError
        One line for the first bad file; ``<file>: name: ...`` naming both files when two
        sweeps share a name, or names equal but for case: a sweep's name is the stem of its
        figure files and its key in ``points.csv`` and the summary, so the two would merge
        into one curve and one row (and overwrite each other's figure on a file system
        that ignores case). Every file of the folder is checked, selected by ``only`` or not.
    """
    folder = Path(folder)
    if not folder.is_dir():
        fail(folder, "<folder>", "not a folder of sweep files")
    sweeps = [load_sweep(p) for p in sorted(folder.glob("*.toml"))]
    if not sweeps:
        fail(folder, "<folder>", "holds no sweep file (*.toml)")
    first: dict[str, Sweep] = {}
    for sw in sweeps:
        other = first.setdefault(sw.name.casefold(), sw)
        if other is not sw:
            same = (
                "is also" if other.name == sw.name else f"differs only in case from {other.name!r},"
            )
            fail(
                sw.path,
                "name",
                f"{sw.name!r} {same} the name of {other.path}: their figures "
                f"({sw.name}.png/.svg) and summary rows would be one; give each sweep its own name",
            )
    names = [s.name for s in sweeps]
    for i, name in enumerate(only or ()):
        check_choice(None, f"{key}[{i}]", name, names)
    return [s for s in sweeps if not only or s.name in only]


def _severities(by: str, per_probe: pd.DataFrame, protocol) -> np.ndarray:
    """(p,) per-probe severity of a binned sweep (NaN where it has none)."""
    rig = protocol_rig(protocol)
    if by == "light_angle":
        ill = rig.illuminations
        return np.array(
            [ill[n].angle if n in ill else np.nan for n in per_probe["probe_illumination"]]
        )
    if "gallery_pose" not in per_probe:
        fail(
            protocol.source,
            "cells.rows",
            "yaw_difference needs the gallery pose of each split",
            ["pose"],
        )
    yaw = {p: v[0] for p, v in rig.poses.items()}
    return np.abs(
        per_probe["probe_pose"].map(yaw).to_numpy(float)
        - per_probe["gallery_pose"].map(yaw).to_numpy(float)
    )


def summarise_point(
    per_probe: pd.DataFrame, converged: pd.Series, recognizers, *, n_boot: int = 1000, seed: int = 0
) -> list[dict]:
    """Per recognizer: pooled rank-1 accuracy, its subject-bootstrap interval, probe count, and
    the convergence rate of the probe images.

    Parameters
    ----------
    per_probe : pandas.DataFrame
        Rows of :func:`shbmm.pipeline.recognition.recognise` (``recognizer, probe, subject,
        correct``) of one point or bin.
    converged : pandas.Series
        image id -> bool (the fit converged).
    recognizers : sequence of str
        Every recognizer of the point; one without rows gets NaN accuracy and 0 probes.
    n_boot, seed
        Of :func:`~shbmm.scoring.metrics.bootstrap_ci`.

    Returns
    -------
    list of dict
        ``recognizer, accuracy, ci_low, ci_high, n_probes, converged`` (share of the distinct
        probe images of the point whose fit converged, over all recognizers).
    """
    probes = pd.unique(per_probe["probe"]) if len(per_probe) else np.array([], dtype=object)
    rate = float(converged.loc[probes].mean()) if len(probes) else float("nan")
    out = []
    for name in recognizers:
        rows = per_probe[per_probe["recognizer"] == name]
        if rows.empty:
            acc, lo, hi = (float("nan"),) * 3
        else:
            acc = float(rows["correct"].mean())
            lo, hi = bootstrap_ci(rows, n_boot=n_boot, seed=seed)
        out.append(
            {
                "recognizer": name,
                "accuracy": acc,
                "ci_low": lo,
                "ci_high": hi,
                "n_probes": len(rows),
                "converged": rate,
            }
        )
    return out


def _per_probe(exp: Experiment, cache: Path, workers, progress) -> tuple[pd.DataFrame, pd.Series]:
    """Per-probe rows of every recognizer of one experiment and each image's converged flag
    (:func:`shbmm.pipeline.evaluate`: fits cached, learned recognizers learn on the world)."""
    ev = evaluate(exp, cache=cache, workers=workers, progress=progress)
    feats = ev.features
    return ev.per_probe, pd.Series(np.asarray(feats.converged, bool), index=feats.image_ids)


def run_sweep(sweep: Sweep, *, cache=None, workers=None, progress=None) -> pd.DataFrame:
    """Every point of a sweep (fits cached under ``cache``, :func:`compute_features`).

    Parameters
    ----------
    sweep : Sweep
    cache : path-like, optional
        Cache folder (:func:`shbmm._util.provenance.cache_root`).
    workers : int, optional
        Overrides each point's ``[run] workers``.
    progress : callable, optional
        ``progress(n_images)`` returns the callable a point's fits report to.

    Returns
    -------
    pandas.DataFrame
        :data:`COLUMNS`, one row per (point, recognizer), points mildest first; ``n_images``
        is the number of the point's probe images.
    """
    fit_cache = check_output(cache_root(cache), key="cache")
    rows = []
    meta = {
        "sweep": sweep.name,
        "axis": sweep.axis,
        "severity_label": sweep.severity_label,
        "scale": sweep.scale,
    }
    for k, (severity, exp) in enumerate(sweep.points):
        per_probe, converged = _per_probe(exp, fit_cache, workers, progress)
        report = {"n_boot": exp.report["bootstrap"], "seed": exp.report["seed"]}
        if sweep.by is None:
            groups = [(k, severity, per_probe)]
        else:  # point = bin number
            sev = _severities(sweep.by, per_probe, exp.protocol)
            bins = np.digitize(sev, sweep.edges) - 1  # NaN and outside the edges: no bin
            ok = np.isfinite(sev) & (bins >= 0) & (bins < len(sweep.edges) - 1)
            groups = [
                (int(b), float(sev[ok & (bins == b)].mean()), per_probe[ok & (bins == b)])
                for b in np.unique(bins[ok])
            ]
        for point, value, group in groups:
            n_images = int(group["probe"].nunique())
            for rec in summarise_point(group, converged, exp.recognizers, **report):
                rows.append(
                    {**meta, "point": point, "severity": value, **rec, "n_images": n_images}
                )
    return pd.DataFrame(rows, columns=list(COLUMNS))
