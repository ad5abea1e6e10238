"""End to end on a tiny protocol: run, cache, determinism across workers, check."""

import json

import pytest

from shbmm.cli import main
from shbmm.evaluation.experiment import load_experiment
from shbmm.evaluation.runner import run_experiment
from shbmm.evaluation.gate import check_results, make_baseline

PROTOCOL = """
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
illumination = "f08"
[probes]
[cells]
rows = ["pose"]
cols = ["pose"]
"""

EXPERIMENT = """
name = "tiny"
protocol = "tiny.toml"
recognizers = {recs}
[model]
exemplars = 12
resolution = 41
[report]
bootstrap = 200
[run]
workers = 1
"""


def _write(tmp_path, recs='["beta-nn/cosine", "delit-nn/correlation", "raw-pixels/correlation"]'):
    (tmp_path / "tiny.toml").write_text(PROTOCOL)
    p = tmp_path / "exp.toml"
    p.write_text(EXPERIMENT.format(recs=recs))
    return p


def _cells(res):
    return {
        name: [
            (c["gallery"], c["probe"], c["accuracy"], c["ci95"], c["n_probes"])
            for c in rec["cells"]
        ]
        for name, rec in res["recognizers"].items()
    }


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("exp")
    exp = load_experiment(_write(tmp))
    cache = tmp / "cache"
    one = run_experiment(exp, tmp / "one", cache=cache, workers=1)
    two = run_experiment(exp, tmp / "two", cache=tmp / "cache2", workers=2)
    exp2 = load_experiment(
        _write(
            tmp,
            '["beta-nn/euclidean", "beta-nn/cosine", "delit-nn/cosine", '
            '"delit-nn-any-pose/correlation"]',
        )
    )
    again = run_experiment(exp2, tmp / "again", cache=cache, workers=1)
    return tmp, one, two, again


def test_results_follow_schema_1(runs):
    tmp, *_ = runs
    doc = json.loads((tmp / "one" / "results.json").read_text())
    assert doc["schema_version"] == 1 and doc["experiment"] == "tiny"
    for k in ("shbmm", "git", "config_sha256", "seeds", "machine"):
        assert k in doc["provenance"]
    cells = doc["recognizers"]["beta-nn/cosine"]["cells"]
    assert len(cells) == 4  # 2 gallery poses x 2 probe poses
    for c in cells:
        assert 0 <= c["ci95"][0] <= c["accuracy"] <= c["ci95"][1] <= 1
        assert set(c["gallery"]) == {"pose"} and c["n_probes"] > 0
    # de-lit NN compares same-pose images only, as in the paper
    assert all(
        c["gallery"]["pose"] == c["probe"]["pose"]
        for c in doc["recognizers"]["delit-nn/correlation"]["cells"]
    )
    for name in (
        "tiny.md",
        "tiny.csv",
        "tiny.tex",
        "per_probe.csv",
        "cmc.png",
        "per_illumination.png",
        "report.html",
    ):
        assert (tmp / "one" / name).stat().st_size > 100, name
    assert "(96.5)" in (tmp / "one" / "tiny.md").read_text()  # the paper beside ours


def test_same_numbers_with_one_and_two_workers(runs):
    _, one, two, _ = runs
    assert _cells(one) == _cells(two)


def test_changing_the_metric_refits_nothing(runs):
    _, one, _, again = runs
    assert one["provenance"]["fits_cached"] == 0
    assert again["provenance"]["fits_cached"] == again["provenance"]["images"]
    assert set(again["recognizers"]) == {
        "beta-nn/euclidean",
        "beta-nn/cosine",
        "delit-nn/cosine",
        "delit-nn-any-pose/correlation",
    }
    # de-lit NN across poses compares the vertices seen in both images
    cells = again["recognizers"]["delit-nn-any-pose/correlation"]["cells"]
    assert any(c["gallery"]["pose"] != c["probe"]["pose"] for c in cells)


def test_metrics_are_compared_with_the_papers_euclidean_by_mcnemar(runs):
    tmp, _, _, again = runs
    cells = again["recognizers"]["beta-nn/cosine"]["cells"]
    assert all(c["mcnemar"]["reference"] == "beta-nn/euclidean" for c in cells)
    assert all(0 <= c["mcnemar"]["p_value"] <= 1 for c in cells)
    assert "mcnemar" not in again["recognizers"]["beta-nn/euclidean"]["cells"][0]
    assert "McNemar" in (tmp / "again" / "tiny.md").read_text()


def test_check_passes_on_itself_and_fails_on_a_drop(runs, capsys):
    tmp, *_ = runs
    res = tmp / "one" / "results.json"
    base = make_baseline(res, tmp / "base.json")
    ok, table = check_results(res, base)
    assert ok and (table["status"] == "ok").all()
    doc = json.loads(base.read_text())
    cell = doc["recognizers"]["beta-nn/cosine"]["cells"][0]
    cell["accuracy"], cell["ci95"] = 1.0, [1.0, 1.0]  # a baseline no run can stay above...
    doc["recognizers"]["beta-nn/cosine"]["cells"][0] = cell
    worse = tmp / "worse.json"
    worse.write_text(json.dumps(doc))
    measured = json.loads(res.read_text())["recognizers"]["beta-nn/cosine"]["cells"][0]
    if measured["accuracy"] < 1.0:  # ...unless it is perfect already
        assert main(["check", str(res), "--baseline", str(worse)]) == 1
        assert "FAIL" in capsys.readouterr().out
    doc["recognizers"]["raw-pixels/correlation"]["cells"].append(
        {"gallery": {"pose": "up"}, "probe": {"pose": "down"}, "accuracy": 0.5, "ci95": [0.4, 0.6]}
    )
    missing = tmp / "missing.json"
    missing.write_text(json.dumps(doc))
    ok, table = check_results(res, missing)
    assert not ok and "MISSING" in set(table["status"])


def test_experiment_errors_name_file_and_key(tmp_path):
    p = _write(tmp_path)
    bad = {
        "colour = 1\n": "colour: unknown key",
        "[run]\nworkers = 0\n": "run.workers",
        "[fit]\nsmoothness = 3\n": "fit.smoothness: unknown key",
    }
    base = p.read_text().replace("[run]\nworkers = 1\n", "")
    for extra, msg in bad.items():
        q = tmp_path / "bad.toml"
        q.write_text(extra + base if not extra.startswith("[") else base + extra)
        with pytest.raises(ValueError, match=msg):
            load_experiment(q)
    q = tmp_path / "rec.toml"
    q.write_text(base.replace("beta-nn/cosine", "gabor-nn/cosine"))
    with pytest.raises(ValueError, match=r"rec\.toml: recognizers\[0\]: unknown recognizer"):
        load_experiment(q)
    with pytest.raises(ValueError, match=r"nope\.toml: <file>: file not found$"):
        load_experiment(tmp_path / "nope.toml")
