"""The regression gate on hand-made results documents (no experiment is run), and on the
committed quick baseline: what passes, what fails (exit 1) and what is refused (exit 3 to 6)."""

import copy
import hashlib
import json
import os
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from shbmm.cli import main
from shbmm.reporting.gate import EXIT, GateError, check_results, make_baseline
from shbmm.scoring.intervals import clustered_ci

ROOT = Path(__file__).resolve().parents[2]
QUICK = ROOT / "eval" / "baselines" / "quick.json"
SHA = "ab" * 32
CELLS = [  # (gallery pose, probe pose, accuracy, ci95, ci95_wilson)
    ("frontal", "frontal", 0.9, [0.8, 0.95], [0.8, 0.95]),
    ("frontal", "side", 0.7, [0.55, 0.85], [0.5, 0.85]),
]


def _doc(experiment="tiny", sha=SHA, n=40):
    cells = [
        {
            "gallery": {"pose": g},
            "probe": {"pose": p},
            "accuracy": a,
            "ci95": ci,
            "ci95_wilson": w,
            "n_probes": n,
            "ms_per_probe": 0.1,
        }
        for g, p, a, ci, w in CELLS
    ]
    timing = {"fit_ms_per_image": 10.0, "match_ms_per_probe": 0.1}
    return {
        "schema_version": 1,
        "experiment": experiment,
        "provenance": {"shbmm": "0.1.0", "git": "abc1234", "protocol_sha256": sha},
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


def _check(results, baseline, *more) -> int:
    """Exit status of ``shbmm check RESULTS --baseline BASELINE ...``."""
    return main(["check", str(results), "--baseline", str(baseline), *more])


@pytest.fixture
def baseline(tmp_path):
    return make_baseline(_write(tmp_path / "base", _doc()), tmp_path / "baseline.json")


# ---------------------------------------------------------------------------------------------
# pass and fail


def test_exit_statuses_are_distinct():
    assert EXIT == {
        "ok": 0,
        "regression": 1,
        "usage": 2,
        "invalid": 3,
        "incompatible": 4,
        "empty": 5,
        "self_update": 6,
        "config_changed": 7,
    }
    assert len(set(EXIT.values())) == len(EXIT)


def test_make_baseline_writes_the_cells(tmp_path, baseline):
    assert baseline == tmp_path / "baseline.json" and baseline.is_file()
    doc = json.loads(baseline.read_text())
    src = _doc()
    assert doc["schema_version"] == 1 and doc["experiment"] == "tiny"
    assert doc["recognizers"] == src["recognizers"]
    assert doc["provenance"] == src["provenance"]
    assert "per_probe" not in doc  # no per_probe.csv beside the results


def test_results_equal_to_the_baseline_pass(tmp_path, baseline, capsys):
    ok, table = check_results(_write(tmp_path / "now", _doc()), baseline)
    assert ok
    assert len(table) == 3 and (table["status"] == "ok").all()
    assert list(table["baseline"]) == list(table["current"]) == [0.9, 0.7, 0.9]
    assert list(table["lower_bound"]) == [0.8, 0.5, 0.8]  # ci95_wilson, not ci95
    assert set(table["interval"]) == {"ci95_wilson"}
    assert _check(tmp_path / "now" / "results.json", baseline) == 0
    assert "OK: none of 3 baseline cells" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("accuracy", "passes"),
    [(0.49, False), (0.0, False), (0.5, True), (0.6, True), (1.0, True)],
)
def test_a_cell_fails_below_its_interval_only(tmp_path, baseline, accuracy, passes):
    doc = _doc()
    _cell(doc)["accuracy"] = accuracy  # baseline gate interval [0.5, 0.85]
    ok, table = check_results(_write(tmp_path / "now", doc), baseline)
    assert ok is passes
    status = dict(zip(table["cell"], table["status"], strict=True))
    drop = "beta-nn/cosine | pose=frontal -> pose=side"
    assert status.pop(drop) == ("ok" if passes else "FAIL (below interval)")
    assert set(status.values()) == {"ok"}  # the other cells are untouched
    assert _check(tmp_path / "now" / "results.json", baseline) == (0 if passes else 1)


def test_a_missing_cell_fails(tmp_path, baseline):
    doc = _doc()
    del doc["recognizers"]["delit-nn/correlation"]
    ok, table = check_results(_write(tmp_path / "now", doc), baseline)
    assert not ok
    row = table.set_index("cell").loc["delit-nn/correlation | pose=frontal -> pose=frontal"]
    assert row["status"] == "MISSING"
    assert _check(tmp_path / "now" / "results.json", baseline) == 1


def test_a_cell_of_another_probe_count_fails(tmp_path, baseline):
    doc = _doc()
    _cell(doc)["n_probes"] = 39  # one probe fewer scored, accuracy unchanged
    ok, table = check_results(_write(tmp_path / "now", doc), baseline)
    assert not ok and "FAIL (39 probes, baseline 40)" in set(table["status"])


def test_new_cells_are_listed_but_not_gated(tmp_path, baseline):
    doc = _doc()
    doc["recognizers"]["raw-pixels/correlation"] = copy.deepcopy(
        doc["recognizers"]["beta-nn/cosine"]
    )
    ok, table = check_results(_write(tmp_path / "now", doc), baseline)
    assert ok and list(table["status"]).count("new") == 2


def _per_probe(wrong: int, n: int = 40, subjects: int = 10) -> pd.DataFrame:
    """Per-probe outcomes of the frontal -> side cell of beta-nn/cosine: ``wrong`` of ``n`` lost."""
    return pd.DataFrame(
        {
            "recognizer": "beta-nn/cosine",
            "split": "frontal",
            "gallery_pose": "frontal",
            "probe": [f"p{i:02d}" for i in range(n)],
            "subject": [f"s{i % subjects:03d}" for i in range(n)],
            "probe_pose": "side",
            "correct": [i >= wrong for i in range(n)],
        }
    )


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


# ---------------------------------------------------------------------------------------------
# the gate interval does not collapse at 100 %


def _perfect_docs(tmp_path, n: int, *, wilson: bool):
    """A baseline folder with one cell of n probes over 4 subjects, all right (with per_probe.csv);
    ``wilson``: the cell carries ci95_wilson (new baselines), else not (old ones)."""
    doc = _doc(n=n)
    rec = doc["recognizers"]["beta-nn/cosine"]
    doc["recognizers"] = {"beta-nn/cosine": {"cells": [rec["cells"][1]], "timing": rec["timing"]}}
    pp = _per_probe(0, n=n, subjects=4)
    lo, hi, n_eff = clustered_ci(pp["correct"], pp["subject"])
    cell = _cell(doc, i=0)
    cell["accuracy"], cell["ci95"] = 1.0, [1.0, 1.0]  # the percentile bootstrap collapses
    if wilson:
        cell["ci95_wilson"] = [lo, hi]
    else:
        del cell["ci95_wilson"]
    return doc, pp, lo, n_eff


@pytest.mark.parametrize("wilson", [True, False], ids=["ci95_wilson", "old-baseline-per-probe"])
def test_losing_one_probe_of_a_perfect_28_probe_cell_passes(tmp_path, wilson):
    doc, pp, lo, n_eff = _perfect_docs(tmp_path, 28, wilson=wilson)
    assert n_eff == 28 and lo == pytest.approx(28 / (28 + 1.959963984540054**2))  # 0.879
    baseline = make_baseline(_write(tmp_path / "b", doc, pp), tmp_path / "baseline.json")
    now = copy.deepcopy(doc)
    _cell(now, i=0)["accuracy"] = 27 / 28
    results = _write(tmp_path / "now", now, _per_probe(1, n=28, subjects=4))
    ok, table = check_results(results, baseline)
    assert ok, table
    assert table["interval"][0] == ("ci95_wilson" if wilson else "per-probe")
    assert table["lower_bound"][0] == pytest.approx(0.8794, abs=1e-4)
    assert _check(results, baseline) == 0


@pytest.mark.parametrize("wilson", [True, False], ids=["ci95_wilson", "old-baseline-per-probe"])
def test_a_real_drop_of_a_perfect_30_probe_cell_fails(tmp_path, wilson):
    doc, pp, lo, _ = _perfect_docs(tmp_path, 30, wilson=wilson)
    baseline = make_baseline(_write(tmp_path / "b", doc, pp), tmp_path / "baseline.json")
    now = copy.deepcopy(doc)
    _cell(now, i=0)["accuracy"] = 0.8  # 6 of 30 lost: below Wilson's 30 / (30 + z²) = 0.886
    results = _write(tmp_path / "now", now)  # no per_probe.csv: the interval alone decides
    ok, table = check_results(results, baseline)
    assert not ok and table["status"][0] == "FAIL (below interval)"
    assert lo == pytest.approx(0.8865, abs=1e-4)
    assert _check(results, baseline) == 1


def test_without_per_probe_outcomes_the_interval_is_wilson_on_n_probes(tmp_path):
    doc = _doc()
    for rec in doc["recognizers"].values():
        for c in rec["cells"]:
            del c["ci95_wilson"]
    baseline = make_baseline(_write(tmp_path / "b", doc), tmp_path / "baseline.json")
    ok, table = check_results(_write(tmp_path / "now", doc), baseline)
    assert ok and set(table["interval"]) == {"n_probes"}
    want = clustered_ci(np.arange(40) < 28, np.zeros(40))[0]  # 28 of 40 right, n_eff = 40
    assert table["lower_bound"][1] == pytest.approx(want)


def test_a_ci95_wilson_not_around_the_accuracy_is_passed_over_and_said(tmp_path):
    doc = _doc()
    _cell(doc)["accuracy"] = 1.0  # edited by hand; ci95_wilson still [0.5, 0.85]
    baseline = tmp_path / "baseline.json"
    baseline.write_text(json.dumps(doc))
    ok, table = check_results(_write(tmp_path / "now", _doc()), baseline)
    row = table.set_index("cell").loc["beta-nn/cosine | pose=frontal -> pose=side"]
    assert not ok and row["status"] == "FAIL (below interval)"  # 0.7 < Wilson(40 of 40) = 0.912
    assert row["interval"] == "n_probes (ci95_wilson not around accuracy)"


# ---------------------------------------------------------------------------------------------
# refused: exit 3 to 6, one line on stderr naming the file and the key


def _refused(capsys, status: str, results, baseline, *more, key: str = "", file=None):
    assert _check(results, baseline, *more) == EXIT[status]
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("shbmm check: error: "), err
    assert f"{file or baseline}: {key}" in err, err
    return err


BAD_FILES = {
    "missing": (None, "<file>: file not found"),
    "not-json": ("{not json", "<file>: not valid JSON"),
    "not-utf8": (b"\xff\xfe{}", "<file>: not UTF-8"),
    "a list": ("[1, 2]", "<top level>: expected a table"),
    "schema-2": (json.dumps(_doc() | {"schema_version": 2}), "schema_version: expected 1"),
    "no-recognizers": (json.dumps({"schema_version": 1}), "experiment: missing"),
}


@pytest.mark.parametrize("case", list(BAD_FILES))
@pytest.mark.parametrize("which", ["results", "baseline"])
def test_unreadable_files_are_refused_naming_the_file(tmp_path, baseline, capsys, case, which):
    content, message = BAD_FILES[case]
    bad = tmp_path / "bad.json"
    if isinstance(content, bytes):
        bad.write_bytes(content)
    elif content is not None:
        bad.write_text(content)
    good = _write(tmp_path / "now", _doc())
    args = (bad, baseline) if which == "results" else (good, bad)
    with pytest.raises(GateError, match=rf"bad\.json: {message}") as info:
        check_results(*args)
    assert info.value.status == 3 and isinstance(info.value, ValueError)
    assert _check(*args) == 3
    assert capsys.readouterr().err.count("\n") == 1


C1 = "recognizers.beta-nn/cosine.cells[1]"
INVALID = {  # mutation of a document -> the key the error names
    "accuracy missing": (lambda d: _cell(d).pop("accuracy"), f"{C1}.accuracy: missing"),
    "accuracy a string": (lambda d: _cell(d).update(accuracy="0.7"), f"{C1}.accuracy: expected"),
    "accuracy true": (lambda d: _cell(d).update(accuracy=True), f"{C1}.accuracy: expected"),
    "accuracy 1.5": (lambda d: _cell(d).update(accuracy=1.5), f"{C1}.accuracy: expected"),
    "accuracy in per cent": (lambda d: _cell(d).update(accuracy=70.0), f"{C1}.accuracy"),
    "ci95 reversed": (lambda d: _cell(d).update(ci95=[0.8, 0.6]), f"{C1}.ci95: expected low"),
    "ci95_wilson of one": (lambda d: _cell(d).update(ci95_wilson=[0.5]), f"{C1}.ci95_wilson"),
    "n_probes 0": (lambda d: _cell(d).update(n_probes=0), f"{C1}.n_probes: expected"),
    "gallery a list": (lambda d: _cell(d).update(gallery=["frontal"]), f"{C1}.gallery: expected"),
    "a cell twice": (
        lambda d: _cell(d, i=0).update(probe={"pose": "side"}),
        f"{C1}: a second cell",
    ),
    "cells not a list": (
        lambda d: d["recognizers"]["beta-nn/cosine"].update(cells={}),
        "recognizers.beta-nn/cosine.cells: expected a list",
    ),
    "no protocol hash": (
        lambda d: d["provenance"].pop("protocol_sha256"),
        "provenance.protocol_sha256: missing",
    ),
    "protocol hash short": (
        lambda d: d["provenance"].update(protocol_sha256="abc"),
        "provenance.protocol_sha256: expected",
    ),
    "experiment empty": (lambda d: d.update(experiment=""), "experiment: expected"),
    "per_probe not bool": (lambda d: d.update(per_probe={"a|b|c": 1}), "per_probe.a|b|c"),
}


@pytest.mark.parametrize("case", list(INVALID))
@pytest.mark.parametrize("which", ["results", "baseline"])
def test_invalid_values_are_refused_naming_file_and_key(tmp_path, capsys, case, which):
    mutate, key = INVALID[case]
    bad = _doc()
    mutate(bad)
    docs = {"results": _doc(), "baseline": _doc()} | {which: bad}
    results = _write(tmp_path / "now", docs["results"])
    baseline = tmp_path / "baseline.json"
    baseline.write_text(json.dumps(docs["baseline"]))
    _refused(
        capsys,
        "invalid",
        results,
        baseline,
        key=key,
        file=results if which == "results" else baseline,
    )


NON_FINITE = {
    "accuracy": lambda d, v: _cell(d).update(accuracy=v),
    "ci95": lambda d, v: _cell(d).update(ci95=[v, v]),
    "ci95_wilson": lambda d, v: _cell(d).update(ci95_wilson=[0.5, v]),
    "timing": lambda d, v: d["recognizers"]["beta-nn/cosine"]["timing"].update(fit_ms_per_image=v),
    "provenance": lambda d, v: d["provenance"].update(seconds={"total": v}),
}


@pytest.mark.parametrize("value", [float("nan"), float("inf"), float("-inf")])
@pytest.mark.parametrize("where", list(NON_FINITE))
@pytest.mark.parametrize("which", ["results", "baseline"])
def test_nan_and_inf_in_either_file_are_refused(tmp_path, capsys, which, where, value):
    bad = _doc()
    NON_FINITE[where](bad, value)
    docs = {"results": _doc(), "baseline": _doc()} | {which: bad}
    results = _write(tmp_path / "now", docs["results"])
    baseline = tmp_path / "baseline.json"
    baseline.write_text(json.dumps(docs["baseline"]))  # json writes NaN / Infinity
    bad_file = results if which == "results" else baseline
    assert ("NaN" if np.isnan(value) else "Infinity") in bad_file.read_text()
    err = _refused(capsys, "invalid", results, baseline, file=bad_file)
    assert "expected a finite number" in err
    if which == "results":  # nor can it become a baseline
        with pytest.raises(GateError, match="expected a finite number"):
            make_baseline(results, tmp_path / "other.json")


def test_nan_accuracy_fails_the_gate_even_with_the_library_call(tmp_path):
    nan = _doc()
    _cell(nan)["accuracy"] = float("nan")
    _cell(nan)["ci95"] = [float("nan"), float("nan")]
    base = make_baseline(_write(tmp_path / "b", _doc()), tmp_path / "baseline.json")
    with pytest.raises(
        GateError, match=re.escape(f"{C1}.accuracy: expected a finite number, got nan")
    ):
        check_results(_write(tmp_path / "now", nan), base)
    with pytest.raises(GateError, match="accuracy"):  # nor can it become a baseline
        make_baseline(tmp_path / "now" / "results.json", tmp_path / "nan.json")
    assert not (tmp_path / "nan.json").exists()


def test_a_number_too_large_for_a_float_is_infinite_and_refused(tmp_path, baseline):
    text = json.dumps(_doc()).replace('"accuracy": 0.7', '"accuracy": 1e999')
    (tmp_path / "now").mkdir()
    (tmp_path / "now" / "results.json").write_text(text)
    with pytest.raises(
        GateError, match=re.escape(f"{C1}.accuracy: expected a finite number, got inf")
    ):
        check_results(tmp_path / "now" / "results.json", baseline)


def test_a_bad_per_probe_csv_is_refused(tmp_path, baseline, capsys):
    pp = _per_probe(0).astype({"correct": object})
    pp.loc[3, "correct"] = None
    results = _write(tmp_path / "now", _doc(), per_probe=pp)
    _refused(
        capsys, "invalid", results, baseline, key="correct", file=tmp_path / "now" / "per_probe.csv"
    )
    _write(tmp_path / "now", _doc(), per_probe=_per_probe(0).drop(columns="probe_pose"))
    _refused(
        capsys,
        "invalid",
        results,
        baseline,
        key="probe_pose",
        file=tmp_path / "now" / "per_probe.csv",
    )
    _write(tmp_path / "now", _doc(), per_probe=pd.concat([_per_probe(0), _per_probe(0)[:1]]))
    err = _refused(
        capsys, "invalid", results, baseline, key="probe", file=tmp_path / "now" / "per_probe.csv"
    )
    assert "row 42 repeats" in err


def test_a_baseline_rewritten_from_itself_keeps_its_outcomes(tmp_path):
    out = make_baseline(QUICK, tmp_path / "again.json")
    assert json.loads(out.read_text())["per_probe"] == json.loads(QUICK.read_text())["per_probe"]


@pytest.mark.parametrize(
    ("results_doc", "key"),
    [(_doc("yaleb"), "experiment"), (_doc(sha="cd" * 32), "provenance.protocol_sha256")],
    ids=["experiment", "protocol"],
)
def test_a_baseline_of_another_experiment_or_protocol_is_refused(
    tmp_path, capsys, results_doc, key
):
    base = make_baseline(_write(tmp_path / "b", _doc()), tmp_path / "baseline.json")
    results = _write(tmp_path / "now", results_doc)
    with pytest.raises(GateError) as info:
        check_results(results, base)
    assert info.value.status == 4 and info.value.key == key
    err = _refused(capsys, "incompatible", results, base, key=key)
    assert "another experiment or protocol" in err and str(results) in err


def test_a_baseline_of_another_experiment_fails(tmp_path):
    base = make_baseline(_write(tmp_path / "b", _doc("table1")), tmp_path / "baseline.json")
    with pytest.raises(ValueError, match="experiment: the baseline's 'table1' is not the results'"):
        check_results(_write(tmp_path / "now", _doc("yaleb")), base)


@pytest.mark.parametrize(
    ("mutate", "key"),
    [
        (lambda d: d.update(recognizers={}), "recognizers: no recognizers"),
        (
            lambda d: d["recognizers"]["delit-nn/correlation"].update(cells=[]),
            "recognizers.delit-nn/correlation.cells: no cells",
        ),
    ],
    ids=["no-recognizers", "no-cells"],
)
def test_an_empty_baseline_is_refused(tmp_path, capsys, mutate, key):
    doc = _doc()
    mutate(doc)
    baseline = tmp_path / "baseline.json"
    baseline.write_text(json.dumps(doc))
    _refused(capsys, "empty", _write(tmp_path / "now", _doc()), baseline, key=key)


def test_update_from_results_without_cells_is_refused(tmp_path, capsys):
    doc = _doc()
    doc["recognizers"] = {}
    results = _write(tmp_path / "now", doc)
    _refused(
        capsys, "empty", results, tmp_path / "b.json", "--update", key="recognizers", file=results
    )
    assert not (tmp_path / "b.json").exists()


@pytest.mark.parametrize("target", ["same", "symlink", "hardlink", "per_probe"])
def test_update_onto_its_own_input_is_refused(tmp_path, capsys, target):
    results = _write(tmp_path / "now", _doc(), per_probe=_per_probe(0))
    onto = {
        "same": results,
        "symlink": tmp_path / "link.json",
        "hardlink": tmp_path / "hard.json",
        "per_probe": tmp_path / "now" / "per_probe.csv",
    }[target]
    if target == "symlink":
        onto.symlink_to(results)
    elif target == "hardlink":
        os.link(results, onto)
    before = results.read_bytes(), (tmp_path / "now" / "per_probe.csv").read_bytes()
    err = _refused(capsys, "self_update", results, onto, "--update", key="<file>")
    assert "would overwrite what it reads" in err
    assert before == (results.read_bytes(), (tmp_path / "now" / "per_probe.csv").read_bytes())


def test_update_writes_a_baseline_that_passes(tmp_path, capsys):
    results = _write(tmp_path / "now", _doc(), per_probe=_per_probe(0))
    assert _check(results, tmp_path / "new.json", "--update") == 0
    assert "wrote baseline" in capsys.readouterr().out
    assert _check(results, tmp_path / "new.json") == 0


@pytest.mark.parametrize(
    "argv",
    [
        ["check", "r.json"],  # no --baseline
        ["check", "r.json", "--baseline", "b.json", "--alpha", "2"],
        ["check", "r.json", "--baseline", "b.json", "--alpha", "nan"],
        ["check", "r.json", "--baseline", "b.json", "--bogus"],
    ],
)
def test_usage_errors_exit_2(argv, capsys):
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == EXIT["usage"] == 2


# ---------------------------------------------------------------------------------------------
# the committed quick baseline


@pytest.mark.parametrize("old", [False, True], ids=["as-committed", "without-ci95_wilson"])
def test_the_committed_quick_baseline_passes_against_itself(tmp_path, old):
    path = QUICK
    if old:  # a baseline written before ci95_wilson existed: Wilson on n_probes
        doc = json.loads(QUICK.read_text())
        for rec in doc["recognizers"].values():
            for c in rec["cells"]:
                del c["ci95_wilson"]
        path = tmp_path / "old.json"
        path.write_text(json.dumps(doc))
    ok, table = check_results(path, path)
    assert ok and len(table) == 30 and (table["status"] == "ok").all()
    assert set(table["interval"]) == {"n_probes" if old else "ci95_wilson"}
    assert _check(path, path) == 0
    # no gate interval is collapsed: a perfect cell of 28 or 32 probes may lose a probe
    perfect = table[table["baseline"] == 1.0]
    assert len(perfect) == 17 and (perfect["lower_bound"] < 0.9).all()
    assert (table["lower_bound"] < table["baseline"]).all()


def test_the_committed_quick_baseline_is_of_the_quick_experiment():
    doc = json.loads(QUICK.read_text())
    assert doc["experiment"] == "quick"
    protocol = ROOT / "protocols" / "quick.toml"
    assert doc["provenance"]["protocol_sha256"] == hashlib.sha256(protocol.read_bytes()).hexdigest()
