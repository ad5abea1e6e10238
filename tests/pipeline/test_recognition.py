"""Per-probe rows from features: the builders of shbmm.recognize and the presets' rules."""

from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

from shbmm.experiment.splitting import Split
from shbmm.pipeline.featuretable import Features
from shbmm.pipeline.recognition import _feature_matrices, recognise
from shbmm.recognize import RECOGNIZERS


def _features(m=8, kb=5, ks=4, n=30, seed=0):
    rng = np.random.default_rng(seed)
    delit = rng.normal(100, 20, (m, n)).astype(np.float32)
    delit[rng.random((m, n)) < 0.2] = np.nan
    return Features(
        image_ids=[f"i{k}" for k in range(m)],
        beta=rng.normal(size=(m, kb)).astype(np.float32),
        alpha=rng.normal(size=(m, ks)).astype(np.float32),
        delit=delit,
        raw=rng.uniform(0, 255, (m, 16)).astype(np.float32),
        converged=np.ones(m, bool),
        reasons=[""] * m,
        fit_seconds=np.ones(m),
        cached=np.zeros(m, bool),
    )


def test_feature_matrices_are_the_runners_old_whitening_exactly():
    feats = _features()
    model = SimpleNamespace(shb_sigma=np.linspace(3, 0.5, 7), shape_sigma=np.linspace(9, 1, 6))
    kb, ks = feats.beta.shape[1], feats.alpha.shape[1]
    got = _feature_matrices(["beta", "beta_alpha", "delit", "raw"], feats, model)
    old = {  # what the runner computed before it called shbmm.recognize's builders
        "beta": feats.beta / model.shb_sigma[:kb],
        "beta_alpha": np.hstack(
            [feats.beta / model.shb_sigma[:kb], feats.alpha / model.shape_sigma[:ks]]
        ),
        "delit": feats.delit,
        "raw": feats.raw.astype(np.float32),
    }
    for kind, want in old.items():
        assert got[kind].dtype == want.dtype, kind
        np.testing.assert_array_equal(got[kind], want, err_msg=kind)


def test_same_pose_presets_compare_a_gallery_with_its_own_pose_only():
    assert RECOGNIZERS["delit-nn"].same_pose and not RECOGNIZERS["delit-nn-any-pose"].same_pose
    assert not RECOGNIZERS["beta-nn"].same_pose
    assert RECOGNIZERS["beta-nn"].whitened and not RECOGNIZERS["delit-nn"].whitened
    feats = _features()
    table = pd.DataFrame(
        {
            "image_id": feats.image_ids,
            "subject": ["a", "b", "a", "b", "a", "b", "a", "b"],
            "pose": ["frontal"] * 4 + ["side"] * 4,
            "illumination": ["f08", "f08", "f04", "f04"] * 2,
        }
    )
    gallery = table.iloc[:2]
    split = Split(
        "pose=frontal,illumination=f08",
        gallery,
        table.iloc[2:],
        {"pose": "frontal", "illumination": "f08"},
        "pose=frontal",
        {"pose": "frontal"},
    )
    model = SimpleNamespace(shb_sigma=np.ones(5), shape_sigma=np.ones(4))
    exp = SimpleNamespace(recognizers=("delit-nn/correlation", "delit-nn-any-pose/correlation"))
    rows = recognise(exp, [split], table, feats, model)
    poses = rows.groupby("recognizer")["probe_pose"].agg(set).to_dict()
    assert poses == {
        "delit-nn/correlation": {"frontal"},
        "delit-nn-any-pose/correlation": {"frontal", "side"},
    }
    assert set(rows["predicted"]) <= {"a", "b"} and (rows["rank"] >= 1).all()


class _Unread:
    """Stands for an entry array the run did not read: any use of it fails the test."""

    def __array__(self, *args, **kwargs):
        raise AssertionError("an array the run skipped was used")

    def __getitem__(self, item):
        raise AssertionError("an array the run skipped was used")

    def __len__(self):
        raise AssertionError("an array the run skipped was used")


def _built(kind, feats, model):
    """A kind's feature matrix, every row of it read (the harmonic probes are read lazily)."""
    out = _feature_matrices([kind], feats, model)[kind]
    return out.probes[np.arange(len(out.probes))] if hasattr(out, "probes") else out


def test_unused_arrays_are_exactly_those_no_recognizer_reads():
    from shbmm.pipeline.featuretable import LARGE
    from shbmm.pipeline.recognition import unused_arrays

    m, side, n = 4, 32, 30
    rng = np.random.default_rng(1)
    full = _features(m=m, n=n)
    full.raw = rng.uniform(0, 255, (m, side * side)).astype(np.float32)
    full.samples = rng.uniform(0, 255, (m, n)).astype(np.float32)
    full.inliers = rng.random((m, n)) < 0.9
    full.anchors = np.tile(np.float32([[10, 12], [22, 12], [16, 24]]), (m, 1, 1))
    model = SimpleNamespace(shb_sigma=np.ones(7), shape_sigma=np.ones(6))
    field = {"delit": "delit", "image": "raw", "samples": "samples", "inliers": "inliers"}
    kinds = {}
    for name, info in RECOGNIZERS.items():
        kinds.setdefault(info.features, name)
    for kind, preset in kinds.items():
        skip = unused_arrays([f"{preset}/euclidean"])
        feats = Features(**{**full.__dict__, **{field[k]: _Unread() for k in skip}})
        _built(kind, feats, model)  # reads none of what it skips
        for k in set(LARGE) - skip:  # and each array it keeps is one it reads
            less = Features(**{**full.__dict__, field[k]: _Unread()})
            with pytest.raises(AssertionError, match="skipped was used"):
                _built(kind, less, model)
    assert unused_arrays(["beta-nn/cosine", "raw-pixels/correlation"]) == {
        "delit",
        "samples",
        "inliers",
    }


def test_rows_taken_from_a_memory_map_give_its_pages_back(tmp_path, monkeypatch):
    """_take copies the rows and releases the matrices it read (a memory map's, both of a
    harmonic recognizer's samples and inliers), a group of rows at a time: scattered rows map
    megabytes of a matrix."""
    import shbmm.pipeline.recognition as R
    from shbmm._util.io import scratch_array

    released = []
    monkeypatch.setattr(R, "release", lambda a: released.append(a))
    m = scratch_array((50, 7), np.float32, tmp_path)
    m[:] = np.arange(350, dtype=np.float32).reshape(50, 7)
    got = R._take(m, [3, 41, 7])
    assert np.array_equal(got, m[[3, 41, 7]]) and not np.shares_memory(got, m)
    assert released == [m]
    big = scratch_array((400, 7), np.float32, tmp_path)
    big[:] = np.arange(2800, dtype=np.float32).reshape(400, 7)
    many = list(np.random.default_rng(0).integers(0, 400, R._TAKE_ROWS + 5))  # scattered
    assert np.array_equal(R._take(big, many), np.asarray(big)[many])
    assert released[1:] == [big] * 2  # one release a group of _TAKE_ROWS rows
    view = np.asarray(big)  # a plain ndarray on the map, as the feature matrices are
    assert np.array_equal(R._take(view, many), view[many]) and released[3:] == [view] * 2
    near = list(range(10, 10 + R._TAKE_ROWS + 5))[::-1]  # a chunk of probes: read at once
    assert np.array_equal(R._take(view, near), view[near]) and released[5:] == [view]
    del released[1:]
    samples = np.where(np.arange(21).reshape(3, 7) % 2, 1.0, np.nan)
    inl = np.ones((3, 7), bool)
    rows = R._take(R._Samples(samples, inl), [2, 0])
    assert rows.shape == (2, 7) and released[1:] == [samples, inl]
