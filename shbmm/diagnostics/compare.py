"""Speed as a ratio: one experiment run by two checkouts side by side, alternating, same machine.

``shbmm bench compare EXPERIMENT --against REV`` runs ``shbmm run EXPERIMENT`` with the code of
git revision ``REV`` (a temporary ``git worktree``, or a checkout folder given as ``REV``) and
with this checkout's code, in rounds A B, B A, A B ... (:func:`run_order`), so that a load on a
shared machine falls on both and neither side always runs right after the other (a cold run
right after one that wrote gigabytes of cache is slower). It prints the median wall time
and the peak memory of each, their ratio, and whether the two gave the same cells. Both
sides read the same experiment and protocol files (this checkout's), each with caches of its own:

- ``cold``: every run from an empty cache (the model build included);
- warm (default): a first run of each side fills its cache and is not counted;
- ``edit=(old, new)``: warm, and each counted run then runs the experiment with the text ``old``
  replaced by ``new`` (e.g. a recognizer's metric) from a fresh copy of the filled cache, so
  every repeat measures "a rerun after changing only that".

Peak memory is the largest resident set of any process of the run (``wait4``'s ``ru_maxrss``,
as ``/usr/bin/time -v`` reports it).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from shbmm._util.validation import check_int, fail

__all__ = ["compare_runs", "run_order", "same_cells"]

# Runs the CLI of whichever checkout is first on PYTHONPATH (old layouts have no __main__).
_MAIN = "import sys; from shbmm.cli import main; sys.exit(main(sys.argv[1:]))"


def _git(root: Path, *args: str) -> str:
    done = subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True)
    if done.returncode:
        line = (done.stderr.strip().splitlines() or ["git failed"])[-1]
        fail(None, "against", f"git {' '.join(args)}: {line}")
    return done.stdout.strip()


def _run(checkout: Path, experiment: Path, out: Path, cache: Path, workers) -> tuple[float, float]:
    """(wall seconds, peak RSS MB) of one ``shbmm run`` with the code of ``checkout``."""
    # from the checkout: ``python -c`` puts the working directory first on sys.path
    env = {**os.environ, "PYTHONPATH": str(checkout), "SHBMM_CACHE": str(cache)}
    cmd = [sys.executable, "-c", _MAIN, "run", str(experiment), "--out", str(out)]
    cmd += ["--workers", str(workers)] if workers else []
    os.sync()  # the other side's files written out first: their write-back is not timed here
    t = time.perf_counter()
    proc = subprocess.Popen(
        cmd, env=env, cwd=checkout, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t
    err = proc.stderr.read().decode(errors="replace").strip().splitlines()
    proc.stderr.close()
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode:
        fail(
            None,
            str(checkout),
            f"shbmm run failed ({proc.returncode}): {err[-1] if err else 'no message'}",
        )
    return wall, usage.ru_maxrss / 1024.0


def _absolute_protocol(text: str, experiment: Path) -> str:
    """The experiment file's text with its ``protocol`` path made absolute."""
    import tomllib

    rel = tomllib.loads(text).get("protocol")
    if not isinstance(rel, str) or f'"{rel}"' not in text:
        fail(experiment, "protocol", "expected a quoted path to rewrite for the edited copy")
    return text.replace(f'"{rel}"', json.dumps(str((experiment.parent / rel).resolve())), 1)


def _check_imports(checkout: Path) -> None:
    """Refuse a checkout whose runs would import another checkout's shbmm."""
    env = {**os.environ, "PYTHONPATH": str(checkout)}
    where = subprocess.run(
        [sys.executable, "-c", "import shbmm; print(shbmm.__file__)"],
        env=env,
        cwd=checkout,
        capture_output=True,
        text=True,
    )
    got = Path(where.stdout.strip()).resolve()
    if where.returncode or Path(checkout).resolve() not in got.parents:
        fail(None, str(checkout), f"its shbmm is not the one imported ({got or where.stderr})")


def same_cells(a: dict, b: dict) -> tuple[int, int]:
    """(equal, compared) cells of two results.json documents: each cell of a recognizer both
    ran, equal when its accuracy and number of probes are."""
    equal = total = 0
    for name in set(a["recognizers"]) & set(b["recognizers"]):
        key = lambda c: json.dumps([c["gallery"], c["probe"]], sort_keys=True)  # noqa: E731
        cb = {key(c): c for c in b["recognizers"][name]["cells"]}
        for c in a["recognizers"][name]["cells"]:
            total += 1
            o = cb.get(key(c))
            equal += o is not None and (o["accuracy"], o["n_probes"]) == (
                c["accuracy"],
                c["n_probes"],
            )
    return equal, total


def run_order(repeats: int) -> list[tuple[int, str]]:
    """The counted runs ``(round, side)``: ``against`` first in even rounds, ``this`` first in
    odd ones (A B, B A, ...), so that with an even ``repeats`` each side runs first and second
    equally often."""
    sides = ("against", "this")
    return [(r, k) for r in range(repeats) for k in (sides if r % 2 == 0 else sides[::-1])]


def compare_runs(
    experiment,
    against: str,
    *,
    repeats: int = 3,
    cold: bool = False,
    edit: tuple[str, str] | None = None,
    workers: int | None = None,
    root: str | os.PathLike | None = None,
) -> dict:
    """Run ``experiment`` with the code of ``against`` and of ``root``, alternating.

    Parameters
    ----------
    experiment : path-like
        An experiment file (both sides read it and its protocol).
    against : str
        A git revision of ``root``'s repository, or a folder holding another checkout.
    repeats : int, default 3
        Counted runs per side.
    cold : bool
        Every run from an empty cache.
    edit : (str, str), optional
        ``(old, new)``: count reruns of the experiment with ``old`` replaced by ``new``.
    workers : int, optional
        ``--workers`` of each run (default: the experiment's).
    root : path-like, optional
        This checkout (default: the one this module is imported from).

    Returns
    -------
    dict
        ``against`` and ``this`` (label, ``wall_s`` and ``peak_mb`` lists, their medians; when
        warm also ``first_s`` and ``first_peak_mb``, the run that filled the empty cache),
        ``ratio`` (median wall time of ``against`` over this one's), ``cells`` ((equal,
        compared) of the last runs) and the mode.
    """
    repeats = check_int(None, "repeats", repeats, low=1)
    root = Path(root) if root is not None else Path(__file__).resolve().parents[2]
    experiment = Path(experiment).resolve()
    if not experiment.is_file():
        fail(None, "experiment", f"no such file: {experiment}")
    text = experiment.read_text()
    if edit is not None and edit[0] not in text:
        fail(None, "edit", f"{edit[0]!r} does not occur in {experiment}")
    if cold and edit is not None:
        fail(None, "edit", "a rerun after an edit is a warm measurement: drop --cold")
    scratch = Path(tempfile.mkdtemp(prefix="shbmm-compare-"))
    try:
        if Path(against).is_dir():
            other, label = Path(against).resolve(), str(against)
        else:
            sha = _git(root, "rev-parse", "--verify", f"{against}^{{commit}}")
            other, label = scratch / "against", f"{against} ({sha[:7]})"
            _git(root, "worktree", "add", "--detach", str(other), sha)
        here = root.resolve()
        edited = None
        if edit is not None:  # a copy in the scratch folder, its protocol path made absolute
            edited = scratch / experiment.name
            edited.write_text(_absolute_protocol(text.replace(*edit), experiment))
        sides = {"against": other, "this": here}
        res = {
            k: {
                "label": label if k == "against" else f"this checkout ({here})",
                "wall_s": [],
                "peak_mb": [],
            }
            for k in sides
        }
        try:
            for path in sides.values():
                _check_imports(path)
            for k, path in sides.items():
                if not cold:  # fill each side's cache once: that run is a cold one, kept apart
                    res[k]["first_s"], res[k]["first_peak_mb"] = _run(
                        path, experiment, scratch / k / "out", scratch / k / "cache", workers
                    )
            for r, k in run_order(repeats):
                path = sides[k]
                cache = scratch / k / ("cache" if not cold else f"cold{r}")
                if edit is not None:  # a fresh copy of the filled cache: files hard-linked
                    cache = scratch / k / f"edit{r}"
                    shutil.copytree(scratch / k / "cache", cache, copy_function=os.link)
                wall, peak = _run(path, edited or experiment, scratch / k / "out", cache, workers)
                res[k]["wall_s"].append(wall)
                res[k]["peak_mb"].append(peak)
                if cold or edit is not None:
                    shutil.rmtree(cache, ignore_errors=True)
            docs = [json.loads((scratch / k / "out" / "results.json").read_text()) for k in sides]
        finally:
            if not Path(against).is_dir():
                subprocess.run(
                    ["git", "-C", str(root), "worktree", "remove", "--force", str(other)],
                    capture_output=True,
                )
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    for v in res.values():
        v["median_s"] = float(np.median(v["wall_s"]))
        v["median_peak_mb"] = float(np.median(v["peak_mb"]))
    mode = "cold" if cold else (f"rerun after {edit[0]!r} -> {edit[1]!r}" if edit else "warm")
    return {
        **res,
        "ratio": res["against"]["median_s"] / res["this"]["median_s"],
        "cells": same_cells(*docs),
        "mode": mode,
        "repeats": repeats,
    }
