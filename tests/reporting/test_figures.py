"""The report's figures: per-cell curves over exactly the cell's probes, one colour per
recognizer everywhere, lights in rig order as categories, titles and labels."""

import json

import numpy as np
import pandas as pd
import pytest

from shbmm.reporting.figures import (
    cell_label,
    cmc_figure,
    det_figure,
    illumination_figure,
    recognizer_colours,
    roc_figure,
    score_curves,
    verification_curves,
)
from shbmm.scene.rigs import get_rig


@pytest.fixture(scope="module")
def run(tiny_run):
    folder, res, _ = tiny_run
    return res, pd.read_csv(folder / "per_probe.csv")


def _lines(fig):
    """(panel title, label, colour, x, y) of every labelled line of a figure."""
    return [
        (ax.get_title(), ln.get_label(), ln.get_color(), ln.get_xdata(), ln.get_ydata())
        for ax in fig.axes
        for ln in ax.get_lines()
        if not ln.get_label().startswith("_")
    ]


def test_one_colour_per_recognizer_across_all_figures(run):
    res, pp = run
    colours = recognizer_colours(res["recognizers"])
    assert len(set(colours.values())) == len(colours)
    for fig in (
        cmc_figure(res, pp),
        roc_figure(res),
        det_figure(res),
        illumination_figure(res, pp, list(get_rig("pie").illuminations)),
    ):
        seen = _lines(fig)
        assert seen
        for _, label, colour, _, _ in seen:
            assert colour == colours[label.split(" (")[0]], label


def test_cmc_panels_are_per_cell_over_that_cells_probes(run):
    res, pp = run
    fig = cmc_figure(res, pp, k_max=10)
    lines = _lines(fig)
    for title, label, _, x, y in lines:
        g, p = title.split(" → ")
        sel = pp[(pp.recognizer == label) & (pp.gallery_pose == g) & (pp.probe_pose == p)]
        assert list(x) == list(range(1, 4))  # 3 subjects: ranks 1..3
        assert np.allclose(y, [(sel["rank"] <= k).mean() for k in x])
    # the same-pose recognizer has curves in the diagonal panels only
    assert {t for t, lab, *_ in lines if lab == "delit-nn/correlation"} == {
        "frontal → frontal",
        "side → side",
    }
    assert fig.texts[0].get_text().startswith("tiny: CMC per cell")  # the title
    assert all(ax.get_xlabel() == "rank" and ax.get_ylabel() for ax in fig.axes if ax.lines)


#: A planted cell: 4 genuine and 10 impostor pairs (TAR at FAR 0.1 is 3/4; at 0.01 and
#: 0.001 not measurable), and its results.json part.
PLANTED = (
    np.array([0.95, 0.85, 0.6, 0.3]),
    np.array([0.9, 0.5, 0.45, 0.4, 0.35, 0.25, 0.2, 0.15, 0.1, 0.05]),
)
PLANTED_RESULTS = {
    "experiment": "planted",
    "recognizers": {"r": {"cells": [{"gallery": {"pose": "frontal"}, "probe": {"pose": "side"}}]}},
}


def _planted():
    from shbmm.scoring.verification import verification_summary

    res = json.loads(json.dumps(PLANTED_RESULTS))
    res["recognizers"]["r"]["cells"][0]["verification"] = verification_summary(*PLANTED)
    return res, verification_curves({("r", "frontal → side"): PLANTED})


def _markers(fig):
    """(x, y) of the operating-point squares of every panel."""
    return [(ln.get_xdata(), ln.get_ydata()) for ln in fig.axes[0].lines if ln.get_marker() == "s"]


def test_roc_is_drawn_from_the_scores_as_roc_curve_gives_it():
    from sklearn.metrics import roc_curve

    res, curves = _planted()
    gen, imp = PLANTED
    far, tar, _ = roc_curve(np.r_[np.ones(4), np.zeros(10)], np.r_[gen, imp])
    fig = roc_figure(res, curves)
    ((_, label, _, x, y),) = _lines(fig)
    assert label == "r" and np.array_equal(x, far) and np.array_equal(y, tar)
    assert far[0] == 0 and fig.axes[0].get_xscale() == "log"  # FAR 0 masked: no tail
    assert fig.axes[0].get_xlim()[0] > 0.05  # the axis starts near 1/10, not at a clipped 0
    # operating points: FAR 0.1 only (0.01 and 0.001 are below 1/10), at the hand TAR 3/4
    ((mx, my),) = _markers(fig)
    assert list(mx) == [0.1] and list(my) == [0.75]


def test_det_is_the_rocs_corners_on_probit_axes_labelled_in_per_cent():
    from scipy.stats import norm
    from sklearn.metrics import roc_curve

    res, curves = _planted()
    gen, imp = PLANTED
    y_true, score = np.r_[np.ones(4), np.zeros(10)], np.r_[gen, imp]
    far, tar, _ = roc_curve(y_true, score, drop_intermediate=True)
    fpr, fnr = far[::-1], 1 - tar[::-1]  # det_curve's rates (its drop_intermediate is 1.7's)
    fig = det_figure(res, curves)
    ((_, _, _, x, y),) = _lines(fig)
    keep = (fpr > 0) & (fpr < 1) & (fnr > 0) & (fnr < 1)  # rates of 0 are at minus infinity
    assert np.allclose(x, norm.ppf(fpr[keep])) and np.allclose(y, norm.ppf(fnr[keep]))
    assert np.all(np.isfinite(x)) and np.all(np.isfinite(y))  # nothing beyond the data
    ax = fig.axes[0]
    ticks = ax.get_xticks()
    labels = [t.get_text() for t in ax.get_xticklabels()]
    assert np.allclose(norm.cdf(ticks), [float(t) / 100 for t in labels])  # probit, in %
    assert "50" in labels and ax.get_xlabel() == "false accept rate (%)"
    ((mx, my),) = _markers(fig)  # FAR 0.1 only, at FRR 1/4
    assert np.allclose(mx, norm.ppf([0.1])) and np.allclose(my, norm.ppf([0.25]))


def test_without_scores_the_grid_is_drawn_without_its_unmeasurable_points():
    res, _ = _planted()
    v = res["recognizers"]["r"]["cells"][0]["verification"]
    ((_, _, _, x, _),) = _lines(roc_figure(res))
    assert list(x) == [f for f, t in zip(v["roc"]["far"], v["roc"]["tar"], strict=True) if t]
    assert min(x) == 0.1
    assert [list(mx) for mx, _ in _markers(roc_figure(res))] == [[0.1]]


def test_roc_and_det_of_a_run_come_from_its_scores(run, tiny_run):
    from sklearn.metrics import roc_curve

    from shbmm.scoring.scores import load_scores, scores_frame

    res, pp = run
    curves = score_curves(res, pp, tiny_run[0])
    cells = {
        (name, cell_label(c["gallery"], c["probe"])): c
        for name, rec in res["recognizers"].items()
        for c in rec["cells"]
        if "verification" in c
    }
    assert curves.keys() == cells.keys()
    long = scores_frame(*load_scores(tiny_run[0]))
    name, title = "beta-nn/cosine", cell_label(*_cells_of(res, "beta-nn/cosine", 1))
    g, p = title.split(" → ")
    probes = pp[(pp.recognizer == name) & (pp.gallery_pose == g) & (pp.probe_pose == p)]
    pairs = set(zip(probes["split"].astype(str), probes["probe"].astype(str), strict=True))
    at = pd.Series(list(zip(long["split"], long["probe"], strict=True))).isin(pairs).to_numpy()
    sel = long[(long.recognizer == name).to_numpy() & at]
    v = res["recognizers"][name]["cells"][1]["verification"]
    assert (sel["genuine"].sum(), (~sel["genuine"]).sum()) == (v["n_genuine"], v["n_impostor"])
    far, tar, _ = roc_curve(sel["genuine"], sel["score"])
    roc = [ln for ln in _lines(roc_figure(res, curves)) if ln[:2] == (title, name)]
    assert np.array_equal(roc[0][3], far) and np.array_equal(roc[0][4], tar)
    assert score_curves(res, pp, tiny_run[0] / "elsewhere") is None  # no scores: the grid


def _cells_of(res, name, k):
    c = res["recognizers"][name]["cells"][k]
    return c["gallery"], c["probe"]


def test_per_illumination_is_categorical_in_rig_order_and_readable(run):
    res, pp = run
    fig = illumination_figure(res, pp, list(get_rig("pie").illuminations))
    ax = fig.axes[0]
    names = [t.get_text() for t in ax.get_xticklabels()]
    assert names == ["f01", "f05", "f08", "f11", "multi-light"]  # rig order, sums grouped
    assert all(t.get_fontsize() >= 8 for t in ax.get_xticklabels())
    assert ax.get_xlabel() and ax.get_ylabel() and ax.get_title()
    assert all(ln.get_linestyle() == "None" for ln in ax.get_lines())  # no lines between lights
    cats = pp["probe_illumination"].where(pp["probe_kind"] != "multi", "multi-light")
    for _, label, _, x, y in _lines(fig):
        want = pp.assign(c=cats)[pp.recognizer == label.split(" (")[0]].groupby("c")["correct"]
        assert np.allclose(y, want.mean().reindex(names).to_numpy(), equal_nan=True)
        assert np.all(np.abs(x - np.round(x)) < 0.4)  # each marker beside its own light


def test_yale_lights_are_grouped_by_subset_in_rig_order():
    rig = get_rig("yaleb")
    lights = [n for n, i in rig.illuminations.items() if i.kind == "single"]
    sub = {n: rig.illuminations[n].subset for n in lights}
    rng = np.random.default_rng(0)
    pp = pd.DataFrame(
        {
            "recognizer": "beta-nn/cosine",
            "probe_illumination": lights[::-1],
            "probe_kind": "single",
            "probe_subset": [sub[n] for n in lights[::-1]],
            "correct": rng.random(len(lights)) < 0.5,
        }
    )
    res = {"experiment": "y", "recognizers": {"beta-nn/cosine": {"cells": []}}}
    ax = illumination_figure(res, pp, list(rig.illuminations)).axes[0]
    names = [t.get_text() for t in ax.get_xticklabels()]
    assert [sub[n] for n in names] == sorted(sub[n] for n in names)
    for s in range(1, 6):  # rig order inside each subset
        inside = [n for n in names if sub[n] == s]
        assert inside == [n for n in lights if sub[n] == s]


def test_cell_labels_name_numeric_conditions():
    assert cell_label({"pose": "frontal"}, {"subset": 3}) == "frontal → subset 3"
    assert cell_label({}, {}) == "all → all"
