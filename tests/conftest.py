"""Shared fixtures: small, cached synthetic objects so the suite stays fast."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from shbmm.scene.faces import make_face

#: Fixtures that build the default model, run an experiment or start a process (here and in
#: test files): every test using one, directly or through another fixture, is marked ``slow``.
#: Tests that do so themselves carry ``@pytest.mark.slow`` (or a file's ``pytestmark``).
SLOW_FIXTURES = {
    "default_model",  # the 100-exemplar model (conftest)
    "tiny_run",  # the tiny experiment, run (conftest)
    "tiny_each_run",
    "tiny_yale_run",
    "runs",  # studies/test_runs.py: the tiny experiment with one and two workers
    "reference",  # pipeline/test_runner.py: the tiny experiment from an empty cache
    "budget",  # studies/test_budget.py: three rows of the error budget
    "swept",  # studies/test_modelorder.py: a model-order sweep
    "pinned",  # studies/test_modelorder.py: a sweep with the scene pinned
    "tiny_stability",  # studies/test_stability.py: stress sweeps through the command
    "yale",  # pipeline/test_disk.py: the tiny experiment on a CroppedYale folder
    "shadowed",  # test_exports.py: a fresh interpreter imports every subpackage
}


def pytest_collection_modifyitems(config, items):
    """Mark ``slow`` every test that uses a fixture of ``SLOW_FIXTURES``."""
    for item in items:
        if SLOW_FIXTURES.intersection(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.slow)


@pytest.fixture(scope="session")
def face():
    """Subject 0 at the default resolution."""
    return make_face(0)


@pytest.fixture(scope="session")
def small_model():
    """A float64 model of 12 exemplars on a coarse mesh (exact enough for 1e-8 checks)."""
    from shbmm.model import build_model

    return build_model(12, resolution=41, dtype=np.float64)


@pytest.fixture(scope="session")
def population():
    """Subjects 0..59."""
    return [make_face(s) for s in range(60)]


@pytest.fixture(scope="session")
def default_model(tmp_path_factory):
    """The default SHBMM (100 exemplars, resolution 113), built once per test session."""
    from shbmm.model import cached_model

    return cached_model(cache=tmp_path_factory.mktemp("cache"))


@pytest.fixture(scope="session")
def pie():
    from shbmm.scene.rigs import get_rig

    return get_rig("pie")


TINY_PROTOCOL = """
name = "tiny"
dataset = "synthetic-pie"
[subjects]
count = 3
[images]
poses = ["frontal", "side"]
illuminations = ["f01", "f05", "f08", "f11"]
[multilight]
per_subject_pose = 1
lights = [2, 3]
[gallery]
illumination = "{gallery}"
[probes]
[cells]
rows = ["pose"]
cols = ["pose"]
"""

TINY_EXPERIMENT = """
name = "tiny"
protocol = "tiny.toml"
recognizers = ["beta-nn/cosine", "beta-nn/euclidean", "delit-nn/correlation",
               "raw-pixels/correlation"]
[model]
exemplars = 12
resolution = 41
[report]
paper = "table1"
bootstrap = 200
[run]
workers = 1
"""


def _toml(value) -> str:
    """A TOML value written from a Python string, number, bool or list of them."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    return repr(value)


def with_keys(text: str, **changes) -> str:
    """``text`` (a protocol or experiment file) with each named key's value replaced; a name
    given ``None`` drops that key's line, or, for a table's name, the table with its keys.
    Each name must be in ``text`` once, so that a variant says only how it differs."""
    for name, value in changes.items():
        table = re.compile(rf"^\[{re.escape(name)}\]\n(?:[^\[\n].*\n)*", re.M)
        key = re.compile(rf"^{re.escape(name)} = (?:\[[^\]]*\]|.*)\n", re.M)
        pattern = table if table.search(text) else key
        if len(pattern.findall(text)) != 1:
            raise KeyError(f"{name}: not once in the file")
        if value is None:
            text = pattern.sub("", text)
        elif pattern is table:
            raise ValueError(f"{name}: a table can only be dropped (None)")
        else:
            line = f"{name} = {_toml(value)}\n"
            text = pattern.sub(lambda _, line=line: line, text)
    return text


def tiny_protocol(*, gallery: str = "f08", **changes) -> str:
    """The tiny protocol (``TINY_PROTOCOL``), its keys changed by :func:`with_keys`."""
    return with_keys(TINY_PROTOCOL.format(gallery=gallery), **changes)


def tiny_experiment(**changes) -> str:
    """The tiny experiment (``TINY_EXPERIMENT``), its keys changed by :func:`with_keys`."""
    return with_keys(TINY_EXPERIMENT, **changes)


def write_tiny(folder, *, gallery: str = "f08", **changes):
    """A tiny experiment file (3 subjects, 2 poses, 30 images, a 12-exemplar model) in
    ``folder``; ``gallery = "each"`` rotates the gallery through the flashes, ``changes``
    change the experiment's keys (:func:`with_keys`: ``recognizers=[...]``)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "tiny.toml").write_text(tiny_protocol(gallery=gallery))
    (folder / "exp.toml").write_text(tiny_experiment(**changes))
    return folder / "exp.toml"


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory):
    """A finished run of the tiny experiment: (run folder, results document, cache folder)."""
    from shbmm.experiment.config import load_experiment
    from shbmm.studies.runs import run_experiment

    tmp = tmp_path_factory.mktemp("tiny")
    cache = tmp / "cache"
    res = run_experiment(load_experiment(write_tiny(tmp)), tmp / "run", cache=cache)
    return tmp / "run", res, cache


@pytest.fixture(scope="session")
def tiny_each_run(tiny_run, tmp_path_factory):
    """The tiny experiment with the gallery rotated through every flash (same cache)."""
    from shbmm.experiment.config import load_experiment
    from shbmm.studies.runs import run_experiment

    tmp = tmp_path_factory.mktemp("tiny_each")
    res = run_experiment(
        load_experiment(write_tiny(tmp, gallery="each")), tmp / "run", cache=tiny_run[2]
    )
    return tmp / "run", res


TINY_YALE_PROTOCOL = """
name = "tinyyale"
dataset = "synthetic-yaleb"
[subjects]
count = 3
[images]
poses = "all"
illuminations = ["A+000E+00", "A+010E+00", "A+000E+20", "A+000E-35", "A+060E+20"]
[gallery]
poses = "all"
illumination = "A+000E+00"
[probes]
poses = "all"
illuminations = "all"
[cells]
rows = ["pose"]
cols = ["subset"]
"""

TINY_YALE_EXPERIMENT = """
name = "tinyyale"
protocol = "tinyyale.toml"
recognizers = ["beta-nn/cosine", "delit-nn/correlation", "raw-pixels/correlation",
               "harmonic-nn", "harmonic-nn-all"]
[model]
exemplars = 12
resolution = 41
[report]
paper = "lee2005"
bootstrap = 100
[run]
workers = 1
"""


@pytest.fixture(scope="session")
def tiny_yale_run(tmp_path_factory):
    """A finished run of a tiny Yale-B-like experiment (3 subjects, one light of each subset
    1-4 as probes, harmonic recognizers, the Lee et al. report): (run folder, results, cache,
    experiment file)."""
    from shbmm.experiment.config import load_experiment
    from shbmm.studies.runs import run_experiment

    tmp = tmp_path_factory.mktemp("tinyyale")
    (tmp / "tinyyale.toml").write_text(TINY_YALE_PROTOCOL)
    (tmp / "exp.toml").write_text(TINY_YALE_EXPERIMENT)
    res = run_experiment(load_experiment(tmp / "exp.toml"), tmp / "run", cache=tmp / "cache")
    return tmp / "run", res, tmp / "cache", tmp / "exp.toml"


def run_cells(res: dict) -> dict:
    """Recognizer -> its cells' (gallery, probe, accuracy, ci95, n_probes): what two runs of
    one experiment must share."""
    return {
        name: [
            (c["gallery"], c["probe"], c["accuracy"], c["ci95"], c["n_probes"])
            for c in rec["cells"]
        ]
        for name, rec in res["recognizers"].items()
    }
