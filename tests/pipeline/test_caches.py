"""What the distance and learned-state caches' keys cover (every module that computes a
feature or learns), and that a learned state read back gives the numbers learned afresh."""

import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from shbmm._util.provenance import PACKAGE_ROOT, code_version
from shbmm._util.store import save_checked_arrays
from shbmm.pipeline import world as world_mod
from shbmm.pipeline.distcache import DISTANCE_CODE
from shbmm.pipeline.world import LEARNED_CODE

#: Every module whose edit must change the distances' key: each feature builder, metric,
#: recognizer and 2-D baseline, the world set's learning and the feature matrices.
FEATURE_MODULES = [
    *sorted(
        str(p.relative_to(PACKAGE_ROOT))
        for p in (PACKAGE_ROOT / "recognize").glob("*.py")
        if p.name != "__init__.py"
    ),
    "pipeline/recognition.py",
    "pipeline/world.py",
    "pipeline/featuretable.py",
]


@pytest.fixture(scope="module")
def copy_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("code") / "shbmm"
    shutil.copytree(PACKAGE_ROOT, root, ignore=shutil.ignore_patterns("__pycache__"))
    return root


def _planted_edit_changes(root: Path, code: tuple, module: str) -> bool:
    """Whether a line of code added to ``module`` of the package copy ``root`` changes the
    version of ``code`` (the file restored after)."""
    before = code_version(*code, root=root)
    path = root / module
    text = path.read_text(encoding="utf-8")
    try:
        path.write_text(text + "\n_PLANTED = 1\n", encoding="utf-8")
        code_version.cache_clear()
        return code_version(*code, root=root) != before
    finally:
        path.write_text(text, encoding="utf-8")
        code_version.cache_clear()


@pytest.mark.slow
@pytest.mark.parametrize("module", FEATURE_MODULES)
def test_an_edit_to_any_feature_module_changes_the_distance_key(copy_root, module):
    assert _planted_edit_changes(copy_root, DISTANCE_CODE, module)


@pytest.mark.parametrize(
    "module", ["recognize/learned.py", "recognize/learned_delit.py", "pipeline/world.py"]
)
def test_an_edit_to_the_learners_changes_the_learned_key(copy_root, module):
    assert _planted_edit_changes(copy_root, LEARNED_CODE, module)


WORLD = "\n[world]\nsubjects = { first = 1000, count = 5 }\n"
LEARNED = [
    "beta-wccn-nn/cosine",
    "beta-lda-nn/cosine",
    "delit-weighted-nn/correlation",
    "delit-wccn-nn/cosine",
]


def _strip(doc):
    """results.json without provenance and times."""
    if isinstance(doc, dict):
        return {
            k: _strip(v)
            for k, v in doc.items()
            if k not in ("provenance", "timing") and "ms" not in k
        }
    if isinstance(doc, list):
        return [_strip(v) for v in doc]
    return doc


@pytest.mark.slow
def test_learned_states_are_read_back_and_give_the_same_numbers(tmp_path, monkeypatch):
    from conftest import tiny_experiment, tiny_protocol

    from shbmm.experiment.config import load_experiment
    from shbmm.studies.runs import run_experiment

    (tmp_path / "tiny.toml").write_text(tiny_protocol() + WORLD)
    (tmp_path / "exp.toml").write_text(
        tiny_experiment(recognizers=["beta-nn/cosine", "delit-nn/correlation", *LEARNED])
    )
    exp = load_experiment(tmp_path / "exp.toml")
    cache = tmp_path / "cache"
    built = []
    real = world_mod._world_matrix
    monkeypatch.setattr(world_mod, "_world_matrix", lambda *a: built.append(a[0]) or real(*a))
    first = run_experiment(exp, tmp_path / "a", cache=cache)
    assert sorted(built) == ["beta", "delit"] and len(list((cache / "learned").rglob("*.arrays")))
    built.clear()
    again = run_experiment(exp, tmp_path / "b", cache=cache)
    assert built == []  # every state read back: no world matrix built
    assert _strip(again) == _strip(first)
    assert again["provenance"]["world"] == first["provenance"]["world"]
    cols = ["recognizer", "split", "probe", "predicted", "rank", "correct", "distance"]
    a, b = (pd.read_csv(tmp_path / d / "per_probe.csv")[cols] for d in ("a", "b"))
    pd.testing.assert_frame_equal(a, b)
    # a damaged state is reported, removed and learned again: the same numbers
    victim = sorted((cache / "learned").rglob("*.arrays"))[0]
    victim.write_bytes(victim.read_bytes()[:100])
    third = run_experiment(exp, tmp_path / "c", cache=cache)
    assert built and _strip(third) == _strip(first)
    # a smaller world is another key: learned afresh
    built.clear()
    doc = (tmp_path / "tiny.toml").read_text().replace("count = 5 }", "count = 4 }")
    (tmp_path / "tiny.toml").write_text(doc)
    fourth = run_experiment(load_experiment(tmp_path / "exp.toml"), tmp_path / "d", cache=cache)
    assert sorted(set(built)) == ["beta", "delit"]
    assert fourth["provenance"]["world"]["subjects"] != first["provenance"]["world"]["subjects"]


def test_a_state_naming_another_class_is_refused_as_damaged(tmp_path):
    from shbmm.recognize import make_recognizer

    rng = np.random.default_rng(0)
    x = rng.normal(size=(40, 3)) + np.repeat(rng.normal(size=(8, 3)), 5, 0)
    rec = make_recognizer("beta-wccn-nn/cosine").learn(x, np.repeat(np.arange(8), 5))
    entry = world_mod._state_entry(rec)
    store = world_mod._learned_store(tmp_path)
    store.write("a" * 64, entry)
    got, problem = store.read("a" * 64)
    assert problem is None
    back = world_mod._restored(make_recognizer("beta-wccn-nn/cosine"), got)
    np.testing.assert_array_equal(back.transform(x), rec.transform(x))
    assert back.learner_.shrinkage_ == rec.learner_.shrinkage_
    doc = json.loads(str(entry["state"]))
    doc["classes"][""] = "Popen"
    bad = entry | {"state": np.array(json.dumps(doc))}
    assert not store.write("b" * 64, bad)  # refused on the way in
    save_checked_arrays(store.path("b" * 64), bad | {"meta": store._meta("b" * 64)})  # planted
    got, problem = store.read("b" * 64, remove=True)
    assert got is None and "state" in problem and not Path(store.path("b" * 64)).exists()
