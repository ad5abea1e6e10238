"""The error budget (shbmm.studies.budget) on a tiny protocol: oracle rows through the runner
and the fit cache, their keys, the paired table, the command and its errors."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from conftest import tiny_experiment, tiny_protocol

from shbmm.cli import main
from shbmm.experiment.config import load_experiment
from shbmm.experiment.splitting import image_table
from shbmm.fitting.oracle import Oracles
from shbmm.pipeline.items import work_items
from shbmm.pipeline.oracle import OracleImages, oracle_doc
from shbmm.studies.budget import ROWS, budget_table, markdown_budget, run_budget

#: The tiny scene (conftest) with three flashes and two-light combinations: 24 images.
PROTOCOL = tiny_protocol(name="tinybudget", illuminations=["f01", "f08", "f11"], lights=[2, 2])

EXPERIMENT = tiny_experiment(
    name="tinybudget",
    protocol="p.toml",
    recognizers=["beta-nn/cosine", "delit-nn/correlation"],
    paper=None,
    bootstrap=50,
)


def _files(folder, extra=""):
    (folder / "p.toml").write_text(PROTOCOL)
    path = folder / "exp.toml"
    path.write_text(EXPERIMENT + extra)
    return path


@pytest.fixture(scope="module")
def budget(tmp_path_factory):
    """Baseline, true pose and no cast shadows on 24 images, from an empty cache."""
    tmp = tmp_path_factory.mktemp("budget")
    exp = load_experiment(_files(tmp))
    rows = [r for r in ROWS if r.name in ("baseline", "true-pose", "no-cast-shadows")]
    df = run_budget(exp, tmp / "out", cache=tmp / "cache", rows=rows)
    return tmp, exp, rows, df


def test_budget_rows_are_paired_with_the_baseline(budget):
    tmp, _, rows, df = budget
    assert list(dict.fromkeys(df["row"])) == [r.name for r in rows]
    base = df[df["row"] == "baseline"]
    assert (base["delta"] == 0).all() and (base["b"] == 0).all() and (base["c"] == 0).all()
    for name in ("true-pose", "no-cast-shadows"):
        r = df[df["row"] == name].set_index(["recognizer", "gallery_pose", "probe_pose"])
        b = base.set_index(["recognizer", "gallery_pose", "probe_pose"])
        # independent: delta is (c - b) / n, the discordant pairs' balance
        np.testing.assert_allclose(r["delta"], 100 * (r["c"] - r["b"]) / r["n_probes"])
        np.testing.assert_allclose(r["accuracy"] - b["accuracy"], r["delta"])
        assert (r["n_probes"] == b["n_probes"]).all()
    written = pd.read_csv(tmp / "out" / "error_budget.csv")
    assert len(written) == len(df)
    doc = json.loads((tmp / "out" / "error_budget.json").read_text())
    assert [m["row"] for m in doc["rows"]] == [r.name for r in rows]
    assert doc["rows"][1]["oracle"] == {"pose": True} and doc["rows"][0]["fits_cached"] == 0
    md = (tmp / "out" / "error_budget.md").read_text()
    assert "true pose" in md and "gap: paper − baseline" in md


def test_a_second_budget_reads_every_fit_from_the_cache(budget):
    tmp, exp, rows, df = budget
    again = run_budget(exp, tmp / "again", cache=tmp / "cache", rows=rows)
    pd.testing.assert_frame_equal(again, df)
    doc = json.loads((tmp / "again" / "error_budget.json").read_text())
    assert all(m["fits_cached"] == m["images"] == 24 for m in doc["rows"])


def test_oracles_change_the_fit_keys_and_no_oracle_keeps_them(budget, small_model):
    _, exp, _, _ = budget
    item = work_items(image_table(exp.protocol))[0]
    code = {"fit": "x"}

    def keys(oracles):
        return OracleImages(exp.fit, exp.render, oracles).keys(item, small_model, None, code)[0]

    plain = keys(None)
    assert keys(Oracles()) == plain  # no oracle: the plain keys, bit for bit
    seen = {tuple(plain)}
    for o in (Oracles(pose=True), Oracles(alpha=True), Oracles(ell=True), Oracles(own_basis=True)):
        k = tuple(keys(o))
        assert k not in seen
        seen.add(k)
    assert oracle_doc(Oracles()) is None and oracle_doc(Oracles(ell=True))["fields"] == {
        "ell": True
    }


def test_run_experiment_records_the_oracle_and_reads_its_fits(budget, tmp_path, monkeypatch):
    import shbmm.reporting.report as report
    from shbmm.studies.runs import run_experiment

    monkeypatch.setattr(report, "write_tables", lambda *a, **k: [])  # figures: not tested here
    exp = load_experiment(_files(tmp_path, "[oracle]\npose = true\n"))
    assert exp.oracle == Oracles(pose=True)
    res = run_experiment(exp, tmp_path / "out", cache=budget[0] / "cache")
    assert res["provenance"]["oracle"] == {"pose": True}
    assert res["provenance"]["fits_cached"] == 24  # the budget's true-pose fits, same keys
    row = budget[3][budget[3]["row"] == "true-pose"]
    cell = res["recognizers"]["beta-nn/cosine"]["cells"][0]
    mine = row[
        (row["recognizer"] == "beta-nn/cosine")
        & (row["gallery_pose"] == "frontal")
        & (row["probe_pose"] == "frontal")
    ]
    assert 100 * cell["accuracy"] == pytest.approx(mine["accuracy"].item())


def test_unknown_oracle_key_fails_in_one_line(tmp_path):
    allowed = "'pose', 'alpha', 'ell', 'own_basis', 'ell_visible', 'ell_gauge'"
    with pytest.raises(
        ValueError,
        match=rf"exp\.toml: oracle\.truth: unknown key; allowed: "
        rf"{allowed}$",
    ) as err:
        load_experiment(_files(tmp_path, "[oracle]\ntruth = true\n"))
    assert "\n" not in str(err.value)


def test_bad_oracle_value_names_the_file_and_key(tmp_path):
    with pytest.raises(ValueError, match=r"exp\.toml: oracle\.pose: "):
        load_experiment(_files(tmp_path, "[oracle]\npose = 1\n"))


def test_budget_table_refuses_rows_on_other_probes():
    base = pd.DataFrame(
        {
            "recognizer": "r",
            "gallery_pose": "f",
            "probe_pose": "f",
            "probe": ["a", "b"],
            "subject": ["s", "t"],
            "correct": [True, False],
        }
    )
    other = base.assign(probe=["a", "c"])
    cells = ["gallery_pose", "probe_pose"]
    with pytest.raises(ValueError, match=r"per_probe\['x'\]: cell .* not on the baseline"):
        budget_table({"baseline": base, "x": other}, cells)
    with pytest.raises(ValueError, match="expected a 'baseline' row"):
        budget_table({"x": other}, cells)
    df = budget_table({"baseline": base, "x": base.assign(correct=[True, True])}, cells)
    assert df["delta"].tolist() == [0.0, 50.0]
    assert "+50.0" in markdown_budget(df, cells)


def test_cli_refuses_an_unknown_row(tmp_path, capsys):
    path = _files(tmp_path)
    assert (
        main(["error-budget", str(path), "--rows", "true-nothing", "--out", str(tmp_path / "o")])
        == 2
    )
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "--rows[0]: " in err and "true-pose" in err


def test_keep_reuses_rows_of_the_same_experiment_only(budget, tmp_path):
    import shutil

    tmp, exp, rows, df = budget
    shutil.copytree(tmp / "out", tmp_path / "out")
    calls = []
    kept = run_budget(
        exp,
        tmp_path / "out",
        cache=tmp / "cache",
        rows=rows,
        keep=True,
        progress=lambda row, n: calls.append(row),
    )
    assert calls == ["baseline"]  # only the baseline ran (from the cache)
    pd.testing.assert_frame_equal(kept, df, check_exact=False, atol=1e-4)
    doc = json.loads((tmp_path / "out" / "error_budget.json").read_text())
    assert [m.get("kept", False) for m in doc["rows"]] == [False, True, True]
    other = load_experiment(_files(tmp_path, "# another file\n"))  # other bytes: nothing kept
    calls.clear()
    run_budget(
        other,
        tmp_path / "out",
        cache=tmp / "cache",
        rows=rows,
        keep=True,
        progress=lambda row, n: calls.append(row),
    )
    assert calls == [r.name for r in rows]
