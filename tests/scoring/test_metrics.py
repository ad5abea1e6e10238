"""Tests for shbmm.scoring.metrics against hand-made cases and slow reference implementations."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from shbmm.scoring.intervals import bootstrap_ci, clustered_ci
from shbmm.scoring.metrics import (
    accuracy_table,
    cmc,
    count_table,
    evaluate,
    mcnemar,
    rank1,
    subject_distances,
    true_rank,
    validate,
)

# ---------------------------------------------------------------------------------------------
# ranks


def reference_rank(distances, gallery_labels, probe_labels):
    """Slow, literal reading of the convention: min per subject, ties count against."""
    out = []
    for i, truth in enumerate(probe_labels):
        per_subject = {}
        for j, subj in enumerate(gallery_labels):
            d = distances[i][j]
            d = math.inf if math.isnan(d) else d
            per_subject[subj] = min(per_subject.get(subj, math.inf), d)
        mine = per_subject[truth]
        out.append(1 + sum(1 for s, d in per_subject.items() if s != truth and d <= mine))
    return np.array(out)


def test_hand_made_ranks_with_tie():
    d = [[1.0, 2.0, 3.0], [1.0, 1.0, 5.0], [0.5, 0.2, 3.0], [7.0, 7.0, 7.0]]
    ranks = true_rank(d, ["A", "B", "C"], ["A", "B", "C", "B"])
    # probe 1 ties with A -> rank 2 (against the probe); an all-equal row -> worst rank 3
    np.testing.assert_array_equal(ranks, [1, 2, 3, 3])
    assert ranks.dtype == np.int64


def test_several_images_per_subject_take_the_minimum():
    gallery = [2, 1, 1, 3, 2]
    d = [[5.0, 0.1, 4.0, 2.0, 0.3]]
    subjects, dist = subject_distances(d, gallery)
    np.testing.assert_array_equal(subjects, [1, 2, 3])
    np.testing.assert_array_equal(dist, [[0.1, 0.3, 2.0]])
    np.testing.assert_array_equal(true_rank(d, gallery, [2]), [2])
    np.testing.assert_array_equal(true_rank(d, gallery, [1]), [1])
    np.testing.assert_array_equal(true_rank(d, gallery, [3]), [3])


def test_nan_is_incomparable():
    nan = np.nan
    gallery = ["a", "a", "b", "c"]
    d = [
        [nan, 1.0, 2.0, 3.0],  # a: NaN image ignored, min 1.0 -> rank 1
        [nan, nan, 2.0, 3.0],  # a incomparable -> worst rank
        [1.0, 2.0, nan, nan],  # b, c incomparable; truth a -> rank 1
        [nan, nan, nan, nan],  # everything incomparable -> all tie -> worst
    ]
    _, dist = subject_distances(d, gallery)
    assert dist[0, 0] == 1.0 and np.isinf(dist[1, 0])
    np.testing.assert_array_equal(true_rank(d, gallery, ["a"] * 4), [1, 3, 1, 3])
    assert validate(d, gallery)[0][0, 0] == np.inf
    assert np.isnan(d[0][0])  # the input is not modified


@pytest.mark.parametrize("seed", range(5))
def test_true_rank_matches_reference_loop(seed):
    rng = np.random.default_rng(seed)
    gallery = rng.integers(0, 6, size=15)
    gallery[:6] = np.arange(6)
    probes = rng.choice(gallery, size=20)
    d = rng.integers(0, 4, size=(20, 15)).astype(float)  # many ties
    d[rng.random(d.shape) < 0.15] = np.nan
    np.testing.assert_array_equal(
        true_rank(d, gallery, probes), reference_rank(d.tolist(), gallery, probes)
    )


def test_cmc_properties():
    rng = np.random.default_rng(1)
    s = 8
    gallery = np.repeat(np.arange(s), 2)
    probes = rng.integers(0, s, size=50)
    d = rng.random((50, 2 * s))
    ranks = true_rank(d, gallery, probes)
    curve = cmc(ranks, s + 3)
    assert curve.shape == (s + 3,)
    assert np.all(np.diff(curve) >= 0)
    assert curve[0] == rank1(ranks)
    assert curve[s - 1] == 1.0 and np.all(curve[s:] == 1.0)
    for k in range(1, s + 1):
        assert curve[k - 1] == np.mean(ranks <= k)


def test_rank1_and_cmc_by_hand():
    ranks = [1, 1, 2, 4, 1]
    assert rank1(ranks) == 0.6
    np.testing.assert_allclose(cmc(ranks, 4), [0.6, 0.8, 0.8, 1.0])


def test_evaluate_names_scores():
    d = [[0.0, 1.0], [1.0, 0.5]]
    scores = evaluate(d, ["x", "y"], ["x", "x"], k_max=3)
    assert scores["rank1"] == 0.5
    np.testing.assert_allclose(scores["cmc"], [0.5, 1.0, 1.0])
    assert scores["n_probes"] == 2 and scores["n_subjects"] == 2


# ---------------------------------------------------------------------------------------------
# edge cases across all metrics at once


def _all_metrics(d, gallery, probes):
    ranks = true_rank(d, gallery, probes)
    correct = ranks == 1
    df = pd.DataFrame({"subject": probes, "pose": "frontal", "light": "f01", "correct": correct})
    return {
        "evaluate": evaluate(d, gallery, probes, k_max=len(set(gallery))),
        "table": accuracy_table(df, ["pose"], ["light"]),
        "ci": bootstrap_ci(df, n_boot=200),
        "mcnemar_self": mcnemar(correct, correct),
    }


def test_perfect_case_all_metrics():
    s = 5
    out = _all_metrics(1.0 - np.eye(s), np.arange(s), np.arange(s))
    assert out["evaluate"]["rank1"] == 1.0
    np.testing.assert_array_equal(out["evaluate"]["cmc"], np.ones(s))
    assert out["table"].loc["frontal", "f01"] == 1.0
    assert out["ci"] == (1.0, 1.0)
    assert out["mcnemar_self"]["p_value"] == 1.0


def test_all_wrong_case_all_metrics():
    s = 5
    out = _all_metrics(np.ones((s, s)), np.arange(s), np.arange(s))  # all ties -> all worst
    assert out["evaluate"]["rank1"] == 0.0
    np.testing.assert_array_equal(out["evaluate"]["cmc"], [0, 0, 0, 0, 1])
    assert out["table"].loc["frontal", "f01"] == 0.0
    assert out["ci"] == (0.0, 0.0)
    m = out["mcnemar_self"]
    assert (m["b"], m["c"], m["p_value"]) == (0, 0, 1.0)


# ---------------------------------------------------------------------------------------------
# tables


@pytest.fixture
def probe_table():
    return pd.DataFrame(
        {
            "gallery_pose": ["f", "f", "f", "s", "s", "s", "s"],
            "probe_pose": ["f", "s", "s", "f", "f", "f", "s"],
            "light": [1, 1, 2, 1, 2, 2, 1],
            "correct": [True, True, False, True, False, False, True],
        }
    )


def test_accuracy_table_by_hand(probe_table):
    acc = accuracy_table(probe_table, ["gallery_pose"], ["probe_pose"])
    expected = pd.DataFrame([[1.0, 0.5], [1 / 3, 1.0]], index=["f", "s"], columns=["f", "s"])
    np.testing.assert_allclose(acc.to_numpy(), expected.to_numpy())
    assert list(acc.index) == ["f", "s"] and list(acc.columns) == ["f", "s"]
    counts = count_table(probe_table, ["gallery_pose"], ["probe_pose"])
    np.testing.assert_array_equal(counts.to_numpy(), [[1, 2], [3, 1]])
    assert counts.index.equals(acc.index) and counts.columns.equals(acc.columns)


def test_accuracy_table_empty_cell_and_two_column_levels(probe_table):
    acc = accuracy_table(probe_table, "gallery_pose", ["probe_pose", "light"])
    assert acc.loc["f", ("s", 2)] == 0.0
    assert np.isnan(acc.loc["f", ("f", 2)])  # no probe there
    counts = count_table(probe_table, "gallery_pose", ["probe_pose", "light"])
    assert counts.loc["f", ("f", 2)] == 0 and counts.loc["s", ("f", 2)] == 2


def test_accuracy_table_one_sided(probe_table):
    acc = accuracy_table(probe_table, ["gallery_pose"], [])
    np.testing.assert_allclose(acc["correct"].to_numpy(), [2 / 3, 0.5])
    as_int = probe_table.assign(ok=probe_table["correct"].astype(int))
    acc = accuracy_table(as_int, [], "light", correct="ok")
    np.testing.assert_allclose(acc.loc["ok"].to_numpy(), [1.0, 0.0])  # light 1: 4/4, light 2: 0/3


# ---------------------------------------------------------------------------------------------
# bootstrap


def _cluster_frame(n_subjects, seed=0):
    rng = np.random.default_rng(seed)
    sizes = rng.integers(2, 9, size=n_subjects)
    skill = rng.uniform(0.3, 1.0, size=n_subjects)
    subject = np.repeat(np.arange(n_subjects), sizes)
    correct = rng.random(subject.size) < skill[subject]
    return pd.DataFrame({"subject": subject, "correct": correct})


def reference_bootstrap(df, n_boot, level, seed):
    """Slow loop: draw subjects, concatenate their probes, take the mean."""
    rng = np.random.default_rng(seed)
    groups = [g["correct"].to_numpy() for _, g in df.groupby("subject")]
    acc = []
    for _ in range(n_boot):
        pick = rng.integers(0, len(groups), size=len(groups))
        acc.append(np.concatenate([groups[i] for i in pick]).mean())
    return tuple(np.quantile(acc, [(1 - level) / 2, (1 + level) / 2]))


def test_bootstrap_deterministic_and_contains_estimate():
    df = _cluster_frame(30)
    a = bootstrap_ci(df, seed=3)
    assert a == bootstrap_ci(df, seed=3)
    assert a == bootstrap_ci(df, seed=np.random.default_rng(3))
    assert a != bootstrap_ci(df, seed=4)
    lo, hi = a
    assert lo < df["correct"].mean() < hi
    assert 0.0 <= lo and hi <= 1.0


def test_bootstrap_pools_probes():
    # 30 subjects with 9/10 correct, 30 with a single wrong probe: pooled accuracy 270/330 = 0.82,
    # while the mean of per-subject accuracies would be 0.45
    subject = np.r_[np.repeat(np.arange(30), 10), np.arange(30, 60)]
    correct = np.r_[np.tile(np.arange(10) > 0, 30), np.zeros(30, bool)]
    lo, hi = bootstrap_ci(pd.DataFrame({"subject": subject, "correct": correct}), n_boot=2000)
    assert 0.7 < lo < 270 / 330 < hi < 0.95


def test_bootstrap_matches_reference_loop():
    df = _cluster_frame(12, seed=5)
    fast = bootstrap_ci(df, n_boot=4000, level=0.9, seed=1)
    slow = reference_bootstrap(df, 4000, 0.9, seed=2)
    np.testing.assert_allclose(fast, slow, atol=0.03)


def test_bootstrap_narrows_with_more_subjects():
    df = _cluster_frame(10, seed=2)
    copies = pd.concat([df.assign(subject=df["subject"] + 100 * i) for i in range(4)])
    lo1, hi1 = bootstrap_ci(df, n_boot=2000)
    lo4, hi4 = bootstrap_ci(copies, n_boot=2000)
    assert hi4 - lo4 < 0.7 * (hi1 - lo1)  # about half: width ~ 1/sqrt(subjects)


def test_bootstrap_resamples_subjects_not_probes():
    # every subject all right or all wrong: a subject bootstrap is much wider than a probe one
    df = pd.DataFrame({"subject": np.repeat(np.arange(10), 20), "correct": np.repeat([1, 0], 100)})
    lo, hi = bootstrap_ci(df, n_boot=2000)
    probe_level = bootstrap_ci(df.assign(subject=np.arange(200)), n_boot=2000)
    assert hi - lo > 2 * (probe_level[1] - probe_level[0])


# ---------------------------------------------------------------------------------------------
# clustered (effective-n) Wilson and Clopper-Pearson intervals

Z = 1.959963984540054  # the 0.975 quantile of the standard normal


def wilson_by_hand(k, n, z=Z):
    """Wilson's score interval, as printed: (p + z²/2n ± z √(p(1-p)/n + z²/4n²)) / (1 + z²/n)."""
    p = k / n
    centre = p + z * z / (2 * n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return (centre - half) / (1 + z * z / n), (centre + half) / (1 + z * z / n)


def _homogeneous(k_per_subject, n_per_subject, subjects):
    """Every subject has k of n right: no between-subject variance."""
    correct = np.tile(np.arange(n_per_subject) < k_per_subject, subjects)
    return correct, np.repeat(np.arange(subjects), n_per_subject)


@pytest.mark.parametrize(("k", "n"), [(28, 28), (27, 28), (0, 10), (1, 10), (15, 30), (7, 30)])
def test_wilson_by_hand_on_one_subject(k, n):
    lo, hi, n_eff = clustered_ci(np.arange(n) < k, np.zeros(n))  # one subject: deff = 1
    assert n_eff == n
    np.testing.assert_allclose((lo, hi), np.clip(wilson_by_hand(k, n), 0, 1), atol=1e-12)


def test_wilson_of_a_perfect_28_probe_cell_is_not_collapsed():
    correct, subject = _homogeneous(7, 7, 4)  # 28 of 28 right, 4 subjects
    lo, hi, n_eff = clustered_ci(correct, subject)
    assert (lo, hi, n_eff) == (pytest.approx(28 / (28 + Z * Z)), 1.0, 28.0)
    assert round(lo, 3) == 0.879 and lo < 1.0  # never [1, 1]
    lo, hi, _ = clustered_ci(correct, subject, method="clopper-pearson")
    assert (lo, hi) == (pytest.approx(0.025 ** (1 / 28)), 1.0) and round(lo, 3) == 0.877
    assert clustered_ci(~correct, subject)[:2] == (0.0, pytest.approx(Z * Z / (28 + Z * Z)))


@pytest.mark.parametrize(("k", "n", "s"), [(5, 10, 4), (3, 8, 3), (1, 7, 2), (7, 7, 4)])
def test_homogeneous_subjects_give_n_eff_equal_n(k, n, s):
    correct, subject = _homogeneous(k, n, s)
    lo, hi, n_eff = clustered_ci(correct, subject)
    assert n_eff == n * s
    np.testing.assert_allclose((lo, hi), np.clip(wilson_by_hand(k * s, n * s), 0, 1))


def test_design_effect_by_hand():
    # 4 subjects of 8 probes, two all right and two all wrong: p = 1/2,
    # v = 4/3 * 4 * 4² / 32² = 1/12, binomial p(1-p)/n = 1/128, deff = 128/12, n_eff = 3 = S - 1
    correct = np.repeat([True, True, False, False], 8)
    subject = np.repeat(np.arange(4), 8)
    lo, hi, n_eff = clustered_ci(correct, subject)
    assert n_eff == pytest.approx(3.0)
    np.testing.assert_allclose((lo, hi), wilson_by_hand(1.5, 3.0))
    # unequal spread: subjects with 8/8, 6/8, 4/8 right (p = 3/4)
    correct = np.r_[np.ones(8), np.arange(8) < 6, np.arange(8) < 4].astype(bool)
    k, nj, p = np.array([8, 6, 4]), 8, 0.75
    v = 3 / 2 * np.sum((k - p * nj) ** 2) / 24**2
    assert clustered_ci(correct, np.repeat([0, 1, 2], 8))[2] == pytest.approx(p * (1 - p) / v)


@pytest.mark.parametrize(("k", "n"), [(28, 28), (27, 28), (0, 12), (3, 12), (15, 30), (24, 30)])
@pytest.mark.parametrize("level", [0.95, 0.9])
def test_clopper_pearson_is_the_beta_quantiles(k, n, level):
    lo, hi, _ = clustered_ci(np.arange(n) < k, np.zeros(n), level=level, method="clopper-pearson")
    a = (1 - level) / 2
    want_lo = 0.0 if k == 0 else stats.beta.ppf(a, k, n - k + 1)
    want_hi = 1.0 if k == n else stats.beta.ppf(1 - a, k + 1, n - k)
    assert (lo, hi) == (pytest.approx(want_lo, abs=1e-12), pytest.approx(want_hi, abs=1e-12))
    exact = stats.binomtest(k, n).proportion_ci(confidence_level=level, method="exact")
    assert (lo, hi) == (pytest.approx(exact.low, abs=1e-9), pytest.approx(exact.high, abs=1e-9))


def test_clustered_interval_widens_with_clustering_and_holds_the_estimate():
    df = _cluster_frame(30, seed=4)
    c, s = df["correct"].to_numpy(), df["subject"].to_numpy()
    lo, hi, n_eff = clustered_ci(c, s)
    assert 1 <= n_eff <= c.size and lo < c.mean() < hi
    flat = clustered_ci(c, np.zeros(c.size))  # ignoring the subjects
    assert hi - lo >= flat[1] - flat[0]
    lo90, hi90, _ = clustered_ci(c, s, level=0.9)
    assert lo < lo90 < hi90 < hi
    assert clustered_ci(list(c), list(s)) == (lo, hi, n_eff)  # lists as arrays


def test_bad_clustered_ci_names_the_argument():
    c, s = np.array([True, False, True]), np.array(["a", "a", "b"])
    cases = [
        (lambda: clustered_ci(c, s, level=1.0), "level: expected a number in (0, 1), got 1.0"),
        (
            lambda: clustered_ci(c, s, method="bca"),
            "method: unknown value 'bca'; allowed: 'wilson', 'clopper-pearson'",
        ),
        (lambda: clustered_ci(c, s[:2]), "subject: expected 1-D of length 3, got shape (2,)"),
        (lambda: clustered_ci([], []), "correct: expected a non-empty 1-D array, got shape (0,)"),
        (
            lambda: clustered_ci([1.0, np.nan], ["a", "b"]),
            "correct: expected booleans or 0/1 (no NaN)",
        ),
        (
            lambda: clustered_ci(c, np.array(["a", None, "b"], dtype=object)),
            "subject: has missing values",
        ),
    ]
    for call, message in cases:
        with pytest.raises(ValueError) as info:
            call()
        assert str(info.value) == message


# ---------------------------------------------------------------------------------------------
# McNemar


def _pairs(n11, b, c, n00):
    a = np.r_[np.ones(n11 + b, bool), np.zeros(c + n00, bool)]
    bb = np.r_[np.ones(n11, bool), np.zeros(b, bool), np.ones(c, bool), np.zeros(n00, bool)]
    return a, bb


def test_mcnemar_small_exact():
    a, b = _pairs(20, 7, 2, 5)
    out = mcnemar(a, b)
    assert (out["b"], out["c"], out["n"], out["method"]) == (7, 2, 34, "exact")
    assert out["p_value"] == pytest.approx(stats.binomtest(7, 9, 0.5).pvalue, rel=1e-12)
    assert out["p_value"] == pytest.approx(2 * (1 + 9 + 36) / 512, rel=1e-12)  # by hand
    assert mcnemar(b, a)["p_value"] == pytest.approx(out["p_value"])


def test_mcnemar_identical_gives_one():
    a = np.array([1, 0, 1, 1, 0])
    out = mcnemar(a, a)
    assert (out["b"], out["c"], out["p_value"]) == (0, 0, 1.0)


def test_mcnemar_large_chi_square():
    a, b = _pairs(50, 30, 15, 10)
    out = mcnemar(a, b)
    assert out["method"] == "chi2"
    x = (abs(30 - 15) - 1) ** 2 / 45
    assert out["statistic"] == pytest.approx(x)
    assert out["p_value"] == pytest.approx(math.erfc(math.sqrt(x / 2)), rel=1e-10)  # chi2(1) sf


def test_mcnemar_switches_at_25():
    assert mcnemar(*_pairs(0, 12, 12, 0))["method"] == "exact"
    out = mcnemar(*_pairs(0, 13, 12, 0))
    assert out["method"] == "chi2" and out["statistic"] == 0.0 and out["p_value"] == 1.0


# ---------------------------------------------------------------------------------------------
# bad input


@pytest.mark.parametrize(
    ("call", "name"),
    [
        (lambda: true_rank([[1.0, 2.0]], ["a"], ["a"]), "gallery_labels"),
        (lambda: true_rank([[1.0, 2.0]], ["a", "b"], ["a", "b"]), "probe_labels"),
        (lambda: true_rank([[1.0, 2.0]], ["a", "b"], ["z"]), "probe_labels"),
        (lambda: true_rank([[1.0, 2.0]], [1, 2], ["a"]), "probe_labels"),
        (lambda: true_rank([1.0, 2.0], ["a", "b"], ["a"]), "distances"),
        (lambda: subject_distances(np.zeros((2, 0)), []), "distances"),
        (lambda: validate([["x", "y"]], ["a", "b"]), "distances"),
        (lambda: rank1([]), "ranks"),
        (lambda: rank1([0, 1]), "ranks"),
        (lambda: rank1([1.5]), "ranks"),
        (lambda: cmc([1, 2], 0), "k_max"),
        (lambda: evaluate([[1.0]], ["a"], ["a"], k_max=2.5), "k_max"),
        (lambda: mcnemar([True, False], [True]), "correct_b"),
        (lambda: mcnemar([[True]], [True]), "correct_a"),
        (lambda: mcnemar([0, 2], [1, 1]), "correct_a"),
    ],
)
def test_bad_arrays_name_the_argument(call, name):
    with pytest.raises(ValueError, match=name):
        call()


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"rows": ["nope"], "cols": ["probe_pose"]}, "rows"),
        ({"rows": ["gallery_pose"], "cols": ["nope"]}, "cols"),
        ({"rows": ["gallery_pose"], "cols": ["probe_pose"], "correct": "light"}, "correct"),
        ({"rows": [], "cols": []}, "rows"),
    ],
)
def test_bad_tables_name_the_argument(probe_table, kwargs, name):
    with pytest.raises(ValueError, match=name):
        accuracy_table(probe_table, **kwargs)
    with pytest.raises(ValueError, match=name):
        count_table(probe_table, **kwargs)


def test_bad_bootstrap_names_the_argument():
    df = _cluster_frame(4)
    for kwargs, name in [
        ({"level": 1.0}, "level"),
        ({"n_boot": 0}, "n_boot"),
        ({"subject": "who"}, "subject"),
        ({"correct": "subject"}, "correct"),
    ]:
        with pytest.raises(ValueError, match=name):
            bootstrap_ci(df, **kwargs)
    with pytest.raises(ValueError, match="correct"):
        bootstrap_ci(df.assign(correct=np.where(df["correct"], 1.0, np.nan)))
    with pytest.raises(ValueError, match="df"):
        bootstrap_ci(df.iloc[:0])


def test_argument_errors_are_one_line_name_then_problem():
    df = _cluster_frame(4)
    cases = [
        (lambda: bootstrap_ci(df, n_boot=0), "n_boot: expected an integer >= 1, got 0"),
        (
            lambda: bootstrap_ci(df, n_boot=True),
            "n_boot: expected an integer >= 1, got True (bool)",
        ),
        (lambda: bootstrap_ci(df, level=1.0), "level: expected a number in (0, 1), got 1.0"),
        (lambda: cmc([1, 2], 0), "k_max: expected an integer >= 1, got 0"),
        (lambda: rank1([0, 1]), "ranks: expected integers >= 1"),
        (lambda: mcnemar([True, False], [True]), "correct_b: has length 1, correct_a has length 2"),
        (lambda: bootstrap_ci(df.iloc[:0]), "df: has no probes"),
    ]
    for call, message in cases:
        with pytest.raises(ValueError) as info:
            call()
        assert str(info.value) == message
