"""The 2-D baselines' feature matrices on aligned crops, their provenance, and a run with every
baseline preset (on the tiny experiment's cached fits)."""

import json

import numpy as np
import pytest

from shbmm._util.validation import ConfigError
from shbmm.recognize import (
    CROP_KINDS,
    RECOGNIZERS,
    aligned_crops,
    baseline_features,
    crop_provenance,
    crops_of,
    histeq,
    lbp_histograms,
    self_quotient,
    tan_triggs,
)
from shbmm.recognize.align import CROP_ANCHORS

BASELINES = [
    "crop-pixels/correlation",
    "crop-pixels/euclidean",
    "histeq-pixels/correlation",
    "tan-triggs-nn/correlation",
    "sqi-nn/correlation",
    "lbp-chi2/chi2",
    "lbph/chi2",
    "eigenfaces/euclidean",
]


def _images(m=3, side=48, seed=0):
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[:side, :side]
    face = 60 + 100 * np.exp(-((xx - side / 2) ** 2 + (yy - side / 2) ** 2) / 150)
    raw = face[None] * rng.uniform(0.5, 1.5, (m, 1, 1)) + rng.uniform(0, 20, (m, side, side))
    anchors = np.tile(np.array([[16.0, 18], [32, 18], [24, 36]]), (m, 1, 1))
    anchors += rng.normal(0, 0.5, anchors.shape)
    return raw.reshape(m, -1), anchors


def test_every_kind_is_its_function_of_the_aligned_crop():
    raw, anchors = _images()
    anchors[2] = np.nan  # a failed fit: no anchors, no features
    crops = aligned_crops(raw.reshape(3, 48, 48), anchors, size=32)
    np.testing.assert_array_equal(crops_of(raw, anchors, size=32), crops)
    good = np.maximum(crops[:2], 0)
    expect = {
        "crop": good,
        "histeq": histeq(good),
        "tan_triggs": tan_triggs(good),
        "sqi": self_quotient(good),
        "lbp": lbp_histograms(good),
    }
    for kind in CROP_KINDS:
        f = baseline_features(kind, raw, anchors, size=32)
        assert f.dtype == np.float32 and len(f) == 3 and np.isnan(f[2]).all()
        assert np.isfinite(f[:2]).all()
        if kind in expect:
            np.testing.assert_allclose(f[:2], expect[kind].reshape(2, -1), rtol=1e-5, atol=1e-5)
    assert baseline_features("lbph", raw, anchors, size=32).shape[1] == 64 * 256
    # the crop puts the anchors where CROP_ANCHORS says: a dot at the mouth anchor lands there
    dot = np.zeros((1, 48, 48))
    dot[0, 36, 24] = 255
    c = crops_of(dot.reshape(1, -1), np.array([[[16.0, 18], [32, 18], [24, 36]]]), size=64)[0]
    assert np.unravel_index(np.argmax(c), c.shape) == tuple(np.rint(CROP_ANCHORS[2] * 64)[::-1])


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("nope",), "kind: 'nope' is not allowed"),
        (("crop", np.ones((2, 10)), np.zeros((2, 3, 2))), "raw: expected (m, H*W) rows of square"),
        (("crop", np.ones((2, 16)), None), "anchors: the features have no alignment anchors"),
    ],
)
def test_bad_input_is_one_line(args, message):
    raw, anchors = _images()
    args = (*args, raw, anchors)[:3]
    with pytest.raises(ConfigError) as info:
        baseline_features(*args)
    assert message.split(":")[0] in str(info.value) and "\n" not in str(info.value)


def test_crop_provenance_names_what_each_baseline_saw():
    assert crop_provenance(["beta-nn/cosine", "raw-pixels/correlation"]) is None
    prov = crop_provenance(["eigenfaces-no3/euclidean", "fisherfaces/euclidean", "lbp-chi2/chi2"])
    assert prov["size"] == 64 and prov["transform"].startswith("similarity")
    assert set(prov["kinds"]) == {
        "crop",
        "lbp",
        "eigenfaces-no3/euclidean",
        "fisherfaces/euclidean",
    }
    assert prov["kinds"]["fisherfaces/euclidean"]["trained_on"] == "world set"
    assert prov["kinds"]["eigenfaces-no3/euclidean"]["skip"] == 3
    assert prov["kinds"]["lbp"] == {
        "points": 8,
        "radius": 2.0,
        "grid": 7,
        "patterns": "u2",
        "cell": "histogram / pixel count",
    }
    json.dumps(prov)
    assert all(RECOGNIZERS[n.split("/")[0]].features in CROP_KINDS for n in BASELINES)


@pytest.mark.slow
def test_a_run_with_every_baseline(tiny_run, tmp_path):
    from shbmm.experiment.config import load_experiment
    from shbmm.studies.runs import run_experiment
    from tests.conftest import write_tiny

    _, ref, cache = tiny_run
    exp_file = write_tiny(tmp_path)
    text = exp_file.read_text().replace(
        '"raw-pixels/correlation"]', '"raw-pixels/correlation", ' + json.dumps(BASELINES)[1:]
    )
    exp_file.write_text(text)
    res = run_experiment(load_experiment(exp_file), tmp_path / "out", cache=cache)
    assert res["provenance"]["fits_cached"] == res["provenance"]["images"]  # the same fits
    assert set(res["recognizers"]) >= set(BASELINES)
    learner = res["provenance"]["crop"]["kinds"]["eigenfaces/euclidean"]
    assert learner["trained_on"] == "each gallery"
    for name in BASELINES:
        cells = res["recognizers"][name]["cells"]
        assert len(cells) == 4 and all(
            0 <= c["accuracy"] <= 1 and c["ms_per_probe"] >= 0 for c in cells
        )

    # the committed raw-pixel baseline is untouched by the new ones
    def acc(doc):
        return [
            (c["gallery"], c["probe"], c["accuracy"], c["n_probes"])
            for c in doc["recognizers"]["raw-pixels/correlation"]["cells"]
        ]

    assert acc(res) == acc(ref)
    # correlation of the crop is invariant to a gain: a probe that is its gallery image x k
    # would match; here the same-pose diagonal cells beat chance (1/3) for the crop pixels
    diag = [
        c
        for c in res["recognizers"]["crop-pixels/correlation"]["cells"]
        if c["gallery"] == c["probe"]
    ]
    assert all(c["accuracy"] > 1 / 3 for c in diag)
