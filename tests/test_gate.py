"""The regression gate on hand-made results documents (no experiment is run)."""

import copy
import json

import pandas as pd
import pytest

from shbmm.evaluation.gate import check_results, make_baseline

CELLS = [  # (gallery pose, probe pose, accuracy, ci95)
    ("frontal", "frontal", 0.9, [0.8, 0.95]),
    ("frontal", "side", 0.7, [0.5, 0.85]),
]


def _doc(experiment="tiny"):
    cells = [
        {"gallery": {"pose": g}, "probe": {"pose": p}, "accuracy": a, "ci95": ci,
         "n_probes": 40, "ms_per_probe": 0.1}
        for g, p, a, ci in CELLS
    ]  # fmt: skip
    timing = {"fit_ms_per_image": 10.0, "match_ms_per_probe": 0.1}
    return {
        "schema_version": 1,
        "experiment": experiment,
        "provenance": {"shbmm": "0.1.0", "git": "abc1234"},
        "recognizers": {
            "beta-nn/cosine": {"cells": cells, "timing": timing},
            "delit-nn/correlation": {"cells": copy.deepcopy(cells[:1]), "timing": timing},
        },
        "skipped": [],
    }


def _write(folder, doc, per_probe=None):
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "results.json").write_text(json.dumps(doc))
    if per_probe is not None:
        per_probe.to_csv(folder / "per_probe.csv", index=False)
    return folder / "results.json"


def _cell(doc, rec="beta-nn/cosine", i=1):
    return doc["recognizers"][rec]["cells"][i]


@pytest.fixture
def baseline(tmp_path):
    return make_baseline(_write(tmp_path / "base", _doc()), tmp_path / "baseline.json")


def test_make_baseline_writes_the_cells(tmp_path, baseline):
    assert baseline == tmp_path / "baseline.json" and baseline.is_file()
    doc = json.loads(baseline.read_text())
    src = _doc()
    assert doc["schema_version"] == 1 and doc["experiment"] == "tiny"
    assert doc["recognizers"] == src["recognizers"]
    assert doc["provenance"] == src["provenance"]
    assert "per_probe" not in doc  # no per_probe.csv beside the results


def test_results_equal_to_the_baseline_pass(tmp_path, baseline):
    ok, table = check_results(_write(tmp_path / "now", _doc()), baseline)
    assert ok
    assert len(table) == 3 and (table["status"] == "ok").all()
    assert list(table["baseline"]) == list(table["current"]) == [0.9, 0.7, 0.9]
    assert list(table["lower_bound"]) == [0.8, 0.5, 0.8]


@pytest.mark.parametrize(
    ("accuracy", "passes"),
    [(0.49, False), (0.0, False), (0.5, True), (0.6, True), (1.0, True)],
)
def test_a_cell_fails_below_its_interval_only(tmp_path, baseline, accuracy, passes):
    doc = _doc()
    _cell(doc)["accuracy"] = accuracy  # baseline interval [0.5, 0.85]
    ok, table = check_results(_write(tmp_path / "now", doc), baseline)
    assert ok is passes
    status = dict(zip(table["cell"], table["status"], strict=True))
    drop = "beta-nn/cosine | pose=frontal -> pose=side"
    assert status.pop(drop) == ("ok" if passes else "FAIL (below interval)")
    assert set(status.values()) == {"ok"}  # the other cells are untouched


def test_a_missing_cell_fails(tmp_path, baseline):
    doc = _doc()
    del doc["recognizers"]["delit-nn/correlation"]
    ok, table = check_results(_write(tmp_path / "now", doc), baseline)
    assert not ok
    row = table.set_index("cell").loc["delit-nn/correlation | pose=frontal -> pose=frontal"]
    assert row["status"] == "MISSING"


def _per_probe(wrong: int, n: int = 40) -> pd.DataFrame:
    """Per-probe outcomes of the frontal -> side cell of beta-nn/cosine: ``wrong`` of ``n`` lost."""
    return pd.DataFrame({"recognizer": "beta-nn/cosine", "split": "frontal",
                         "gallery_pose": "frontal", "probe": [f"p{i:02d}" for i in range(n)],
                         "subject": [f"s{i % 10:03d}" for i in range(n)], "probe_pose": "side",
                         "correct": [i >= wrong for i in range(n)]})  # fmt: skip


def test_a_significant_paired_drop_fails_inside_the_interval(tmp_path):
    base_res = _write(tmp_path / "base", _doc(), per_probe=_per_probe(0))
    baseline = make_baseline(base_res, tmp_path / "baseline.json")
    paired = json.loads(baseline.read_text())["per_probe"]
    assert len(paired) == 40 and all(paired.values())
    doc = _doc()
    _cell(doc)["accuracy"] = 0.7  # inside [0.5, 0.85], but 12 probes lost and none gained
    ok, table = check_results(_write(tmp_path / "now", doc, per_probe=_per_probe(12)), baseline)
    row = table.set_index("cell").loc["beta-nn/cosine | pose=frontal -> pose=side"]
    assert not ok and row["status"] == "FAIL (paired drop)"
    assert row["p_value"] == pytest.approx(2 * 0.5**12)  # exact McNemar, b = 12, c = 0
    ok, _ = check_results(_write(tmp_path / "few", doc, per_probe=_per_probe(2)), baseline)
    assert ok  # 2 lost of 40: not significant


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (None, "file not found"),
        ("{not json", "not valid JSON"),
        (json.dumps(_doc() | {"schema_version": 2}), "schema_version 1"),
        (json.dumps({"schema_version": 1}), "schema_version 1"),
    ],
    ids=["missing", "not-json", "schema-2", "no-recognizers"],
)
@pytest.mark.parametrize("which", ["results", "baseline"])
def test_unreadable_files_are_errors_naming_the_file(tmp_path, baseline, content, message, which):
    bad = tmp_path / "bad.json"
    if content is not None:
        bad.write_text(content)
    good = _write(tmp_path / "now", _doc())
    args = (bad, baseline) if which == "results" else (good, bad)
    with pytest.raises(ValueError, match=rf"bad\.json: .*{message}"):
        check_results(*args)


@pytest.mark.xfail(
    strict=True,
    reason="Reliability (issue 9: a gate never passes NaN): a NaN accuracy compares False with "
    "the lower bound, so check_results reports the cell 'ok'",
)
@pytest.mark.parametrize("where", ["results", "baseline"])
def test_nan_accuracy_fails_the_gate(tmp_path, where):
    nan = _doc()
    _cell(nan)["accuracy"] = float("nan")
    _cell(nan)["ci95"] = [float("nan"), float("nan")]
    docs = {"results": _doc(), "baseline": _doc()} | {where: nan}
    base = make_baseline(_write(tmp_path / "b", docs["baseline"]), tmp_path / "baseline.json")
    ok, _ = check_results(_write(tmp_path / "now", docs["results"]), base)
    assert not ok


@pytest.mark.xfail(
    strict=True,
    reason="Reliability (issue 9: a baseline of another experiment fails the gate): "
    "check_results never compares the 'experiment' names",
)
def test_a_baseline_of_another_experiment_fails(tmp_path):
    base = make_baseline(_write(tmp_path / "b", _doc("table1")), tmp_path / "baseline.json")
    try:
        ok, _ = check_results(_write(tmp_path / "now", _doc("yaleb")), base)
    except ValueError as exc:  # an error naming the mismatch does as well as a failed check
        assert "experiment" in str(exc)
    else:
        assert not ok
