"""The results.json contract (README, "results.json") as a JSON Schema: committed reports,
what the code writes now, and documents the schema must reject."""

import copy
import json
from pathlib import Path

import pytest

jsonschema = pytest.importorskip("jsonschema")

from shbmm.experiment.schema import RESULTS_SCHEMA_PATH, results_schema  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
REPORTS = sorted(ROOT.glob("reports/*/results.json"))


def _strict_json(text: str):
    """json.loads that refuses NaN and ±Infinity (not JSON; Python writes them by default)."""

    def reject(const):
        raise ValueError(f"non-standard JSON constant {const}")

    return json.loads(text, parse_constant=reject)


@pytest.fixture(scope="module")
def validator():
    schema = results_schema()
    jsonschema.Draft202012Validator.check_schema(schema)
    return jsonschema.Draft202012Validator(schema)


def _errors(validator, doc) -> list[tuple[str, ...]]:
    """Paths (as tuples of str) of every validation error."""
    return [tuple(map(str, e.absolute_path)) for e in validator.iter_errors(doc)]


def test_schema_file_ships_inside_the_package():
    assert RESULTS_SCHEMA_PATH.name == "results.schema.json"
    assert Path(str(RESULTS_SCHEMA_PATH)).parent == ROOT / "shbmm" / "experiment"
    schema = results_schema()
    assert schema["$schema"] == "https://json-schema.org/draft/2020-12/schema"
    schema["title"] = "changed"  # callers get their own copy
    assert results_schema()["title"] != "changed"
    pyproject = (ROOT / "pyproject.toml").read_text()
    assert 'shbmm = ["experiment/*.json"]' in pyproject


def test_there_are_committed_reports_to_check():
    assert len(REPORTS) >= 3, REPORTS


@pytest.mark.slow
@pytest.mark.parametrize("path", REPORTS, ids=lambda p: p.parent.name)
def test_committed_results_follow_the_schema(path, validator):
    doc = _strict_json(path.read_text())
    errors = sorted(validator.iter_errors(doc), key=lambda e: list(map(str, e.absolute_path)))
    assert not errors, [f"{'/'.join(map(str, e.absolute_path))}: {e.message}" for e in errors[:5]]


@pytest.fixture(scope="module")
def good():
    """A valid document: the committed table1 report with one mcnemar cell and a skipped image."""
    doc = json.loads((ROOT / "reports" / "table1" / "results.json").read_text())
    doc["recognizers"]["beta-nn/cosine"]["cells"][0]["mcnemar"] = {
        "reference": "beta-nn/euclidean",
        "b": 3,
        "c": 5,
        "p_value": 0.72,
        "method": "exact",
    }
    doc["skipped"] = [{"image": "pie_s000_frontal_f02", "reason": "no convergence"}]
    return doc


def test_the_valid_example_is_valid(good, validator):
    assert _errors(validator, good) == []


def _cell(doc):
    return doc["recognizers"]["beta-nn/cosine"]["cells"][0]


def _set(path, value):
    """A mutation setting ``doc[path...] = value`` (path of keys/indices)."""

    def mutate(doc):
        obj = doc
        for k in path[:-1]:
            obj = obj[k]
        obj[path[-1]] = value

    return mutate


def _drop(*path):
    def mutate(doc):
        obj = doc
        for k in path[:-1]:
            obj = obj[k]
        del obj[path[-1]]

    return mutate


CELL = ("recognizers", "beta-nn/cosine", "cells", 0)
BROKEN = {
    # the cases of the contract the brief names
    "missing recognizers": (_drop("recognizers"), ()),
    "accuracy 1.5": (_set([*CELL, "accuracy"], 1.5), (*CELL, "accuracy")),
    "ci95 of length 3": (_set([*CELL, "ci95"], [0.9, 0.95, 0.99]), (*CELL, "ci95")),
    "schema_version 2": (_set(["schema_version"], 2), ("schema_version",)),
    "n_probes 0": (_set([*CELL, "n_probes"], 0), (*CELL, "n_probes")),
    # more ways to break it
    "accuracy in per cent": (_set([*CELL, "accuracy"], 94.0), (*CELL, "accuracy")),
    "accuracy as a string": (_set([*CELL, "accuracy"], "0.94"), (*CELL, "accuracy")),
    "ci95 of length 1": (_set([*CELL, "ci95"], [0.9]), (*CELL, "ci95")),
    "ci95 above 1": (_set([*CELL, "ci95"], [0.9, 1.2]), (*CELL, "ci95", 1)),
    "n_probes not an integer": (_set([*CELL, "n_probes"], 10.5), (*CELL, "n_probes")),
    # the gate's interval (optional, but a fraction pair where present)
    "ci95_wilson above 1": (_set([*CELL, "ci95_wilson"], [0.9, 1.2]), (*CELL, "ci95_wilson", 1)),
    "ci95_wilson of length 3": (
        _set([*CELL, "ci95_wilson"], [0.9, 0.95, 0.99]),
        (*CELL, "ci95_wilson"),
    ),
    "ci95_wilson a string": (_set([*CELL, "ci95_wilson"], "0.9-0.95"), (*CELL, "ci95_wilson")),
    "ci95_wilson renamed": (
        lambda d: _cell(d).update(ci95_gate=[0.9, 0.95]),
        CELL,
    ),
    "cell without probe": (_drop(*CELL, "probe"), CELL),
    "cell key renamed": (
        lambda d: _cell(d).update(acc=_cell(d).pop("accuracy")),
        CELL,
    ),
    "condition value a list": (
        _set([*CELL, "gallery", "pose"], ["frontal"]),
        (*CELL, "gallery", "pose"),
    ),
    "no cells": (
        _set(["recognizers", "beta-nn/cosine", "cells"], []),
        ("recognizers", "beta-nn/cosine", "cells"),
    ),
    "timing missing": (
        _drop("recognizers", "beta-nn/cosine", "timing"),
        ("recognizers", "beta-nn/cosine"),
    ),
    "negative fit time": (
        _set(["recognizers", "beta-nn/cosine", "timing", "fit_ms_per_image"], -1.0),
        ("recognizers", "beta-nn/cosine", "timing", "fit_ms_per_image"),
    ),
    "recognizer without metric": (
        lambda d: d["recognizers"].update({"beta-nn": d["recognizers"]["beta-nn/cosine"]}),
        ("recognizers",),
    ),
    "no recognizers at all": (_set(["recognizers"], {}), ("recognizers",)),
    "mcnemar p-value 2": (_set([*CELL, "mcnemar", "p_value"], 2.0), (*CELL, "mcnemar", "p_value")),
    "mcnemar unknown method": (
        _set([*CELL, "mcnemar", "method"], "z"),
        (*CELL, "mcnemar", "method"),
    ),
    "missing provenance": (_drop("provenance"), ()),
    "provenance without seeds": (_drop("provenance", "seeds"), ("provenance",)),
    "provenance without machine": (_drop("provenance", "machine"), ("provenance",)),
    "config_sha256 not a digest": (
        _set(["provenance", "config_sha256"], "abc"),
        ("provenance", "config_sha256"),
    ),
    "bootstrap seed a string": (
        _set(["provenance", "seeds", "bootstrap"], "0"),
        ("provenance", "seeds", "bootstrap"),
    ),
    "workers 0": (_set(["provenance", "workers"], 0), ("provenance", "workers")),
    "experiment not a string": (_set(["experiment"], 1), ("experiment",)),
    "skipped not a list": (_set(["skipped"], {}), ("skipped",)),
    "skipped without reason": (_set(["skipped", 0], {"image": "x"}), ("skipped", 0)),
    "missing skipped": (_drop("skipped"), ()),
}


@pytest.mark.slow
@pytest.mark.parametrize("case", list(BROKEN))
def test_schema_rejects_broken_documents(case, good, validator):
    mutate, where = BROKEN[case]
    doc = copy.deepcopy(good)
    mutate(doc)
    paths = _errors(validator, doc)
    where = tuple(map(str, where))
    assert paths, f"{case}: accepted"
    assert where in paths, f"{case}: errors at {paths}, expected one at {where}"


@pytest.mark.slow
@pytest.mark.parametrize(
    "mutate",
    [
        _set(["notes"], "a new top-level key"),
        _set(["provenance", "dask"], {"scheduler": "tcp://x"}),
        _set(["provenance", "seeds", "noise"], 3),
        _set(["provenance", "seconds", "report"], 0.5),
        _set([*CELL, "gallery"], {}),  # a protocol that splits the gallery by nothing
        _set([*CELL, "probe"], {"subset": 3, "illumination": "f02"}),
        _set(["provenance", "seeds", "multilight"], None),
        _set(["provenance", "git"], "unknown"),
        _set([*CELL, "ci95_wilson"], [0.91, 0.97]),
    ],
    ids=[
        "top-level",
        "provenance",
        "seeds",
        "seconds",
        "no-gallery-conditions",
        "two-probe-conditions",
        "no-multilight",
        "no-git",
        "ci95_wilson",
    ],
)
def test_schema_accepts_extensions_and_optional_forms(mutate, good, validator):
    doc = copy.deepcopy(good)
    mutate(doc)
    assert _errors(validator, doc) == []


PROTOCOL = """
name = "schema"
dataset = "synthetic-pie"
[subjects]
count = 2
[images]
poses = ["frontal"]
illuminations = ["f01", "f05", "f08"]
[multilight]
per_subject_pose = 1
lights = [2, 2]
[gallery]
illumination = "f08"
[cells]
rows = ["pose"]
cols = ["illumination"]
"""

EXPERIMENT = """
name = "schema"
protocol = "p.toml"
recognizers = ["beta-nn/euclidean", "beta-nn/cosine", "delit-nn/correlation"]
[model]
exemplars = 12
resolution = 41
[report]
paper = "none"
bootstrap = 50
"""


@pytest.mark.slow
def test_what_run_experiment_writes_follows_the_schema(tmp_path, validator):
    from shbmm.experiment.config import load_experiment
    from shbmm.studies.runs import run_experiment

    (tmp_path / "p.toml").write_text(PROTOCOL)
    (tmp_path / "e.toml").write_text(EXPERIMENT)
    returned = run_experiment(
        load_experiment(tmp_path / "e.toml"), tmp_path / "out", cache=tmp_path / "cache", workers=1
    )
    doc = _strict_json((tmp_path / "out" / "results.json").read_text())
    assert doc == json.loads(json.dumps(returned))
    errors = [
        f"{'/'.join(map(str, e.absolute_path))}: {e.message}" for e in validator.iter_errors(doc)
    ]
    assert not errors, errors[:5]
    # the optional parts were exercised: McNemar against beta-nn/euclidean
    assert all("mcnemar" in c for c in doc["recognizers"]["beta-nn/cosine"]["cells"])
    # every cell carries the gate's interval, around its accuracy and never collapsed
    for rec in doc["recognizers"].values():
        for c in rec["cells"]:
            lo, hi = c["ci95_wilson"]
            assert lo <= c["accuracy"] <= hi and lo < hi
