"""The named recognizer presets (shbmm.recognize.presets)."""

from __future__ import annotations

import pytest

from shbmm.recognize import RECOGNIZERS, make_recognizer, recognizer_name


def test_registry():
    kinds = {k: (v.features, v.metric) for k, v in RECOGNIZERS.items()}
    assert kinds == {
        "beta-nn": ("beta", "cosine"),
        "delit-nn": ("delit", "correlation"),
        "delit-nn-any-pose": ("delit", "correlation"),
        "beta-alpha-nn": ("beta_alpha", "cosine"),
        "raw-pixels": ("raw", "correlation"),
        "beta-wccn-nn": ("beta", "cosine"),  # learned on a world set (test_learned.py)
        "beta-lda-nn": ("beta", "cosine"),
        "delit-weighted-nn": ("delit", "correlation"),
        "delit-wccn-nn": ("delit", "cosine"),
        "harmonic-nn": ("harmonic", "residual"),  # its own metric only (test_harmonic.py)
        "harmonic-nn-all": ("harmonic_all", "residual"),
        "crop-pixels": ("crop", "correlation"),  # 2-D baselines (test_baselines.py)
        "histeq-pixels": ("histeq", "correlation"),
        "tan-triggs-nn": ("tan_triggs", "correlation"),
        "sqi-nn": ("sqi", "correlation"),
        "lbp-chi2": ("lbp", "chi2"),
        "lbph": ("lbph", "chi2"),
        "eigenfaces": ("crop", "euclidean"),
        "eigenfaces-no3": ("crop", "euclidean"),
        "fisherfaces": ("crop", "euclidean"),
        "dlib-resnet": ("dlib_resnet", "euclidean"),  # deep baseline (test_deep.py)
    }
    assert recognizer_name("beta-nn") == "beta-nn/cosine"
    assert recognizer_name("delit-nn", "euclidean") == "delit-nn/euclidean"
    assert make_recognizer("raw-pixels").metric == "correlation"
    rec = make_recognizer("delit-nn/cityblock", min_overlap=5)
    assert (rec.metric, rec.min_overlap) == ("cityblock", 5)
    with pytest.raises(ValueError, match="unknown recognizer 'lbp'"):
        make_recognizer("lbp")
    assert make_recognizer("eigenfaces-no3").learner.skip == 3  # learned on each gallery
    with pytest.raises(ValueError, match="metric='cosine'"):
        make_recognizer("beta-nn/euclidean", metric="cosine")
