"""Running an experiment (shbmm.studies.runs): end to end on the tiny protocol (run, cache,
determinism across workers, check), and the notebook API: DataFrames back, the output folder
optional, the caller's matplotlib left alone, and the README's example runs as written (on the
tiny experiment)."""

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from conftest import run_cells, write_tiny

from shbmm.cli import main
from shbmm.experiment.config import load_experiment
from shbmm.reporting.frames import cells_frame
from shbmm.reporting.gate import check_results, make_baseline
from shbmm.studies.runs import run, run_experiment

README = Path(__file__).resolve().parents[2] / "README.md"

# --- end to end on the tiny protocol ---------------------------------------------------------
RECOGNIZERS = ["beta-nn/cosine", "delit-nn/correlation", "raw-pixels/correlation"]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("exp")
    exp = load_experiment(write_tiny(tmp, recognizers=RECOGNIZERS, paper=None))
    cache = tmp / "cache"
    one = run_experiment(exp, tmp / "one", cache=cache, workers=1)
    two = run_experiment(exp, tmp / "two", cache=tmp / "cache2", workers=2)
    changed = ["beta-nn/euclidean", "beta-nn/cosine", "delit-nn/cosine"]
    exp2 = load_experiment(
        write_tiny(tmp, recognizers=[*changed, "delit-nn-any-pose/correlation"], paper=None)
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
    assert run_cells(one) == run_cells(two)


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
    cell["accuracy"], cell["ci95_wilson"] = 1.0, [0.99, 1.0]  # a bound no imperfect run meets...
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


# --- the notebook API ---------------------------------------------------------------------
def test_run_without_an_output_folder_returns_frames_and_keeps_nothing(
    tiny_run, tmp_path, monkeypatch
):
    monkeypatch.setenv("TMPDIR", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", None)  # re-read TMPDIR
    r = run(write_tiny(tmp_path / "exp"), cache=tiny_run[2])
    assert r.path is None and list((tmp_path / "tmp").iterdir()) == []  # removed again
    res = tiny_run[1]
    assert r.results["recognizers"].keys() == res["recognizers"].keys()
    # the same numbers as the run that wrote its folder
    mine = r.cells.set_index(["recognizer", "gallery_pose", "probe_pose"])
    theirs = cells_frame(res).set_index(["recognizer", "gallery_pose", "probe_pose"])
    assert mine[["accuracy", "eer", "n_probes"]].equals(theirs[["accuracy", "eer", "n_probes"]])
    assert isinstance(r.per_probe, pd.DataFrame) and len(r.per_probe) == sum(
        c["n_probes"] for rec in res["recognizers"].values() for c in rec["cells"]
    )
    # the per-probe accuracy of each cell is the cell's
    acc = r.per_probe.groupby(["recognizer", "gallery_pose", "probe_pose"])["correct"].mean()
    assert np.allclose(acc.reindex(mine.index).to_numpy(), mine["accuracy"].to_numpy())
    assert set(r.scores.columns) >= {"probe", "gallery", "genuine", "score"}


def test_the_callers_matplotlib_backend_and_pyplot_are_left_alone(tiny_run, tmp_path):
    exp = write_tiny(tmp_path)
    code = f"""
import sys, matplotlib
matplotlib.use("svg")
from shbmm.studies import run
r = run({str(exp)!r}, out={str(tmp_path / "out")!r}, cache={str(tiny_run[2])!r})
assert matplotlib.get_backend() == "svg", matplotlib.get_backend()
assert "matplotlib.pyplot" not in sys.modules
print(len(r.cells))
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert int(out.stdout) == len(cells_frame(tiny_run[1]))
    assert (tmp_path / "out" / "scores.npz").is_file()


def _readme_example() -> str:
    text = README.read_text()
    m = re.search(r"<!-- notebook example -->\s*```python\n(.*?)```", text, re.S)
    assert m, "README.md has no notebook example"
    return m.group(1)


def test_the_readme_notebook_example_runs(tiny_run, tmp_path, monkeypatch):
    """The README's code block, run as written but on the tiny experiment (the quick one
    would take a minute of fits): every line of it executes and what it shows is there."""
    code = _readme_example()
    assert '"eval/quick.toml"' in code
    exp = write_tiny(tmp_path)
    monkeypatch.setenv("SHBMM_CACHE", str(tiny_run[2]))
    monkeypatch.chdir(tmp_path)
    scope = {}
    exec(compile(code.replace('"eval/quick.toml"', repr(str(exp))), "README.md", "exec"), scope)
    r = scope["r"]
    assert r.path is None and not r.cells.empty and not r.scores.empty


# --- provenance says what was done -----------------------------------------------------------
def test_a_scheduler_with_nothing_to_fit_is_not_recorded_as_the_one_that_fitted(tiny_run, tmp_path):
    """``--scheduler local:2`` on a warm cache: Dask ran nothing (no cluster is started for no
    work item), yet provenance.scheduler said ``local:2``."""
    from shbmm.studies.runs import NO_SCHEDULER

    cold = tiny_run[1]["provenance"]
    assert cold["fits_computed"] == cold["images"] - cold["fits_cached"] > 0
    assert "scheduler" not in cold and "scheduler_asked" not in cold
    exp = load_experiment(write_tiny(tmp_path))
    warm = run_experiment(exp, tmp_path / "run", cache=tiny_run[2], scheduler="local:2")
    prov = warm["provenance"]
    assert prov["fits_cached"] == prov["images"] and prov["fits_computed"] == 0
    assert prov["scheduler"] == NO_SCHEDULER == "none: every fit from the cache"
    assert prov["scheduler_asked"] == "local:2"
    assert json.loads((tmp_path / "run" / "results.json").read_text())["provenance"] == prov


def test_the_scheduler_asked_is_the_scheduler_when_it_fitted():
    from shbmm.studies.runs import data_provenance

    class Protocol:
        data = None

    for computed, said in ((3, "tcp://head:8786"), (0, "none: every fit from the cache")):
        doc = {"skipped": [], "provenance": {"images": 5, "fits_cached": 5 - computed}}
        data_provenance(doc, pd.DataFrame(), Protocol(), "tcp://head:8786")
        assert doc["provenance"]["scheduler"] == said
        assert doc["provenance"]["scheduler_asked"] == "tcp://head:8786"


def test_probes_that_are_gallery_images_are_flagged_in_results_json(tiny_run, tmp_path, caplog):
    """``probes.exclude_gallery = false``: each gallery image probes too and matches itself,
    its cells' 100 % reported as recognition."""
    import logging

    from conftest import tiny_protocol

    exp_file = write_tiny(tmp_path)
    keep = tiny_protocol().replace("[probes]\n", "[probes]\nexclude_gallery = false\n")
    (tmp_path / "tiny.toml").write_text(keep)
    with caplog.at_level(logging.WARNING, logger="shbmm"):
        res = run_experiment(load_experiment(exp_file), tmp_path / "run", cache=tiny_run[2])
    assert "are their split's own gallery images" in caplog.text
    for name, rec in res["recognizers"].items():
        for cell in rec["cells"]:
            same = cell["gallery"]["pose"] == cell["probe"]["pose"]
            assert cell.get("gallery_probes") == (3 if same else None), (name, cell)
    assert all(
        "gallery_probes" not in c for r in tiny_run[1]["recognizers"].values() for c in r["cells"]
    )
    jsonschema = pytest.importorskip("jsonschema")
    from shbmm.experiment.schema import results_schema

    jsonschema.validate(
        json.loads((tmp_path / "run" / "results.json").read_text()), results_schema()
    )


def test_run_takes_toml_text_a_dict_and_reports_progress(tiny_run, tmp_path, monkeypatch):
    """Issue 28 §2: an experiment built in a notebook (text or dict, relative paths from the
    working directory) gives the file's numbers; ``progress`` sees every image counted."""
    import tomllib

    folder = write_tiny(tmp_path / "exp").parent
    text = (folder / "exp.toml").read_text()
    monkeypatch.chdir(folder)
    seen = []

    def progress(n):
        seen.append([n])
        return seen[-1].append

    cols = ["recognizer", "gallery_pose", "probe_pose", "accuracy", "n_probes"]
    by_file = run(folder / "exp.toml", cache=tiny_run[2]).cells[cols]
    by_text = run(text, cache=tiny_run[2], progress=progress).cells[cols]
    by_dict = run(tomllib.loads(text), cache=tiny_run[2]).cells[cols]
    assert by_text.equals(by_file) and by_dict.equals(by_file)
    assert seen and all(s[-1] == s[0] for s in seen)  # each stage counted to its total
    with pytest.raises(ValueError, match=r"<string>: <file>: not valid TOML"):
        run("name = \n[", cache=tiny_run[2])
    with pytest.raises(ValueError, match=r"<dict>: recognizers: missing"):
        run({"name": "x", "protocol": "tiny.toml"}, cache=tiny_run[2])


def test_cells_and_scores_are_tidy_one_cell_is_a_filter(tiny_run):
    """Issue 28 §2: scores carried only a split column (a cell needed a join with per_probe)
    and cells lacked the pair counts and the Wilson interval."""
    from shbmm.reporting.frames import load_run

    r = load_run(tiny_run[0])
    assert {"n_genuine", "n_impostor", "wilson_low", "wilson_high"} <= set(r.cells.columns)
    for c in r.cells.itertuples(index=False):
        s = r.scores[
            (r.scores["recognizer"] == c.recognizer)
            & (r.scores["gallery_pose"] == c.gallery_pose)
            & (r.scores["probe_pose"] == c.probe_pose)
        ]
        assert s["genuine"].sum() == c.n_genuine and (~s["genuine"]).sum() == c.n_impostor
        assert c.wilson_low <= c.accuracy <= c.wilson_high
