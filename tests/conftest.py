"""Shared fixtures: small, cached synthetic objects so the suite stays fast."""

from __future__ import annotations

import numpy as np
import pytest

from shbmm.scene.faces import make_face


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


def write_tiny(folder, *, gallery: str = "f08"):
    """A tiny experiment file (3 subjects, 2 poses, 30 images, a 12-exemplar model) in
    ``folder``; ``gallery = "each"`` rotates the gallery through the flashes."""
    from pathlib import Path

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "tiny.toml").write_text(TINY_PROTOCOL.format(gallery=gallery))
    (folder / "exp.toml").write_text(TINY_EXPERIMENT)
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
