"""The report's figures: per-cell curves over exactly the cell's probes, one colour per
recognizer everywhere, lights in rig order as categories, titles and labels."""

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


def test_roc_and_det_follow_the_stored_curves(run):
    from scipy.stats import norm

    res, _ = run
    cell = res["recognizers"]["beta-nn/cosine"]["cells"][1]
    far, tar = (np.array(cell["verification"]["roc"][k]) for k in ("far", "tar"))
    title = cell_label(cell["gallery"], cell["probe"])
    roc = [ln for ln in _lines(roc_figure(res)) if ln[:2] == (title, "beta-nn/cosine")]
    assert np.allclose(roc[0][3], far) and np.allclose(roc[0][4], tar)
    det = [ln for ln in _lines(det_figure(res)) if ln[:2] == (title, "beta-nn/cosine")]
    assert np.allclose(norm.cdf(det[0][3]), np.clip(far, 5e-4, 1 - 5e-4))
    assert np.allclose(norm.cdf(det[0][4]), np.clip(1 - tar, 5e-4, 1 - 5e-4))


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
