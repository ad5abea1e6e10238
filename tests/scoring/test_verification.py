"""Verification metrics against analytic cases and an independent computation (scikit-learn's
ROC, and brute force over every threshold)."""

import numpy as np
import pytest
from sklearn.metrics import roc_curve

from shbmm.scoring.verification import (
    FAR_LEVELS,
    ROC_GRID,
    det,
    eer,
    roc,
    tar_at_far,
    verification_summary,
)


def _brute_rates(gen, imp):
    """FAR and FRR at every threshold between and around the scores, by counting."""
    s = np.unique(np.concatenate([gen, imp]))
    t = np.concatenate([[s[0] - 1], (s[:-1] + s[1:]) / 2, [s[-1] + 1]])
    far = (imp[None, :] >= t[:, None]).mean(1)
    frr = (gen[None, :] < t[:, None]).mean(1)
    return far, frr


def _sklearn_eer(gen, imp):
    """EER from scikit-learn's ROC, crossing found by linear interpolation of FNR - FPR."""
    y = np.r_[np.ones(gen.size), np.zeros(imp.size)]
    fpr, tpr, _ = roc_curve(y, np.r_[gen, imp], drop_intermediate=False)
    fnr = 1 - tpr
    d = fpr - fnr
    k = np.flatnonzero(d >= 0)[0]
    if d[k] == 0:
        return fpr[k]
    w = d[k - 1] / (d[k - 1] - d[k])
    return fpr[k - 1] + w * (fpr[k] - fpr[k - 1])


def test_separable_scores_have_zero_eer_and_full_tar():
    gen, imp = np.array([5.0, 6, 7]), np.array([1.0, 2, 3, 4])
    assert eer(gen, imp) == 0.0
    assert all(tar_at_far(gen, imp, f) == 1.0 for f in FAR_LEVELS)


def test_identical_distributions_give_an_eer_of_one_half():
    s = np.arange(10.0)
    assert eer(s, s) == pytest.approx(0.5)


def test_reversed_scores_give_an_eer_of_one():
    assert eer([1.0, 2.0], [3.0, 4.0]) == pytest.approx(1.0)


def test_a_hand_worked_case():
    # genuine 0.9 0.8 0.4, impostor 0.7 0.3: accept >= 0.8: FAR 0, FRR 1/3;
    # accept >= 0.7: FAR 1/2, FRR 1/3; the crossing is on the first segment where FAR rises
    far, tar, t = roc([0.9, 0.8, 0.4], [0.7, 0.3])
    assert np.allclose(far, [0, 0, 0, 0.5, 0.5, 1])
    assert np.allclose(tar, [0, 1 / 3, 2 / 3, 2 / 3, 1, 1])
    assert t[0] == np.inf and np.all(np.diff(t[1:]) < 0)
    # between (FAR 0, FRR 1/3) and (FAR 1/2, FRR 1/3): FAR = FRR at 1/3
    assert eer([0.9, 0.8, 0.4], [0.7, 0.3]) == pytest.approx(1 / 3)
    assert tar_at_far([0.9, 0.8, 0.4], [0.7, 0.3], 0.1) == pytest.approx(2 / 3)


@pytest.mark.parametrize("seed", range(6))
def test_eer_agrees_with_scikit_learns_roc_and_brute_force(seed):
    rng = np.random.default_rng(seed)
    gen = rng.normal(1.5, 1, 40 + seed * 7).round(1)  # rounding makes ties
    imp = rng.normal(0, 1, 300 + seed * 11).round(1)
    e = eer(gen, imp)
    assert e == pytest.approx(_sklearn_eer(gen, imp), abs=1e-12)
    far, frr = _brute_rates(gen, imp)
    assert np.max(np.minimum(far, frr)) - 1e-12 <= e <= np.min(np.maximum(far, frr)) + 1e-12


@pytest.mark.parametrize("seed", range(4))
def test_tar_at_far_is_the_best_tar_over_thresholds_within_the_far(seed):
    rng = np.random.default_rng(seed)
    gen, imp = rng.normal(2, 1, 50), rng.normal(0, 1, 2000)
    far, frr = _brute_rates(gen, imp)
    for f in (*FAR_LEVELS, 0.0, 1.0):
        assert tar_at_far(gen, imp, f) == pytest.approx((1 - frr[far <= f]).max())


def test_infinite_scores_are_never_accepted_before_everything_is():
    gen, imp = np.array([-np.inf, 2.0]), np.array([-np.inf, 0.0])
    far, tar, _ = roc(gen, imp)
    assert far[-2] == 0.5 and tar[-2] == 0.5 and far[-1] == tar[-1] == 1


def test_det_is_the_roc_on_normal_deviates():
    from scipy.stats import norm

    gen, imp = [0.9, 0.8, 0.4], [0.7, 0.3]
    x, y = det(gen, imp)
    far, tar, _ = roc(gen, imp)
    assert np.allclose(norm.cdf(x), far) and np.allclose(norm.cdf(y), 1 - tar)


def test_summary_holds_the_grid_and_the_levels():
    rng = np.random.default_rng(0)
    gen, imp = rng.normal(2, 1, 30), rng.normal(0, 1, 900)
    s = verification_summary(gen, imp)
    assert s["n_genuine"] == 30 and s["n_impostor"] == 900
    assert list(s["tar_at_far"]) == ["0.1", "0.01", "0.001"]
    assert s["roc"]["far"] == list(ROC_GRID) and len(s["roc"]["tar"]) == len(ROC_GRID)
    assert np.all(np.diff(s["roc"]["tar"]) >= 0) and s["roc"]["tar"][-1] == 1.0
    assert s["tar_at_far"]["0.01"] == tar_at_far(gen, imp, 0.01)


@pytest.mark.parametrize(
    ("gen", "imp", "message"),
    [
        ([], [1.0], "genuine: expected at least one score"),
        ([1.0], [np.nan], "impostor: expected scores without NaN"),
    ],
)
def test_bad_scores_are_refused_naming_the_argument(gen, imp, message):
    with pytest.raises(ValueError, match=message):
        eer(gen, imp)


def test_a_far_level_outside_zero_one_is_refused():
    with pytest.raises(ValueError, match="far_level: expected a number from 0 to 1, got 2"):
        tar_at_far([1.0], [0.0], 2)
