"""Per-stage times of every recognizer: the timing block's arithmetic, what a run stores and
what a rerun from the caches reports."""

from __future__ import annotations

import json

import jsonschema
import numpy as np
import pandas as pd
import pytest

from shbmm.experiment.schema import results_schema
from shbmm.scoring.timing import TIMING_COLUMNS, timing_block

FIELDS = {
    "fit_ms_per_image",
    "match_ms_per_probe",
    "enrol_ms_per_image",
    "features_ms_per_probe",
    "match_ms_per_pair",
    "ms_per_probe",
    "fit_included",
    "distances_cached",
}


def _rows(name, **cols):
    n = len(next(iter(cols.values())))
    return pd.DataFrame({"recognizer": [name] * n, **cols})


def test_the_block_is_the_means_of_the_rows_and_the_total_their_sum():
    rows = _rows(
        "beta-nn/cosine",
        ms_per_probe=[1.0, 3.0],
        features_ms=[10.0, 14.0],
        enrol_ms_per_image=[0.5, 0.5],
        match_ms_per_pair=[0.1, 0.3],
        distances_cached=[False, True],
    )
    t = timing_block(rows, 11.0)
    assert t == {
        "fit_ms_per_image": 11.0,
        "match_ms_per_probe": 2.0,
        "enrol_ms_per_image": 0.5,
        "features_ms_per_probe": 12.0,
        "match_ms_per_pair": 0.2,
        "ms_per_probe": 14.0,
        "fit_included": True,
        "distances_cached": True,
    }
    raw = timing_block(rows.assign(recognizer="raw-pixels/correlation"), 11.0)
    assert raw["fit_included"] is False


def test_rows_without_stage_times_keep_the_first_two_fields():
    rows = _rows("beta-nn/cosine", ms_per_probe=[1.0, 2.0])
    assert timing_block(rows, 5.0) == {"fit_ms_per_image": 5.0, "match_ms_per_probe": 1.5}


def test_a_run_times_every_stage_of_every_recognizer(tiny_yale_run):
    folder, res, _, _ = tiny_yale_run
    jsonschema.Draft202012Validator(results_schema()).validate(res)
    per_probe = pd.read_csv(folder / "per_probe.csv")
    assert set(TIMING_COLUMNS) <= set(per_probe.columns)
    for name, rec in res["recognizers"].items():
        t = rec["timing"]
        assert set(t) == FIELDS, name
        assert t["ms_per_probe"] == pytest.approx(
            t["features_ms_per_probe"] + t["match_ms_per_probe"]
        )
        mine = per_probe[per_probe["recognizer"] == name]
        assert t["features_ms_per_probe"] == pytest.approx(mine["features_ms"].mean())
        cells = np.average(
            [c["ms_per_probe"] for c in rec["cells"]], weights=[c["n_probes"] for c in rec["cells"]]
        )
        assert t["match_ms_per_probe"] == pytest.approx(cells)
        assert t["distances_cached"] is False  # a cold run computed them
    # the fit is part of the SHBMM features, not of the raw image's
    raw, beta = (
        res["recognizers"][k]["timing"] for k in ("raw-pixels/correlation", "beta-nn/cosine")
    )
    assert not raw["fit_included"] and beta["fit_included"]
    assert raw["features_ms_per_probe"] < 0.1 * beta["features_ms_per_probe"]


@pytest.mark.slow
def test_a_warm_rerun_reports_the_times_of_the_cached_computations(tiny_yale_run, tmp_path):
    """Fits and distances read from the caches carry the times they took when computed."""
    from shbmm.experiment.config import load_experiment
    from shbmm.studies.runs import run_experiment

    folder, cold, cache, exp = tiny_yale_run
    warm = run_experiment(load_experiment(exp), tmp_path / "warm", cache=cache)
    assert warm["provenance"]["fits_cached"] == warm["provenance"]["images"]
    for name, rec in warm["recognizers"].items():
        t, t0 = rec["timing"], cold["recognizers"][name]["timing"]
        assert t["distances_cached"] is True, name
        assert t["match_ms_per_pair"] == pytest.approx(t0["match_ms_per_pair"], rel=1e-12)
        assert t["fit_ms_per_image"] == t0["fit_ms_per_image"]
    a = pd.read_csv(folder / "per_probe.csv")
    b = pd.read_csv(tmp_path / "warm" / "per_probe.csv")
    assert (a["correct"] == b["correct"]).all()
    assert (
        json.loads((tmp_path / "warm" / "results.json").read_text())["recognizers"].keys()
        == cold["recognizers"].keys()
    )
