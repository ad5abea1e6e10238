"""The speed-accuracy chart: its Pareto front, its points and labels that never overlap."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from shbmm.reporting.speed import pareto_front, speed_accuracy_figure, speed_points


def _brute_front(ms, acc):
    """Points no other point dominates (as fast or faster and at least as accurate, one
    strictly), one per tie."""
    keep = []
    for i in range(len(ms)):
        beaten = any(
            (ms[j] <= ms[i] and acc[j] >= acc[i]) and (ms[j] < ms[i] or acc[j] > acc[i] or j < i)
            for j in range(len(ms))
            if j != i
        )
        if not beaten:
            keep.append(i)
    return sorted(keep, key=lambda i: ms[i])


@pytest.mark.parametrize("seed", range(5))
def test_pareto_front_is_the_undominated_points(seed):
    rng = np.random.default_rng(seed)
    ms = np.round(rng.uniform(1, 10, 25), 0)  # ties in time
    acc = np.round(rng.uniform(0.5, 1, 25), 1)  # ties in accuracy
    assert pareto_front(ms, acc).tolist() == _brute_front(ms, acc)


def test_pareto_front_simple_cases():
    assert pareto_front([5.0], [0.3]).tolist() == [0]
    assert pareto_front([1.0, 1.0, 2.0], [0.5, 0.7, 0.7]).tolist() == [1]
    assert pareto_front([3.0, 2.0, 1.0], [0.9, 0.8, 0.7]).tolist() == [2, 1, 0]


def _text_boxes(fig):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.text import Annotation, Text

    canvas = FigureCanvasAgg(fig)
    canvas.draw()  # annotations take their positions when drawn
    renderer = canvas.get_renderer()
    ax = fig.axes[0]
    anns = [t for t in ax.texts if isinstance(t, Annotation)]
    return anns, [Text.get_window_extent(a, renderer) for a in anns], ax.get_window_extent(renderer)


def test_labels_of_many_close_points_do_not_overlap():
    rng = np.random.default_rng(1)
    k = 14
    ms = 10 ** rng.uniform(0, 0.3, k)  # all within a factor of 2 in time
    acc = rng.uniform(0.9, 0.95, k)  # and 5 points of accuracy
    pts = pd.DataFrame(
        {
            "label": [f"recognizer-{i}-nn/correlation" for i in range(k)],
            "ms_per_probe": ms,
            "accuracy": acc,
            "lo": acc - 0.02,
            "hi": np.minimum(acc + 0.02, 1),
        }
    )
    anns, boxes, frame = _text_boxes(speed_accuracy_figure(pts, title="close points"))
    assert sorted(a.get_text() for a in anns) == sorted(pts["label"])
    for i in range(k):
        for j in range(i + 1, k):
            assert not boxes[i].overlaps(boxes[j]), (anns[i].get_text(), anns[j].get_text())
        b = boxes[i]
        assert frame.x0 <= b.x0 and b.x1 <= frame.x1 and frame.y0 <= b.y0 and b.y1 <= frame.y1


def test_points_are_pooled_accuracy_and_the_timing_blocks_total(tiny_yale_run):
    folder, res, _, _ = tiny_yale_run
    per_probe = pd.read_csv(folder / "per_probe.csv")
    pts = speed_points(res, per_probe, n_boot=200, seed=0)
    assert list(pts["recognizer"]) == list(res["recognizers"])
    for _, p in pts.iterrows():
        mine = per_probe[per_probe["recognizer"] == p["recognizer"]]
        assert p["accuracy"] == pytest.approx(mine["correct"].mean())
        assert p["n_probes"] == len(mine)
        assert p["lo"] <= p["accuracy"] <= p["hi"]
        assert p["ms_per_probe"] == res["recognizers"][p["recognizer"]]["timing"]["ms_per_probe"]
    assert (pts["label"] == pts["recognizer"]).all()  # one pose: every recognizer, every probe
    fewer = speed_points(
        res,
        per_probe[(per_probe["recognizer"] != "beta-nn/cosine") | (per_probe["probe_subset"] != 4)],
        n_boot=10,
    )
    assert fewer.set_index("recognizer").loc["beta-nn/cosine", "label"] == (
        f"beta-nn/cosine ({len(per_probe) // 5 - 3} probes)"
    )


def test_every_run_writes_the_chart_and_links_it(tiny_yale_run):
    folder = tiny_yale_run[0]
    png, svg = folder / "speed_accuracy.png", folder / "speed_accuracy.svg"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert b"<svg" in svg.read_bytes()[:500]
    html = (folder / "report.html").read_text()
    assert "href='speed_accuracy.png'" in html and "href='speed_accuracy.svg'" in html


def test_an_empty_chart_says_so():
    fig = speed_accuracy_figure(
        pd.DataFrame(columns=["label", "ms_per_probe", "accuracy", "lo", "hi"])
    )
    assert [t.get_text() for t in fig.axes[0].texts] == ["no recognizer results"]
