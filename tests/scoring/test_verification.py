"""Verification metrics against analytic cases and an independent computation (scikit-learn's
ROC, and brute force over every threshold)."""

import json
from pathlib import Path

import numpy as np
import pytest
from sklearn.metrics import roc_curve

from shbmm.scoring.verification import (
    FAR_LEVELS,
    ROC_GRID,
    det,
    eer,
    far_measurable,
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
    gen, imp = np.array([5.0, 6, 7]), np.linspace(1.0, 4.0, 1000)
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
    assert tar_at_far([0.9, 0.8, 0.4], [0.7, 0.3], 0.5) == pytest.approx(1.0)
    assert np.isnan(tar_at_far([0.9, 0.8, 0.4], [0.7, 0.3], 0.1))  # 2 impostors: FAR >= 0.5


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
    for f in (*FAR_LEVELS, 1.0):
        assert tar_at_far(gen, imp, f) == pytest.approx((1 - frr[far <= f]).max())
    assert np.isnan(tar_at_far(gen, imp, 0.0))  # below 1 / 2000: not measurable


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
    # below 1/900 the grid is not measurable (null), above it non-decreasing up to 1
    low = [f < 1 / 900 for f in ROC_GRID]
    assert [t is None for t in s["roc"]["tar"]] == low
    measured = [t for t in s["roc"]["tar"] if t is not None]
    assert np.all(np.diff(measured) >= 0) and measured[-1] == 1.0
    assert s["tar_at_far"]["0.001"] is None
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


#: A planted cell: 4 genuine and 10 impostor pairs, scores by hand.
PLANTED_GEN = np.array([0.95, 0.85, 0.6, 0.3])
PLANTED_IMP = np.array([0.9, 0.5, 0.45, 0.4, 0.35, 0.25, 0.2, 0.15, 0.1, 0.05])


def test_tar_below_one_over_n_impostor_is_undefined_not_the_tar_at_far_zero():
    gen, imp = PLANTED_GEN, PLANTED_IMP
    # by hand: accept >= 0.95: FAR 0, TAR 1/4; accept >= 0.9: FAR 1/10, TAR 1/4;
    # accept >= 0.85: FAR 1/10, TAR 2/4; accept >= 0.6: FAR 1/10, TAR 3/4;
    # accept >= 0.5: FAR 2/10. So TAR at FAR 0.1 is 3/4; FAR 0.01 and 0.001 lie below the
    # smallest FAR above 0 that 10 impostors can show (1/10), where the old answer was 1/4
    assert tar_at_far(gen, imp, 0.1) == 0.75
    assert np.isnan(tar_at_far(gen, imp, 0.01)) and np.isnan(tar_at_far(gen, imp, 0.001))
    assert [far_measurable(f, 10) for f in FAR_LEVELS] == [True, False, False]
    assert far_measurable(0.001, 1000) and not far_measurable(0.000999, 1000)
    s = verification_summary(gen, imp)
    assert s["tar_at_far"] == {"0.1": 0.75, "0.01": None, "0.001": None}
    grid = dict(zip(s["roc"]["far"], s["roc"]["tar"], strict=True))
    assert all(grid[f] is None for f in ROC_GRID if f < 0.1)
    # accept >= 0.45: FAR 3/10, TAR 3/4; accept >= 0.3: FAR 5/10, TAR 1
    assert grid[0.1] == grid[0.178] == grid[0.316] == 0.75 and grid[0.562] == 1.0
    assert "NaN" not in json.dumps(s) and json.loads(json.dumps(s)) == s  # null, valid JSON


def test_the_schema_accepts_null_where_the_summary_emits_it():
    import jsonschema

    from shbmm.experiment.schema import results_schema

    root = Path(__file__).resolve().parents[2]
    doc = json.loads((root / "reports" / "quick" / "results.json").read_text())
    cell = next(c for r in doc["recognizers"].values() for c in r["cells"] if "verification" in c)
    cell["verification"] = verification_summary(PLANTED_GEN, PLANTED_IMP)
    jsonschema.validate(doc, results_schema())
    cell["verification"]["tar_at_far"]["0.1"] = 1.5  # still a fraction where not null
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(doc, results_schema())
