"""Run folders as DataFrames (shbmm.reporting.frames): a finished run's cells and the one-line
error for a folder without one."""

import json

import pytest

from shbmm.reporting.frames import load_run


def test_cells_frame_columns_and_load_run(tiny_run):
    r = load_run(tiny_run[0])
    assert r.path == tiny_run[0]
    cols = {
        "recognizer",
        "gallery_pose",
        "probe_pose",
        "accuracy",
        "ci95_low",
        "ci95_high",
        "eer",
        "tar_at_far_0.1",
        "tar_at_far_0.01",
        "tar_at_far_0.001",
        "mcnemar_p",
    }
    assert cols <= set(r.cells.columns)
    doc = json.loads((tiny_run[0] / "results.json").read_text())
    assert len(r.cells) == sum(len(rec["cells"]) for rec in doc["recognizers"].values())
    cos = r.cells[r.cells["recognizer"] == "beta-nn/cosine"]
    assert cos["mcnemar_p"].notna().all()  # beta-nn/euclidean ran too
    assert r.cells.loc[r.cells["recognizer"] == "beta-nn/euclidean", "mcnemar_p"].isna().all()


def test_load_run_of_a_folder_without_a_run_is_one_line(tmp_path):
    with pytest.raises(ValueError, match=r": results\.json: not found \(not a finished"):
        load_run(tmp_path)


def test_an_undefined_tar_is_nan_in_a_float_column():
    """A TAR at a FAR below 1/n_impostor is null in results.json: NaN here, the column float."""
    from shbmm.reporting.frames import cells_frame

    cell = {
        "gallery": {"pose": "frontal"},
        "probe": {"pose": "side"},
        "accuracy": 0.5,
        "ci95": [0.2, 0.8],
        "n_probes": 4,
        "ms_per_probe": 1.0,
        "verification": {"eer": 0.25, "tar_at_far": {"0.1": 0.75, "0.01": None, "0.001": None}},
    }
    frame = cells_frame({"recognizers": {"beta-nn/cosine": {"cells": [cell]}}})
    assert frame["tar_at_far_0.1"].tolist() == [0.75]
    assert frame["tar_at_far_0.001"].dtype == float and frame["tar_at_far_0.001"].isna().all()
