"""Stress-sweep reports: crossings of known curves, the summary table, the files written."""

import numpy as np
import pandas as pd
import pytest

from shbmm.studies.stability_report import (
    crossing,
    summary_table,
    sweep_figure,
    write_stability,
)


def test_crossing_interpolates_between_the_points_around_the_drop():
    s, a = [0, 1, 2, 3], [1.0, 0.95, 0.7, 0.3]
    assert crossing(s, a, 0.9) == pytest.approx(1 + 0.05 / 0.25)  # 1.2
    assert crossing(s, a, 0.5) == pytest.approx(2 + 0.2 / 0.4)  # 2.5
    assert crossing(s, a, 0.2) == "not reached"
    assert crossing(s, a, 1.0) == pytest.approx(0 + 0.0 / 0.05)  # at 1.0, below just after it
    assert crossing(s, [0.8, 0.9, 0.95, 0.99], 0.9) == "below at the mildest"
    # the first drop counts, not a recovery after it; NaN points are skipped
    assert crossing([0, 10, 20, 30], [0.95, 0.85, 0.95, np.nan], 0.9) == pytest.approx(5.0)
    assert crossing([0, 10, 20], [0.95, np.nan, 0.45], 0.5) == pytest.approx(18.0)
    # decreasing severities (mildest first) interpolate the same way
    assert crossing([500, 100, 10], [1.0, 0.8, 0.2], 0.9) == pytest.approx(300.0)
    assert crossing([0, 1], [np.nan, np.nan], 0.9) == "not reached"


def test_crossing_checks_its_input():
    with pytest.raises(ValueError) as info:
        crossing([0, 1], [1, 0], 0)
    assert str(info.value).startswith("level: expected a number")
    with pytest.raises(ValueError) as info:
        crossing([0, 1, 2], [1, 0], 0.5)
    assert str(info.value).startswith("accuracy: expected one accuracy per severity")


def _points(curves: dict, severity=(0.0, 1.0, 2.0, 3.0), sweep="noise"):
    rows = []
    for rec, acc in curves.items():
        for k, (s, a) in enumerate(zip(severity, acc, strict=True)):
            rows.append(
                {
                    "sweep": sweep,
                    "axis": "Sensor noise",
                    "severity_label": "k",
                    "scale": "linear",
                    "point": k,
                    "severity": s,
                    "recognizer": rec,
                    "accuracy": a,
                    "ci_low": max(a - 0.1, 0),
                    "ci_high": min(a + 0.1, 1),
                    "n_probes": 40,
                    "converged": 1 - 0.1 * k,
                    "n_images": 40,
                }
            )
    return pd.DataFrame(rows)


def test_summary_table_gives_each_recognizers_crossings():
    pts = _points(
        {
            "a/cosine": [1.0, 0.95, 0.7, 0.3],
            "b/correlation": [0.8, 0.6, 0.55, 0.52],
            "c/cosine": [np.nan] * 4,
        }
    )
    t = summary_table(pts.sample(frac=1, random_state=0))  # row order does not matter
    t = t.set_index("recognizer")
    assert t.loc["a/cosine", "below 90 %"] == "1.2" and t.loc["a/cosine", "below 50 %"] == "2.5"
    assert t.loc["a/cosine", "mildest"] == "100.0 at 0"
    assert t.loc["a/cosine", "worst"] == "30.0 at 3"
    assert t.loc["b/correlation", "below 90 %"] == "below at the mildest"
    assert t.loc["b/correlation", "below 50 %"] == "not reached"
    assert t.loc["c/cosine", "mildest"] == "no probes"


@pytest.mark.slow
def test_write_stability_writes_a_figure_per_sweep_and_the_tables(tmp_path):
    pts = pd.concat(
        [
            _points({"a/cosine": [1.0, 0.95, 0.7, 0.3]}),
            _points({"a/cosine": [1.0, 1.0, 0.4]}, (10.0, 100.0, 500.0), "gallery"),
        ]
    )
    paths = write_stability(pts, tmp_path / "out", command="shbmm stability x")
    for name in ("noise", "gallery"):
        assert (tmp_path / "out" / f"{name}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert b"<svg" in (tmp_path / "out" / f"{name}.svg").read_bytes()[:400]
    back = pd.read_csv(paths["summary.csv"]).set_index(["axis", "recognizer"])
    assert len(back) == 2
    md = paths["summary.md"].read_text()
    assert "| Sensor noise | k | a/cosine | 100.0 at 0 | 30.0 at 3 | 1.2 | 2.5 |" in md
    assert "`shbmm stability x`" in md
    again = pd.read_csv(paths["points.csv"])
    assert np.allclose(again["accuracy"], pts["accuracy"])


def test_sweep_figure_has_accuracy_and_convergence_panels():
    fig = sweep_figure(_points({"a/cosine": [1.0, 0.95, 0.7, 0.3], "b/x": [0.5, 0.4, 0.3, 0.2]}))
    top, bottom = fig.axes
    assert len(top.get_lines()) == 2 + 2  # two recognizers, the 90 % and 50 % levels
    assert np.allclose(bottom.get_lines()[0].get_ydata(), [100, 90, 80, 70])
