"""The feature cache: rows dearer than their fit computed once, their cost kept with them."""

import numpy as np
import pytest
from conftest import run_cells, write_tiny

from shbmm.pipeline.featcache import cached_rows, feature_key

KEYS = [f"{i:064x}" for i in range(4)]


def _rows(calls):
    def compute(rows):
        calls.append(list(rows))
        return np.stack([np.full(3, float(r), np.float32) for r in rows])

    return compute


def test_rows_are_computed_once_and_their_cost_is_kept(tmp_path):
    calls = []
    x, s = cached_rows("dlib_resnet", _rows(calls), KEYS[:3], 3, tmp_path)
    assert calls == [[0, 1, 2]] and x[:, 0].tolist() == [0, 1, 2] and (s >= 0).all()
    again, s2 = cached_rows("dlib_resnet", _rows(calls), KEYS[:3], 3, tmp_path)
    assert calls == [[0, 1, 2]]  # nothing computed again
    np.testing.assert_array_equal(again, x)
    np.testing.assert_array_equal(s2, s)  # the time it took, not the time to read it
    more, _ = cached_rows("dlib_resnet", _rows(calls), KEYS[1:4], 3, tmp_path)
    assert calls[-1] == [2]  # only the new image (row 2 of this call)
    assert more[:, 0].tolist() == [1, 2, 2]


def test_a_damaged_row_is_computed_again_and_keys_cover_kind_and_fit(tmp_path):
    calls = []
    cached_rows("dlib_resnet", _rows(calls), KEYS[:1], 3, tmp_path)
    (entry,) = (tmp_path / "features").rglob("*.arrays")
    entry.write_bytes(entry.read_bytes()[:40])
    cached_rows("dlib_resnet", _rows(calls), KEYS[:1], 3, tmp_path)
    assert calls == [[0], [0]]
    assert feature_key("dlib_resnet", KEYS[0]) != feature_key("dlib_resnet", KEYS[1])
    assert feature_key("dlib_resnet", KEYS[0]) != feature_key("other", KEYS[0])


@pytest.mark.slow
def test_a_rerun_computes_no_descriptor_and_reports_their_cost(tmp_path, monkeypatch):
    pytest.importorskip("dlib")
    from shbmm.experiment.config import load_experiment
    from shbmm.recognize import deep
    from shbmm.studies.runs import run_experiment

    exp = load_experiment(write_tiny(tmp_path, recognizers=["dlib-resnet/euclidean"]))
    first = run_experiment(exp, tmp_path / "a", cache=tmp_path / "c")

    def refuse(*args, **kwargs):
        raise AssertionError("a descriptor computed again")

    monkeypatch.setattr(deep, "face_descriptors", refuse)
    again = run_experiment(exp, tmp_path / "b", cache=tmp_path / "c")
    assert run_cells(again) == run_cells(first)
    t1, t2 = (r["recognizers"]["dlib-resnet/euclidean"]["timing"] for r in (first, again))
    assert t2["features_ms_per_probe"] == pytest.approx(t1["features_ms_per_probe"])
